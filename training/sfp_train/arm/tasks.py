"""The arm tasks: robosuite 1.5 manipulation with a Panda, as the seed's Table I runs them.

Each task names its robosuite environment, the observation keys a policy sees (in order: the
vector is their concatenation, LeRobot's `input_features` convention), its horizon and its
start distribution. The action is robosuite's default Panda controller (BASIC composite:
OSC_POSE in delta mode, base frame, plus the gripper), 7 values in [-1, 1]:
`[dx, dy, dz]` × 0.05 m, `[rx, ry, rz]` axis-angle × 0.5 rad, gripper −1 open / +1 close,
at `control_freq=20`.

Seeding: robosuite draws every start from `env.rng` (the robot's joint noise and the object
placement). `reset(seed)` gives that generator and every placement sampler a fresh
`numpy.random.default_rng(seed)`, so one environment serves every episode and episode `s`
starts the same whatever ran before it (`tests/test_arm.py` checks it). (It is not the start
of `robosuite.make(..., seed=s)`: `make` resets once itself, drawing from the generator.)
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field

import numpy as np

#: Proprioception every task observes, in this order, before its `object-state`.
ROBOT_KEYS: tuple[tuple[str, int], ...] = (
    ("robot0_eef_pos", 3),
    ("robot0_eef_quat", 4),
    ("robot0_gripper_qpos", 2),
)

ACTION_DIM = 7
CONTROL_HZ = 20


@dataclass(frozen=True)
class ArmTask:
    """One arm task: what to make, what the policy sees, how long an episode lasts."""

    #: Our name (`lift`, `stack`, `square`, `pickplacecan`): results tables and bundle names.
    name: str
    #: The robosuite environment.
    env_name: str
    #: robosuite's object observables, `(key, length)` in the order its `object-state`
    #: concatenates them (so the vector is the same as robot keys + `object-state`).
    object_keys: tuple[tuple[str, int], ...]
    #: Control steps before an episode is a failure (robomimic / MimicGen's horizons).
    horizon: int
    #: Extra `robosuite.make` arguments (start distributions where MimicGen's D0 differs).
    env_kwargs: dict = field(default_factory=dict)
    #: What differs from the seed's task, for the comparison with its Table I.
    note: str = ""

    @property
    def obs_keys(self) -> tuple[tuple[str, int], ...]:
        """The observation's parts in order, `(robosuite key, length)`."""
        return ROBOT_KEYS + self.object_keys

    @property
    def object_dim(self) -> int:
        """Length of robosuite's `object-state`."""
        return sum(n for _, n in self.object_keys)

    def quaternion_dims(self) -> list[int]:
        """Indices of the observation that are quaternion components (keys ending in `quat`):
        physically bounded by ±1 whatever the demonstrations spanned."""
        out, at = [], 0
        for key, n in self.obs_keys:
            if key.endswith("quat"):
                out.extend(range(at, at + n))
            at += n
        return out

    @property
    def obs_dim(self) -> int:
        return sum(n for _, n in self.obs_keys)


TASKS: dict[str, ArmTask] = {
    t.name: t
    for t in (
        ArmTask(
            "lift",
            "Lift",
            (("cube_pos", 3), ("cube_quat", 4), ("gripper_to_cube_pos", 3)),
            400,
            note="robosuite Lift (the smoke task; not in Table I)",
        ),
        ArmTask(
            "stack",
            "Stack",
            (("cubeA_pos", 3), ("cubeA_quat", 4), ("cubeB_pos", 3), ("cubeB_quat", 4), ("cubeA_to_cubeB", 3),
             ("gripper_to_cubeA", 3), ("gripper_to_cubeB", 3)),
            400,
            note="robosuite Stack = MimicGen Stack_D0 (±0.08 m, any yaw)",
        ),
        ArmTask(
            "square",
            "NutAssemblySquare",
            (("SquareNut_to_robot0_eef_pos", 3), ("SquareNut_to_robot0_eef_quat", 4), ("SquareNut_pos", 3),
             ("SquareNut_quat", 4)),
            400,
            note="robosuite NutAssemblySquare = MimicGen Square_D0 (nut x∈[−0.115,−0.11], y∈[0.11,0.225], any yaw)",
        ),
        ArmTask(
            "pickplacecan",
            "PickPlaceCan",
            (("Can_to_robot0_eef_pos", 3), ("Can_to_robot0_eef_quat", 4), ("Can_pos", 3), ("Can_quat", 4)),
            400,
            # MimicGen's PickPlace_D0 draws the objects' yaw in [0, π/2]; robosuite draws any yaw.
            {"z_rotation": (0.0, math.pi / 2)},
            note="robosuite PickPlaceCan with MimicGen PickPlace_D0's yaw ∈ [0, π/2] (single can, not four objects)",
        ),
    )
}


