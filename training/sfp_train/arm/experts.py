"""Scripted experts for the arm tasks: phase machines on privileged simulator state.

Each expert reads the true object poses (robosuite's observation dict and its sim), moves the
gripper through way-points (above the object, down, grasp, lift, carry, place, release, away)
with proportional OSC deltas, and keeps the gripper pointing down at a yaw aligned with the
object modulo its symmetry. They make the demonstrations; the policies never see their state
beyond what `tasks.observation` gives.
"""

from __future__ import annotations

import math

import numpy as np
from robosuite.utils import transform_utils as tu

from .tasks import ArmEnv

#: Position gain: the fraction of the remaining error commanded per step, before the ±0.05 m
#: clip of the controller.
POS_GAIN = 0.9
ROT_GAIN = 0.9
OPEN, CLOSE = -1.0, 1.0


def yaw_of(mat: np.ndarray) -> float:
    """Heading of a frame's x axis in the world's horizontal plane."""
    return math.atan2(mat[1, 0], mat[0, 0])


def rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def wrap(angle: float, period: float) -> float:
    """`angle` moved into [-period/2, period/2)."""
    return (angle + period / 2) % period - period / 2


class Expert:
    """Shared way-point following; a task's expert supplies `plan(raw) -> (target, yaw, grip)`."""

    #: The gripper's symmetry about the vertical when grasping this object (cubes: π/2).
    symmetry = math.pi / 2

    def __init__(self, env: ArmEnv):
        self.env = env
        self.sim = env.env.sim
        self.phase = 0
        self.timer = 0
        r = tu.quat2mat(env.raw["robot0_eef_quat"])
        # The gripper's "down" orientation at yaw 0: the reset pose with its heading removed.
        self.down = rot_z(-yaw_of(r)) @ r
        self.yaw_goal = yaw_of(r)

    def eef(self) -> np.ndarray:
        return np.asarray(self.env.raw["robot0_eef_pos"], dtype=np.float64)

    def eef_mat(self) -> np.ndarray:
        return tu.quat2mat(self.env.raw["robot0_eef_quat"])

    def aligned_yaw(self, object_yaw: float) -> float:
        """The object's yaw modulo the symmetry, nearest the gripper's present heading."""
        here = yaw_of(self.eef_mat() @ self.down.T)
        return here + wrap(object_yaw - here, self.symmetry)

    def next_phase(self) -> None:
        self.phase += 1
        self.timer = 0

    def act(self) -> np.ndarray:
        target, grip = self.plan(self.env.raw)
        self.timer += 1
        action = np.zeros(7)
        action[:3] = np.clip(POS_GAIN * (target - self.eef()) / 0.05, -1.0, 1.0)
        want = rot_z(self.yaw_goal) @ self.down
        err = tu.quat2axisangle(tu.mat2quat(want @ self.eef_mat().T))
        action[3:6] = np.clip(ROT_GAIN * err / 0.5, -1.0, 1.0)
        action[6] = grip
        return action

    def near(self, target: np.ndarray, xy: float = 0.01, z: float = 0.01) -> bool:
        d = target - self.eef()
        return bool(np.linalg.norm(d[:2]) < xy and abs(d[2]) < z)

    def yaw_ok(self, tol: float = 0.05) -> bool:
        here = yaw_of(self.eef_mat() @ self.down.T)
        return abs(wrap(self.yaw_goal - here, 2 * math.pi)) < tol

    def plan(self, raw: dict) -> tuple[np.ndarray, float]:
        raise NotImplementedError


class PickAndPlace(Expert):
    """Grasp an object at `grasp_point`, lift, carry above `place_point`, lower, release, leave.

    A task supplies the points (and the yaw to hold); the phases are shared.
    """

    hover = 0.08
    carry_height = 0.12
    #: Steps with the gripper closing before the lift.
    grasp_steps = 10
    release_steps = 8
    #: How close (m, horizontally) above the place point the carry must come before lowering.
    carry_tol = 0.01
    #: Finger opening (m) below which a closed gripper holds nothing.
    empty_gap = 0.008

    def grasp_point(self, raw: dict) -> np.ndarray:
        raise NotImplementedError

    def grasp_yaw(self, raw: dict) -> float:
        raise NotImplementedError

    def place_point(self, raw: dict) -> np.ndarray | None:
        """Where the gripper goes to release; `None` to lift and hold (Lift)."""
        raise NotImplementedError

    def carry_yaw(self, raw: dict) -> float:
        return self.yaw_goal

    def plan(self, raw: dict) -> tuple[np.ndarray, float]:
        grasp = self.grasp_point(raw)
        if self.phase == 0:  # above the grasp point, turning to its yaw
            self.yaw_goal = self.grasp_yaw(raw)
            target = grasp + [0.0, 0.0, self.hover]
            if self.near(target, 0.01, 0.02) and self.yaw_ok():
                self.next_phase()
            return target, OPEN
        if self.phase == 1:  # down to it
            if self.near(grasp, 0.008, 0.008) or self.timer > 40:
                self.next_phase()
            return grasp, OPEN
        if self.phase == 2:  # close
            if self.timer >= self.grasp_steps:
                self.next_phase()
            return grasp, CLOSE
        if self.phase == 3:  # lift (or, on an empty grasp, open and start over)
            gap = float(raw["robot0_gripper_qpos"][0] - raw["robot0_gripper_qpos"][1])
            if self.timer > 5 and gap < self.empty_gap:
                self.phase, self.timer, self.lift_from = 0, 0, None
                return grasp + [0.0, 0.0, self.hover], OPEN
            self.lift_from = getattr(self, "lift_from", None)
            if self.lift_from is None:
                self.lift_from = self.eef().copy()
            target = self.lift_from + [0.0, 0.0, self.carry_height]
            if self.near(target, 0.02, 0.02):
                self.next_phase()
            return target, CLOSE
        place = self.place_point(raw)
        if place is None:
            return self.lift_from + [0.0, 0.0, self.carry_height], CLOSE
        if self.phase == 4:  # carry above the place point
            self.yaw_goal = self.carry_yaw(raw)
            target = place.copy()
            target[2] = max(place[2] + self.hover, self.lift_from[2] + self.carry_height)
            if self.near(target, self.carry_tol, 0.03) and self.yaw_ok(0.05):
                self.next_phase()
            return target, CLOSE
        if self.phase == 5:  # lower
            if self.near(place, self.carry_tol, 0.01) or self.timer > 40:
                self.next_phase()
            return place, CLOSE
        if self.phase == 6:  # release
            if self.timer >= self.release_steps:
                self.next_phase()
            return place, OPEN
        return place + [0.0, 0.0, 0.15], OPEN  # away


