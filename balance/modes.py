"""The six control modes of the paper (§II-C, Table V), in one table.

A mode names the joints the policy controls and how actions reach them:

* **free** (FA, FL): one action per controlled joint, ``target = mid + a * half_range`` of that joint's limits;
* **parallel** (PA, PL, PLS-R, PLS-RP): the knee and ankle-pitch joints get no action of their own; they follow
  the same leg's hip pitch so that hip = ankle = theta, knee = -2 theta with theta = (pi/8)(1 + a), which keeps
  the sole parallel to the torso (thigh and shank are equally long). Every other controlled joint is free.

Joints a mode does not control are *held* at a fixed target (0 rad, the zero pose) with stiff gains.
Controlled joints are listed in the project's canonical joint order (:data:`balance.robot_spec.JOINT_NAMES`:
torso/head, left arm, right arm, left leg, right leg), which is also their order in observations and actions.
Observation size = 3 N + 24 with N controlled joints (Table III); action size = N, minus 4 in parallel modes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import robot_spec as spec

LOWER_BODY = tuple(
    f"{s}_{j}_joint" for s in "lr" for j in ("hip_roll", "hip_pitch", "knee_pitch", "ankle_pitch", "ankle_roll")
)
SHOULDER_ROLL = ("l_shoulder_roll_joint", "r_shoulder_roll_joint")
SHOULDER_PITCH = ("l_shoulder_pitch_joint", "r_shoulder_pitch_joint")
#: joints driven by the parallel scheme: joint -> (the same leg's hip pitch, weight on its scaled action)
PARALLEL_FOLLOWERS = {
    "l_knee_pitch_joint": ("l_hip_pitch_joint", -2.0),
    "l_ankle_pitch_joint": ("l_hip_pitch_joint", 1.0),
    "r_knee_pitch_joint": ("r_hip_pitch_joint", -2.0),
    "r_ankle_pitch_joint": ("r_hip_pitch_joint", 1.0),
}

#: mode -> (scheme, controlled joint set); Table V sizes are asserted in tests/test_env.py (TABLE_V)
MODE_TABLE = {
    "FA": ("free", spec.JOINT_NAMES),
    "FL": ("free", LOWER_BODY),
    "PA": ("parallel", spec.JOINT_NAMES),
    "PL": ("parallel", LOWER_BODY),
    "PLS-R": ("parallel", LOWER_BODY + SHOULDER_ROLL),
    "PLS-RP": ("parallel", LOWER_BODY + SHOULDER_ROLL + SHOULDER_PITCH),
}
MODES = tuple(MODE_TABLE)


@dataclass(frozen=True)
class Mode:
    """Everything the action and observation kernels need to know about one control mode."""

    name: str
    scheme: str
    controlled: tuple[str, ...]  # canonical order
    actions: tuple[str, ...]  # the joint each action is named after
    ctrl_joint: np.ndarray  # (N,) canonical index of each controlled joint
    ctrl_action: np.ndarray  # (N,) action index driving it
    ctrl_weight: np.ndarray  # (N,) weight on the driving action's scaled value
    ctrl_scale: np.ndarray  # (N,) half range of the driving joint [rad]
    ctrl_mid: np.ndarray  # (N,) mid range of the controlled joint [rad]
    held_joint: np.ndarray  # (23-N,) canonical indices of held joints
    held_target: np.ndarray  # (23-N,) their fixed targets [rad]

    @property
    def num_controlled(self) -> int:
        return len(self.controlled)

    @property
    def num_actions(self) -> int:
        return len(self.actions)

    @property
    def num_obs(self) -> int:
        return 3 * self.num_controlled + 24

    def gains(self, g: spec.Gains = spec.GAINS) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd) per canonical joint: controlled joints soft, held joints stiff."""
        kp = np.full(23, g.kp_held, dtype=np.float32)
        kd = np.full(23, g.kd_held, dtype=np.float32)
        kp[self.ctrl_joint] = g.kp_controlled
        kd[self.ctrl_joint] = g.kd_controlled
        return kp, kd


def get_mode(name: str) -> Mode:
    if name not in MODE_TABLE:
        raise ValueError(f"unknown control mode {name!r}; allowed: {', '.join(MODES)}")
    scheme, joints = MODE_TABLE[name]
    controlled = tuple(n for n in spec.JOINT_NAMES if n in set(joints))
    followers = PARALLEL_FOLLOWERS if scheme == "parallel" else {}
    actions = tuple(n for n in controlled if n not in followers)
    lim = {j.name: (j.lower, j.upper) for j in spec.REVOLUTE_JOINTS}

    def mid(n):
        return 0.5 * (lim[n][0] + lim[n][1])

    def half(n):
        return 0.5 * (lim[n][1] - lim[n][0])

    ctrl_action, ctrl_weight, ctrl_scale = [], [], []
    for n in controlled:
        src, w = followers.get(n, (n, 1.0))
        ctrl_action.append(actions.index(src))
        ctrl_weight.append(w)
        ctrl_scale.append(half(src))
    held = [i for i, n in enumerate(spec.JOINT_NAMES) if n not in controlled]
    return Mode(
        name=name,
        scheme=scheme,
        controlled=controlled,
        actions=actions,
        ctrl_joint=np.array([spec.JOINT_NAMES.index(n) for n in controlled], dtype=np.int32),
        ctrl_action=np.array(ctrl_action, dtype=np.int32),
        ctrl_weight=np.array(ctrl_weight, dtype=np.float32),
        ctrl_scale=np.array(ctrl_scale, dtype=np.float32),
        ctrl_mid=np.array([mid(n) for n in controlled], dtype=np.float32),
        held_joint=np.array(held, dtype=np.int32),
        held_target=np.clip(
            np.zeros(len(held)),
            [lim[spec.JOINT_NAMES[i]][0] for i in held],
            [lim[spec.JOINT_NAMES[i]][1] for i in held],
        ).astype(np.float32),
    )