def task(name: str) -> ArmTask:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown arm task {name!r}: one of {', '.join(TASKS)}") from None


def _quiet_robosuite() -> None:
    """robosuite logs a warning per import about optional parts we do not use."""
    import logging

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    logging.getLogger("robosuite_logs").setLevel(logging.ERROR)


class ArmEnv:
    """A robosuite environment for one task, reset by seed, observed as the policy's vector."""

    def __init__(self, spec: ArmTask):
        _quiet_robosuite()
        import robosuite

        self.spec = spec
        self.env = robosuite.make(
            spec.env_name,
            robots="Panda",
            has_renderer=False,
            has_offscreen_renderer=False,
            use_camera_obs=False,
            control_freq=CONTROL_HZ,
            hard_reset=False,
            horizon=spec.horizon,
            ignore_done=True,
            reward_shaping=False,
            seed=0,
            **spec.env_kwargs,
        )
        self.raw: dict[str, np.ndarray] = {}

    def _reseed(self, seed: int) -> None:
        rng = np.random.default_rng(seed)
        self.env.rng = rng
        stack = [getattr(self.env, "placement_initializer", None)]
        while stack:
            sampler = stack.pop()
            if sampler is None:
                continue
            sampler.rng = rng
            stack.extend(getattr(sampler, "samplers", {}).values())

    def reset(self, seed: int) -> np.ndarray:
        self._reseed(seed)
        self.raw = self.env.reset()
        return self.observe()

    def observe(self) -> np.ndarray:
        return observation(self.spec, self.raw)

    def step(self, action: np.ndarray) -> np.ndarray:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        self.raw, _, _, _ = self.env.step(a)
        return self.observe()

    def success(self) -> bool:
        return bool(self.env._check_success())


def physical_obs_limit(spec: ArmTask, bundle) -> float:
    """The smallest `obs_limit` that admits every physically valid observation of the
    quaternion dimensions (components in [−1, 1]) under `bundle`'s normaliser, rounded up, at
    least the runtime's default 4 and at most its 10 000.

    The demonstrations hold some quaternions nearly constant (a cube lying flat: a range of
    0.009), so the default limit (±4 where the demos span ±1) refuses a cube tipped by a few
    degrees; this limit admits any orientation and still refuses positions in millimetres."""
    from pathlib import Path

    from safetensors.numpy import load_file

    t = load_file(str(Path(bundle) / "model.safetensors"))
    scale, offset = t["normalizer.params_dict.obs.scale"], t["normalizer.params_dict.obs.offset"]
    dims = spec.quaternion_dims()
    worst = max(float(max(abs(scale[i] + offset[i]), abs(-scale[i] + offset[i]))) for i in dims)
    return float(min(10000.0, max(4.0, math.ceil(worst))))


def observation(spec: ArmTask, raw: dict[str, np.ndarray]) -> np.ndarray:
    """The policy's observation vector from robosuite's observation dict."""
    parts = []
    for key, n in spec.obs_keys:
        v = np.asarray(raw[key], dtype=np.float32).reshape(-1)
        if v.shape[0] != n:
            raise ValueError(f"{spec.name}: robosuite's {key} has {v.shape[0]} values, the task expects {n}")
        parts.append(v)
    return np.concatenate(parts)