class LiftExpert(PickAndPlace):
    def grasp_point(self, raw):
        return np.asarray(raw["cube_pos"], dtype=np.float64)

    def grasp_yaw(self, raw):
        return self.aligned_yaw(yaw_of(tu.quat2mat(raw["cube_quat"])))

    def place_point(self, raw):
        return None


class StackExpert(PickAndPlace):
    def grasp_point(self, raw):
        return np.asarray(raw["cubeA_pos"], dtype=np.float64)

    def grasp_yaw(self, raw):
        return self.aligned_yaw(yaw_of(tu.quat2mat(raw["cubeA_quat"])))

    def place_point(self, raw):
        # cubeA (half size 0.02) resting on cubeB (half size 0.025), a few mm of clearance.
        b = np.asarray(raw["cubeB_pos"], dtype=np.float64)
        return b + [0.0, 0.0, 0.025 + 0.02 + 0.008]


class SquareExpert(PickAndPlace):
    """Grasp the square nut by its handle, turn it square to the peg, lower it over the peg."""

    #: The handle is a bar: the grasp is symmetric under a half turn only.
    symmetry = math.pi
    #: The peg's top is 0.95 m (0.13 above the table); carry the nut above it.
    carry_height = 0.17
    hover = 0.16
    #: The nut's resting height on the table (settled), where it is released around the peg.
    rest_z = 0.835

    def __init__(self, env):
        super().__init__(env)
        nut = env.env.nuts[0]
        self.handle_site = self.sim.model.site_name2id(nut.important_sites["handle"])

    def nut_yaw(self, raw) -> float:
        return yaw_of(tu.quat2mat(raw["SquareNut_quat"]))

    def grasp_point(self, raw):
        # 1 cm out along the handle from its site, clear of the nut's ring for the fingers.
        out = tu.quat2mat(raw["SquareNut_quat"])[:, 0]
        return np.array(self.sim.data.site_xpos[self.handle_site], dtype=np.float64) + 0.01 * out

    def grasp_yaw(self, raw):
        return self.aligned_yaw(self.nut_yaw(raw))

    def carry_yaw(self, raw):
        # The peg is axis-aligned: turn the nut (held rigidly) to a multiple of a quarter turn,
        # the nearest one whose handle does not point away from the robot (the gripper holds
        # the handle, 0.054 m out from the nut's centre: pointing away, the peg is beyond reach).
        if not hasattr(self, "nut_goal"):
            yaw = self.nut_yaw(raw)
            options = [k * math.pi / 2 for k in (1, 2, 3)]
            self.nut_goal = min(options, key=lambda g: abs(wrap(g - yaw, 2 * math.pi)))
        here = yaw_of(self.eef_mat() @ self.down.T)
        return here + wrap(self.nut_goal - self.nut_yaw(raw), 2 * math.pi)

    def place_point(self, raw):
        # Where the gripper must be for the nut's centre to sit on the peg, at rest height.
        nut = np.asarray(raw["SquareNut_pos"], dtype=np.float64)
        peg = np.asarray(self.sim.data.body_xpos[self.env.env.peg1_body_id], dtype=np.float64)
        goal = np.array([peg[0], peg[1], self.rest_z])
        return self.eef() + (goal - nut)


class PickPlaceCanExpert(PickAndPlace):
    """Grasp the can from above, carry it over its bin, lower it in, release."""

    carry_height = 0.15
    hover = 0.12
    carry_tol = 0.03  # the bin's quarter is 0.2 × 0.25 m: no need to be precise
    symmetry = math.pi / 2  # a cylinder: any yaw grasps it; keep the present one

    def grasp_point(self, raw):
        return np.asarray(raw["Can_pos"], dtype=np.float64) + [0.0, 0.0, 0.02]

    def grasp_yaw(self, raw):
        return self.yaw_goal

    def place_point(self, raw):
        env = self.env.env
        # `objects` holds all four kinds (the others out of play); the can is `object_id`.
        target = np.array(env.target_bin_placements[env.object_id], dtype=np.float64)
        return target + [0.0, 0.0, 0.10]


EXPERTS = {"lift": LiftExpert, "stack": StackExpert, "square": SquareExpert, "pickplacecan": PickPlaceCanExpert}


def expert(env: ArmEnv) -> Expert:
    try:
        return EXPERTS[env.spec.name](env)
    except KeyError:
        raise ValueError(f"no scripted expert for {env.spec.name!r}") from None
