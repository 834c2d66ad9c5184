"""`python -m sfp_train.arm`: the arm tasks (robosuite, Panda) from the command line.

    python -m sfp_train.arm demos --task lift -n 100 -o out/train/lift-demos.safetensors
    python -m sfp_train.arm bundle-fields --task lift policies/lift-sfp   # after training
    python -m sfp_train.arm eval --task lift --policy expert -n 50 --seed 1000 --json FILE
    python -m sfp_train.arm eval --task lift --blob lift-sfp-int8.sfp --label "sfp int8x16" \\
        [--target mcu --firmware ELF --jobs 2] -n 50 --seed 1000 --json FILE

Needs the `arm` extra (robosuite with a pinned mujoco; `scripts/setup.sh` installs it).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .tasks import TASKS, task


def _demos(args: argparse.Namespace) -> None:
    from ..demos import save_demos
    from ..formats import save_lerobot, save_zarr
    from .demos import record

    spec = task(args.task)
    demos, summary = record(spec, args.episodes, args.first_seed, progress=not args.no_progress)
    out = save_demos(demos, args.out)
    written = [str(out)]
    if args.lerobot:
        written.append(str(save_lerobot(demos, args.lerobot, fps=20)))
    if args.zarr:
        written.append(str(save_zarr(demos, args.zarr)))
    summary["written"] = written
    text = json.dumps(summary, indent=2)
    print(text)
    if args.summary:
        Path(args.summary).write_text(text + "\n")


def _bundle_fields(args: argparse.Namespace) -> None:
    from .demos import input_features
    from .tasks import physical_obs_limit

    spec = task(args.task)
    for bundle in args.bundles:
        path = Path(bundle) / "config.json"
        config = json.loads(path.read_text())
        limit = physical_obs_limit(spec, bundle)
        if config.get("obs_dim") != spec.obs_dim:
            raise ValueError(f"{bundle}: obs_dim {config.get('obs_dim')} is not {spec.name}'s {spec.obs_dim}")
        # obs_limit sits before input_features, as the trainer writes them.
        config.pop("input_features", None)
        config["obs_limit"] = limit
        config["input_features"] = input_features(spec)
        path.write_text(json.dumps(config, indent=2) + "\n")
        print(f"{bundle}: obs_limit {limit}, input_features {', '.join(config['input_features'])}")


def _tables(args: argparse.Namespace) -> None:
    from .tables import render

    root = Path(args.root)
    render(root, root / "docs" / "arm.md")
    render(root, root / "README.md", every_section=False)
    print(f"rendered {root / 'docs' / 'arm.md'} and the arm tables of {root / 'README.md'}")


def _eval(args: argparse.Namespace) -> None:
    from .evaluate import main as evaluate

    evaluate(args)


def parse_args(argv: list[str] | None = None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m sfp_train.arm", description=__doc__.split("\n\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    d = sub.add_parser("demos", help="scripted-expert demonstrations of a task")
    d.add_argument("--task", required=True, choices=sorted(TASKS))
    d.add_argument("-n", "--episodes", type=int, default=100)
    d.add_argument("--first-seed", type=int, default=0)
    d.add_argument("-o", "--out", required=True, help="safetensors demo file to write")
    d.add_argument("--lerobot", help="also write a LeRobot dataset directory here")
    d.add_argument("--zarr", help="also write a diffusion_policy Zarr replay buffer here")
    d.add_argument("--summary", help="write the generation summary (successes, time) as JSON here")
    d.add_argument("--no-progress", action="store_true")
    d.set_defaults(run=_demos)
    o = sub.add_parser("bundle-fields", help="set a trained bundle's arm fields in config.json: obs_limit admitting "
                                             "every quaternion (tasks.physical_obs_limit) and the task's input_features")
    o.add_argument("--task", required=True, choices=sorted(TASKS))
    o.add_argument("bundles", nargs="+", help="bundle directories whose config.json to update")
    o.set_defaults(run=_bundle_fields)
    t = sub.add_parser("tables", help="re-render docs/arm.md's tables (and the README's) from train.json files and the result records")
    t.add_argument("--root", default=".", help="the repository root (default: .)")
    t.set_defaults(run=_tables)
    e = sub.add_parser("eval", help="closed-loop evaluation; merges a record into a results JSON")
    e.add_argument("--task", required=True, choices=sorted(TASKS))
    e.add_argument("--policy", choices=["expert"], help="the scripted expert instead of a blob")
    e.add_argument("--blob", help="the policy blob (sfp-export convert)")
    e.add_argument("--label", help="the record's policy label (default: the blob's file stem)")
    e.add_argument("--target", choices=["host", "mcu"], default="host")
    e.add_argument("--firmware", help="firmware ELF for --target mcu (firmware-sim/build-firmware)")
    e.add_argument("--jobs", type=int, default=1, help="QEMU instances at once (--target mcu)")
    e.add_argument("-n", "--episodes", type=int, default=50)
    e.add_argument("--seed", type=int, default=1000, help="first episode's seed")
    e.add_argument("--json", help="merge the record into this JSON file of records")
    e.add_argument("--no-progress", action="store_true")
    e.set_defaults(run=_eval)
    args = p.parse_args(argv)
    if args.command == "demos" and args.episodes < 1:
        p.error("-n must be at least 1")
    if args.command == "eval":
        if (args.policy is None) == (args.blob is None):
            p.error("give exactly one of --policy expert and --blob")
        if args.target == "mcu" and (args.blob is None or args.firmware is None):
            p.error("--target mcu needs --blob and --firmware")
        if args.episodes < 1 or args.jobs < 1:
            p.error("-n and --jobs must be at least 1")
    return args


def main(argv: list[str] | None = None) -> None:
    args = parse_args(argv)
    try:
        args.run(args)
    except (ValueError, RuntimeError) as e:
        print(f"sfp_train.arm: {e}", file=sys.stderr)
        sys.exit(1)


if __name__ == "__main__":
    main()
