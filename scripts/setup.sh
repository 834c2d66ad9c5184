#!/usr/bin/env bash
# Installs everything the build, the tests and the demo need on a fresh Debian machine with
# rustup's host toolchain: the Cortex-M toolchain and QEMU from Debian, and the Python venv
# (PyTorch reference) in .venv. Safe to run again; it only adds what is missing.
#
#   scripts/setup.sh
case "${1:-}" in -h | --help) sed -n '2,/^[^#]/s/^# \{0,1\}//p' "$0"; exit 0 ;; esac  # the header above is the usage
set -euo pipefail
cd "$(dirname "$0")/.."

# The Cortex-M toolchain and QEMU; the aarch64 cross linker, its C library and qemu-user for
# scripts/test-aarch64.sh (the NEON kernels under emulation).
apt_packages=(gcc-arm-none-eabi qemu-system-arm qemu-user gcc-aarch64-linux-gnu libc6-dev-arm64-cross)
# The GL libraries robosuite's mujoco and glfw load (the arm tasks; headless EGL for cameras).
apt_packages+=(libgl1 libegl1 libegl-mesa0)
# Debian's Rust (with the standard library's source) builds `core` for thumbv7em, and `std`
# for aarch64, when rustup has not those targets; a rustup set-up with both installed does not
# need it.
has_target() { command -v rustup >/dev/null && rustup target list --installed 2>/dev/null | grep -qx "$1"; }
if ! has_target thumbv7em-none-eabihf || ! has_target aarch64-unknown-linux-gnu; then
    apt_packages+=(rustc-web rust-web-src cargo-web)
fi
missing=()
for p in "${apt_packages[@]}"; do
    dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
    echo "setup: installing ${missing[*]}"
    sudo_cmd=""
    [ "$(id -u)" -eq 0 ] || sudo_cmd=sudo
    $sudo_cmd apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $sudo_cmd apt-get install -y -qq "${missing[@]}" >/dev/null
fi

# cargo-fuzz for the fuzz targets (scripts/fuzz.sh); it runs on rustup's nightly toolchain.
if ! cargo fuzz --version >/dev/null 2>&1; then
    echo "setup: installing cargo-fuzz"
    cargo install -q cargo-fuzz --locked
fi

if [ ! -x .venv/bin/python ] || ! .venv/bin/python -c "" 2>/dev/null; then
    python3 -m venv --clear .venv
fi
# A moved or copied checkout: the venv's editable install of sfp_train still points at the old
# tree (which may not even exist any more). pip is run as `python -m pip` throughout, because
# .venv/bin/pip's first line names the venv's old path.
here="$(pwd -P)"
installed="$(.venv/bin/python -c "import os, sfp_train; print(os.path.realpath(os.path.dirname(sfp_train.__file__)))" 2>/dev/null || true)"
if [ -n "$installed" ] && [ "$installed" != "$here/training/sfp_train" ]; then
    echo "setup: .venv's sfp_train is installed from $installed, not from this checkout: reinstalling"
    .venv/bin/python -m pip install -q --no-deps --force-reinstall -e 'training[test]'
fi
if ! .venv/bin/python -c "import sfp_train, torch, safetensors, pytest, tqdm, pyarrow, zarr" 2>/dev/null; then
    echo "setup: installing the Python reference (torch, large download) into .venv"
    .venv/bin/python -m pip install -q -e 'training[test]'
fi
# The arm tasks (sfp_train.arm, issue #31): robosuite with its mujoco pinned below 3.10,
# without the numpy<2 pin of its humanoid-IK dependency (training/requirements-arm.txt says why).
if ! .venv/bin/python -c "import robosuite, mujoco" 2>/dev/null; then
    echo "setup: installing robosuite and mujoco (the arm tasks) into .venv"
    .venv/bin/python -m pip install -q --no-deps -r training/requirements-arm.txt
fi
# The runtime's Python binding (sfp-py, PyO3): `import sfp` in the venv (docs/python.md).
# Rebuilt on every run, like the rest of the Rust code (cargo skips it when nothing changed),
# so a moved checkout gets it from its own tree too.
if ! .venv/bin/python -c "import maturin" 2>/dev/null; then
    .venv/bin/python -m pip install -q maturin==1.16.0
fi
scripts/build-python-package.sh
echo "setup: done"
