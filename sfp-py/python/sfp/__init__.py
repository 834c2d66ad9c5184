"""sfp from Python: Shifted Flow Policies on the runtime that runs them on microcontrollers.

    import numpy as np, sfp
    blob = sfp.Blob.convert("policies/default", quantize="int8",
                            calib="policies/default/calib.safetensors")
    policy = sfp.Policy(blob)
    policy.reset(seed=0)
    action = policy.step(observation)          # numpy in, numpy out (float32)

    device = sfp.Device.qemu(firmware_elf, blob)   # the same policy on the emulated MCU
    device.reset(seed=0)
    device.step(observation)                   # the same action, bit for bit

A camera policy (docs/encoder.md) takes a dict observation, the gymnasium/LeRobot convention:
`policy.step({"image": hwc_uint8, "agent_pos": pos})`. The one uint8 array of the policy's frame
shape (`[H, W, C]`, or `[H, W]` for a mono camera) is the frame; every other value, flattened, in
the dict's order (LeRobot's `input_features` order), is the state vector.

Errors are typed: `sfp.BlobError`, `sfp.ExportError`, `sfp.InputError`, `sfp.PolicyFailure`,
`sfp.DeviceError`, all subclasses of `sfp.SfpError`.
"""

from __future__ import annotations

from collections.abc import Mapping
from os import PathLike

import numpy as np

from . import _native
from ._native import Blob, BlobError, DeviceError, ExportError, InputError, PolicyFailure, SfpError

__all__ = ["Blob", "Policy", "Device", "eval_golden", "SfpError", "BlobError", "ExportError", "InputError", "PolicyFailure",
           "DeviceError"]


def eval_golden(blob: Blob, io: str | PathLike[str]) -> dict[str, np.ndarray]:
    """`sfp-export eval` in-process: the blob on a docs/spec.md §6 golden file's inputs;
    `net.velocity` `[N, W, D]` and/or `roll.action` `[T, D]`."""
    cfg = blob.config
    out = {}
    for name, (count, values) in blob.eval_golden(str(io)).items():
        shape = (count, cfg["window"], cfg["action_dim"]) if name == "net.velocity" else (count, cfg["action_dim"])
        out[name] = np.asarray(values, dtype=np.float32).reshape(shape)
    return out


def _observation(obs: object) -> list[float]:
    a = np.asarray(obs, dtype=np.float32)
    if a.ndim != 1:
        raise InputError(f"an observation is one vector, got shape {list(a.shape)}")
    return a.tolist()


def _frame_and_state(obs: object, encoder: dict | None) -> tuple[bytes | None, list[float]]:
    """A dict observation split into the camera frame (for a camera policy: the one uint8 value
    of its frame shape) and the state (every other value, flattened, in the dict's order); a
    vector is the state alone."""
    if not isinstance(obs, Mapping):
        if encoder is not None:
            raise InputError("this policy sees through a camera: step it with a dict observation "
                             "holding the frame (uint8 [H, W, C]) and the state values")
        return None, _observation(obs)
    frames, state = [], []
    if encoder is not None:
        c, h, w = encoder["image_shape"]
        shapes = {(h, w, c)} | ({(h, w)} if c == 1 else set())
    for key, value in obs.items():
        a = np.asarray(value)
        if encoder is not None and a.dtype == np.uint8 and a.shape in shapes:
            frames.append(np.ascontiguousarray(a).tobytes())
        elif a.dtype == np.uint8 and a.ndim >= 2:
            want = "no camera" if encoder is None else f"a [{h}, {w}, {c}] frame"
            raise InputError(f"observation {key!r} is a uint8 image of shape {list(a.shape)}; this policy takes {want}")
        else:
            state.extend(np.asarray(value, dtype=np.float32).reshape(-1).tolist())
    if encoder is not None and len(frames) != 1:
        raise InputError(f"a camera policy's observation holds exactly one frame of shape [{h}, {w}, {c}], "
                         f"got {len(frames)}")
    return (frames[0] if frames else None), state


class Policy:
    """A policy on the host runtime (sfp-core: the kernels the host picks, AVX2 where present)."""

    def __init__(self, blob: Blob, seed: int = 0) -> None:
        self._policy = _native.Policy(blob, seed)
        self.config = blob.config
        self._encoder = self.config.get("obs_encoder")

    def reset(self, seed: int) -> None:
        """Start an episode: the window warms up again at the next step, the noise is reseeded."""
        self._policy.reset(seed)

    def step(self, obs: object) -> np.ndarray:
        """One control step: raw observation in (a vector `[obs_dim]`, or a dict: module
        docstring), raw action `[action_dim]` out."""
        frame, state = _frame_and_state(obs, self._encoder)
        action = self._policy.step(state) if frame is None else self._policy.step_frame(frame, state)
        return np.asarray(action, dtype=np.float32)

    def window(self) -> np.ndarray:
        """The action window `[W, action_dim]`, raw, in logical order (later rows noisier)."""
        return np.asarray(self._policy.window(), dtype=np.float32)

    @property
    def evaluations_next_step(self) -> int:
        return self._policy.evaluations_next_step()

    @property
    def steps_taken(self) -> int:
        return self._policy.steps_taken()


class Device:
    """A policy on the emulated MCU (`Device.qemu`) or on a flashed board (`Device.serial`).
    Use it as a context manager, or call `close()`."""

    def __init__(self, native: _native.Device, encoder: dict | None = None) -> None:
        self._device = native
        self._encoder = encoder

    @classmethod
    def qemu(cls, firmware: str | PathLike[str], blob: Blob, qemu: str = "qemu-system-arm",
             timeout_s: float = 30.0) -> "Device":
        return cls(_native.Device.qemu(str(firmware), blob, qemu, timeout_s), blob.config.get("obs_encoder"))

    @classmethod
    def serial(cls, port: str | PathLike[str], baud: int = 115_200, timeout_s: float = 5.0,
               blob: Blob | None = None) -> "Device":
        """A flashed board on `port`; pass the `blob` it runs to step a camera policy with dict
        observations (the link does not carry the encoder's shape)."""
        return cls(_native.Device.serial(str(port), baud, timeout_s), None if blob is None else blob.config.get("obs_encoder"))

    def reset(self, seed: int) -> dict[str, int]:
        """Start an episode with `seed`; returns what the device runs (dims, window, precision)."""
        return self._device.reset(seed)

    def step(self, obs: object) -> np.ndarray:
        """One control step on the device; a camera policy's dict observation sends its frame
        first (camera 0, for this step), then the state."""
        frame, state = _frame_and_state(obs, self._encoder)
        if frame is not None:
            c, h, w = self._encoder["image_shape"]
            self.send_frame(0, self.next_k, np.frombuffer(frame, dtype=np.uint8).reshape((h, w) if c == 1 else (h, w, c)))
        return np.asarray(self._device.step(state), dtype=np.float32)

    def send_frame(self, camera: int, k: int, image: object) -> dict[str, int]:
        """Send camera `camera`'s image for step `k` (the next `step`'s: `next_k`): over the link in
        chunks, or to an emulated device through QEMU's semihosting camera file (one call instead
        of 1.6 s of emulated UART for 96x96 RGB); a uint8 `[height, width, 3]` array goes as
        RGB888, a 2-D one as 8-bit gray.
        Returns the frame the device then holds (`camera`, `k`, `width`, `height`, `format`,
        `bytes`, `crc`). A camera policy's next `step` reads the frame of camera 0 held for its
        `k` (`step` with a dict observation sends it itself); other policies read none."""
        a = np.asarray(image)
        if a.dtype != np.uint8:
            raise InputError(f"a frame is a uint8 array, got {a.dtype}")
        if a.ndim == 2:
            fmt = 0
        elif a.ndim == 3 and a.shape[2] == 3:
            fmt = 1
        else:
            raise InputError(f"a frame is [height, width] (gray) or [height, width, 3] (RGB), "
                             f"got shape {list(a.shape)}")
        height, width = a.shape[0], a.shape[1]
        if not (0 < height < 65536 and 0 < width < 65536):
            raise InputError(f"a frame is 1 to 65535 pixels a side, got {width}x{height}")
        return self._device.send_frame(camera, k, width, height, fmt, np.ascontiguousarray(a).tobytes())

    @property
    def next_k(self) -> int:
        """The step index the next `step` sends: the `k` of a frame for that step."""
        return self._device.next_k

    @property
    def last_instructions(self) -> int:
        """Instructions the device counted for the last step (QEMU: `-icount shift=0`)."""
        return self._device.last_instructions

    @property
    def last_evaluations(self) -> int:
        return self._device.last_evaluations

    @property
    def description(self) -> str:
        return self._device.description

    def close(self) -> None:
        self._device.close()

    def __enter__(self) -> "Device":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
