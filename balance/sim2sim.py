"""Sim-to-sim: an exported ONNX policy in a second simulator, MuJoCo's C engine (the ``mujoco`` package, CPU).

``python -m balance.sim2sim <checkpoint | run dir | exported dir> [episodes=100] [tolerance_episodes=20] [seed=...]``

The policy trained in Newton (MuJoCo Warp) runs in a scene that MuJoCo compiles from the same spec
(:mod:`balance.mjcf`, built from :mod:`balance.robot_spec`), with everything around the physics done here in numpy
exactly as the env's Warp kernels do it:

* **reset** as ``kernels/reset.py``: robot, board and roller at ``spec.scene_layout`` with identity orientations
  and zero velocity, every joint at 0 + U(±joint_pos_noise) clamped to its limits with a velocity
  U(±joint_vel_noise); previous targets = the controlled joints' initial positions (numpy's RNG, not Warp's);
* **actions** as ``kernels/actions.py`` (clip to [-1, 1], free ``mid + a * half_range``, parallel legs, held
  joints at 0, clamped), without action noise (evaluation runs with randomization off);
* **physics**: ``substeps`` ``mj_step`` per control step, PD targets in ``ctrl``, pushes in ``xfrc_applied`` at the
  torso COM (world frame), then kinematics refreshed (Newton evaluates forward kinematics after its step);
* **terminations** as ``kernels/terminations.py`` (torso below 0.35 m, board touching the ground, left foot more
  than 0.08 m from its ideal spot, board yaw beyond 5°, a non-foot robot shape below the ground epsilon, time-out,
  non-finite state), **reward** as ``kernels/rewards.py`` (paper or reference variant);
* **observation** as ``kernels/observations.py`` (:func:`observation`, Table III order, or the deployable
  on-board-sensor set of ``compute_deployable_observations`` with its noise and latency options).

Validation: ``episodes`` episodes of at most ``max_episode_length`` (1000) steps; steps alive mean ± std.
Disturbance tolerance as :mod:`balance.evaluation`: no time limit, a push of ``k * push_increment`` N every
``push_interval`` steps for ``push_duration`` steps in a fresh random direction, tolerance = the last force
survived; an episode still up after ``tolerance_max_steps`` steps is censored at the last force it survived.

Writes ``sim2sim.json`` beside the checkpoint (or in ``out_dir``) and prints one line. Bad input: one
``error: ...`` line on stderr, exit 2.
"""

from __future__ import annotations

import datetime
import json
import math
import sys
import time
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Optional

import numpy as np

from . import robot_spec as spec
from .modes import get_mode

USAGE = "usage: python -m balance.sim2sim <checkpoint.pt | run_dir | exported_dir> [key=value ...]"
PI = 3.14159265358979  # kernels/common.py's PI
# termination reason bits (kernels/terminations.py REASONS)
TORSO_LOW, BOARD_GROUND, FOOT_FAR, BOARD_YAW, BODY_GROUND, TIME_OUT, NON_FINITE = 1, 2, 4, 8, 16, 32, 64
FAILURES = TORSO_LOW | BOARD_GROUND | FOOT_FAR | BOARD_YAW | BODY_GROUND
REASONS = {1: "torso_low", 2: "board_ground", 4: "foot_far", 8: "board_yaw", 16: "body_ground", 32: "time_out",
           64: "non_finite"}
#: Table III terms after the 3 N joint terms (kernels/observations.py TAIL_TERMS)
TAIL_TERMS = (("root_ang_vel", 3), ("root_euler", 3), ("root_pos", 3), ("l_foot_rel", 3), ("r_foot_rel", 3),
              ("l_foot_dist", 1), ("up_proj", 1), ("board_pos", 3), ("board_angle", 1), ("roller_pos", 3))
DEPLOYABLE_TERMS = (("imu_ang_vel", 3), ("imu_gravity", 3))
BOARD_IMU_TERMS = (("board_imu_angle", 1), ("board_imu_rate", 1))
ROLLER_SENSOR_TERMS = (("roller_offset", 1),)
#: balance/env.py SENSOR_NOISE: joint pos, joint vel, gyro, gravity, board angle, board rate, roller offset
SENSOR_NOISE = (0.005, 0.05, 0.02, 0.01, 0.005, 0.02, 0.005)


from .cli import UsageError, split_options  # noqa: E402


# ---------------------------------------------------------------------------------------------------- math
def wrap_angle(a):
    """kernels/common.py wrap_angle: to (-pi, pi]."""
    return a - 2.0 * PI * np.ceil((a - PI) / (2.0 * PI))


def euler_xyz(q_xyzw) -> np.ndarray:
    """kernels/common.py euler_xyz (Isaac Gym's get_euler_xyz), each angle wrapped."""
    x, y, z, w = q_xyzw
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wrap_angle(np.array([roll, pitch, yaw]))


def _xyzw(q_wxyz) -> np.ndarray:
    return np.array([q_wxyz[1], q_wxyz[2], q_wxyz[3], q_wxyz[0]])


def obs_layout(n: int, obs: str = "paper", board_imu: bool = True, roller_sensor: bool = False,
               history: int = 1) -> dict[str, slice]:
    """Named slices of the policy observation (kernels/observations.py obs_layout / deployable_layout: the newest
    deployable reading, then ``history - 1`` older ones as ``<name>[t-k]``)."""
    out = {"joint_pos": slice(0, n), "joint_vel": slice(n, 2 * n), "prev_target": slice(2 * n, 3 * n)}
    terms = TAIL_TERMS if obs == "paper" else \
        DEPLOYABLE_TERMS + (BOARD_IMU_TERMS if board_imu else ()) + (ROLLER_SENSOR_TERMS if roller_sensor else ())
    k = 3 * n
    for name, size in terms:
        out[name] = slice(k, k + size)
        k += size
    frame = dict(out)
    for age in range(1, history if obs != "paper" else 1):
        for name, sl in frame.items():
            out[f"{name}[t-{age}]"] = slice(sl.start + age * k, sl.stop + age * k)
    return out


# ---------------------------------------------------------------------------------------------------- actions
def map_actions(actions, mode) -> tuple[np.ndarray, np.ndarray]:
    """kernels/actions.py map_actions without noise: (PD targets per canonical joint (23,), previous targets of the
    controlled joints after the mapping, before clamping (N,))."""
    a = np.clip(np.asarray(actions, dtype=np.float64).reshape(-1), -1.0, 1.0)
    if a.shape[0] != mode.num_actions:
        raise ValueError(f"expected {mode.num_actions} actions for mode {mode.name}, got {a.shape[0]}")
    lower = np.array([j.lower for j in spec.REVOLUTE_JOINTS])
    upper = np.array([j.upper for j in spec.REVOLUTE_JOINTS])
    t = mode.ctrl_mid + mode.ctrl_weight * a[mode.ctrl_action] * mode.ctrl_scale
    target = np.zeros(23)
    target[mode.ctrl_joint] = t
    target[mode.held_joint] = mode.held_target
    return np.clip(target, lower, upper), t.astype(np.float64)


# ---------------------------------------------------------------------------------------------------- the model
@dataclass
class Ids:
    """Indices into a compiled model: bodies, joint addresses (canonical order), free-joint addresses."""

    torso: int
    l_foot: int
    r_foot: int
    board: int
    roller: int
    qadr: np.ndarray  # (23,) qpos address of each canonical joint
    vadr: np.ndarray  # (23,) qvel address
    root_q: int
    root_v: int
    board_q: int  # -1: welded to the right foot
    roller_q: int  # -1: fixed or absent
    shapes: list  # robot collision shapes other than the feet: (body id, kind, pos, size) as the kernel has them


def model_ids(model) -> Ids:
    import mujoco

    def bid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    jids = [jid(n) for n in spec.JOINT_NAMES]
    shapes = []
    for lk in spec.LINKS:
        if lk.name in spec.FOOT_LINKS:
            continue
        for s in lk.shapes:
            if s.kind == "box":
                shapes.append((bid(lk.name), 0, np.asarray(s.pos), 0.5 * np.asarray(s.size)))
            else:
                shapes.append((bid(lk.name), 1, np.asarray(s.pos), (s.size[0], 0.5 * s.size[1], "XYZ".index(s.axis))))

    def qadr(name):
        j = jid(name)
        return int(model.jnt_qposadr[j]) if j >= 0 else -1

    return Ids(torso=bid("torso_link"), l_foot=bid("l_foot_link"), r_foot=bid("r_foot_link"), board=bid("board"),
               roller=bid("roller"), qadr=np.array([model.jnt_qposadr[j] for j in jids]),
               vadr=np.array([model.jnt_dofadr[j] for j in jids]), root_q=qadr("root"),
               root_v=int(model.jnt_dofadr[jid("root")]), board_q=qadr("board_root"), roller_q=qadr("roller_root"),
               shapes=shapes)


def refresh_kinematics(model, data) -> None:
    """Body poses, COM frames and velocities of the current qpos / qvel (after ``mj_step`` they are those of the
    last substep's start)."""
    import mujoco

    mujoco.mj_kinematics(model, data)
    mujoco.mj_comPos(model, data)
    mujoco.mj_comVel(model, data)


def body_velocity(model, data, body: int) -> tuple[np.ndarray, np.ndarray]:
    """(angular, linear at the COM) velocity of a body, world frame (Newton's ``body_qd``)."""
    import mujoco

    res = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, res, 0)
    return res[:3], res[3:]


def _pose(data, body):
    return data.xpos[body].copy(), _xyzw(data.xquat[body]), data.xmat[body].reshape(3, 3)


def observation(model, data, ids: Ids, mode, prev_target) -> np.ndarray:
    """The Table III observation (3 N + 24) from MuJoCo's state, as kernels/observations.py compute_observations:
    controlled joint positions, velocities, previous targets; torso angular velocity (world), roll/pitch/yaw
    (wrapped), position; left and right foot minus torso (world); left foot distance to its ideal spot; torso up
    projection; board position (top-face centre), board roll (wrapped); roller position."""
    n = mode.num_controlled
    ctrl = mode.ctrl_joint
    p, q, rot = _pose(data, ids.torso)
    ang, _ = body_velocity(model, data, ids.torso)
    lf, rf = data.xpos[ids.l_foot], data.xpos[ids.r_foot]
    bp, bq, brot = _pose(data, ids.board)
    ideal = bp + brot @ np.asarray(spec.IDEAL_LEFT_FOOT_IN_BOARD)
    obs = np.empty(3 * n + 24)
    obs[:n] = data.qpos[ids.qadr[ctrl]]
    obs[n:2 * n] = data.qvel[ids.vadr[ctrl]]
    obs[2 * n:3 * n] = prev_target
    k = 3 * n
    obs[k:k + 3] = ang
    obs[k + 3:k + 6] = euler_xyz(q)
    obs[k + 6:k + 9] = p
    obs[k + 9:k + 12] = lf - p
    obs[k + 12:k + 15] = rf - p
    obs[k + 15] = np.linalg.norm(lf - ideal)
    obs[k + 16] = rot[2, 2]  # z of the torso's up axis
    obs[k + 17:k + 20] = bp
    obs[k + 20] = euler_xyz(bq)[0]
    obs[k + 21:k + 24] = data.xpos[ids.roller]
    return obs


def deployable_reading(model, data, ids: Ids, mode, prev_target, board_imu: bool = True,
                       roller_sensor: bool = False) -> np.ndarray:
    """One deployable reading before noise, latency and history (kernels/observations.py
    compute_deployable_observations): encoders, previous targets, torso gyro and gravity direction in the torso
    frame, (board_imu) the board roll angle and its roll rate about the board's own x axis, and (roller_sensor)
    the roller centre's offset along the board's y axis from the board's origin, board frame."""
    ctrl = mode.ctrl_joint
    _, _, rot = _pose(data, ids.torso)
    ang, _ = body_velocity(model, data, ids.torso)
    out = [data.qpos[ids.qadr[ctrl]], data.qvel[ids.vadr[ctrl]], np.asarray(prev_target, dtype=np.float64),
           rot.T @ ang, rot.T @ np.array([0.0, 0.0, -1.0])]
    if board_imu:
        _, bq, brot = _pose(data, ids.board)
        bang, _ = body_velocity(model, data, ids.board)
        out += [[euler_xyz(bq)[0]], [(brot.T @ bang)[0]]]
    if roller_sensor:
        bp, _, brot = _pose(data, ids.board)
        out += [[(brot.T @ (data.xpos[ids.roller] - bp))[1]]]
    return np.concatenate([np.asarray(v, dtype=np.float64).reshape(-1) for v in out])


def _box_lowest_z(p, rot, center, half) -> float:
    c = p + rot @ center
    return float(c[2] - np.abs(rot[2, :]) @ np.asarray(half))


def _capsule_lowest_z(p, rot, center, radius, half_length, axis) -> float:
    c = p + rot @ center
    return float(c[2] - abs(rot[2, axis] * half_length) - radius)


def terminations(data, ids: Ids, ep_len: int, cfg: dict) -> int:
    """Reason bits of kernels/terminations.py compute_terminations for the current state (``ep_len`` = steps
    taken in the episode, this one included)."""
    if not (np.isfinite(data.qpos).all() and np.isfinite(data.qvel).all()):
        return NON_FINITE
    r = 0
    p, _, _ = _pose(data, ids.torso)
    if p[2] < cfg["torso_min_z"]:
        r |= TORSO_LOW
    bp, bq, brot = _pose(data, ids.board)
    b = spec.BOARD
    if _box_lowest_z(bp, brot, np.asarray(b.com), b.half_extents) < cfg["ground_eps"]:
        r |= BOARD_GROUND
    ideal = bp + brot @ np.asarray(spec.IDEAL_LEFT_FOOT_IN_BOARD)
    if np.linalg.norm(data.xpos[ids.l_foot] - ideal) > cfg["foot_max_dist"]:
        r |= FOOT_FAR
    if abs(euler_xyz(bq)[2]) > math.radians(cfg["board_max_yaw_deg"]):
        r |= BOARD_YAW
    for body, kind, pos, size in ids.shapes:
        sp, srot = data.xpos[body], data.xmat[body].reshape(3, 3)
        z = _box_lowest_z(sp, srot, pos, size) if kind == 0 else _capsule_lowest_z(sp, srot, pos, *size)
        if z < cfg["ground_eps"]:
            r |= BODY_GROUND
            break
    if cfg["time_out"] and ep_len >= cfg["max_episode_length"]:
        r |= TIME_OUT
    return r


def reward(model, data, ids: Ids, reason: int, cfg: dict) -> tuple[float, np.ndarray]:
    """kernels/rewards.py compute_rewards: (reward, the four terms)."""
    if reason & NON_FINITE:
        return 0.0, np.zeros(4)
    bp, bq, brot = _pose(data, ids.board)
    theta = euler_xyz(bq)[0]
    proj = min(1.0, max(0.0, data.xmat[ids.torso].reshape(3, 3)[2, 2]))
    ang, lin = body_velocity(model, data, ids.board)
    d = float(np.linalg.norm(data.xpos[ids.l_foot] - (bp + brot @ np.asarray(spec.IDEAL_LEFT_FOOT_IN_BOARD))))
    t0 = 1.0 - cfg["board_weight"] * theta * theta
    t1 = -(1.0 - proj)
    if cfg["reward"] == "reference":
        t2, t3 = -float(np.linalg.norm(lin)), d
    else:
        t2, t3 = -float(np.linalg.norm(ang)), 1.0 - cfg["foot_weight"] * d * d
    terms = np.array([t0, t1, t2, t3])
    r = cfg["failure_reward"] if reason & FAILURES else float(terms.sum())
    return r, terms


def state_from_newton(model, ids: Ids, scene, world: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of this model for world ``world`` of a Newton :class:`balance.scene.Scene` (the same scene
    variant): canonical joints one to one; free bodies from Newton's ``body_q`` / ``body_qd`` (pose; COM velocity
    and angular velocity, world frame) to MuJoCo's free joint (origin position, quaternion w-first; origin velocity
    in the world frame, angular velocity in the body frame)."""
    import mujoco

    lay = scene.layout
    jq = scene.joint_q()[world].astype(np.float64)
    jqd = scene.state_0.joint_qd.numpy().reshape(scene.num_worlds, lay.dofs_per_world)[world].astype(np.float64)
    bq = scene.body_q()[world].astype(np.float64)
    bqd = scene.state_0.body_qd.numpy().reshape(scene.num_worlds, lay.bodies_per_world, 6)[world].astype(np.float64)
    qpos = model.qpos0.copy()
    qvel = np.zeros(model.nv)
    qpos[ids.qadr] = jq[lay.joint_coord]
    qvel[ids.vadr] = jqd[lay.joint_dof]
    for name, qa in (("torso_link", ids.root_q), ("board", ids.board_q), ("roller", ids.roller_q)):
        if qa < 0:
            continue
        b = lay.body[name]
        p, q = bq[b, :3], bq[b, 3:]
        qpos[qa:qa + 3] = p
        qpos[qa + 3:qa + 7] = (q[3], q[0], q[1], q[2])
        rot = spec.rot_from_quat(q)
        v_com, w = bqd[b, :3], bqd[b, 3:]
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        va = int(model.jnt_dofadr[model.body_jntadr[body]])
        qvel[va:va + 3] = v_com - np.cross(w, rot @ model.body_ipos[body])
        qvel[va + 3:va + 6] = rot.T @ w
    return qpos, qvel


# ---------------------------------------------------------------------------------------------------- the env
#: EnvConfig fields this simulator reads (the rest configure Newton's buffers, randomization or training)
ENV_KEYS = ("mode", "reward", "failure_reward", "board_weight", "foot_weight", "max_episode_length", "time_out",
            "torso_min_z", "foot_max_dist", "board_max_yaw_deg", "ground_eps", "joint_pos_noise", "joint_vel_noise",
            "obs", "board_imu", "sensor_noise", "obs_latency", "roller_sensor", "obs_history", "scene")


class MujocoBalanceEnv:
    """One world of the balance task in MuJoCo C, with the Newton env's semantics (see the module docstring).

    ``cfg``: the env settings (``EnvConfig.to_dict()``, or any dict with :data:`ENV_KEYS`). ``reset(rng)`` ->
    obs; ``step(action, push=None)`` -> (obs, reward, reason bits); the caller resets after a non-zero
    ``reason & (FAILURES | TIME_OUT | NON_FINITE)``."""

    def __init__(self, cfg: dict, effort_limit: str = "joint", model=None):
        from .mjcf import MjcfOptions, build_model

        import mujoco

        self.cfg = {k: cfg[k] for k in ENV_KEYS}
        self.mode = get_mode(cfg["mode"])
        kp, kd = self.mode.gains()
        self.opts = MjcfOptions.from_scene(cfg["scene"], kp, kd, effort_limit=effort_limit)
        self.model = model if model is not None else build_model(self.opts)
        self.data = mujoco.MjData(self.model)
        self.ids = model_ids(self.model)
        self.substeps = int(self.opts.substeps)
        self.deployable = self.cfg["obs"] == "deployable"
        n = self.mode.num_controlled
        self.frame = 3 * n + 6 + (2 if self.cfg["board_imu"] else 0) + (1 if self.cfg["roller_sensor"] else 0)
        self.history = int(self.cfg["obs_history"]) if self.deployable else 1
        self.num_obs = self.frame * self.history if self.deployable else 3 * n + 24
        self.num_actions = self.mode.num_actions
        self.noise = np.asarray(SENSOR_NOISE if self.cfg["sensor_noise"] else (0.0,) * len(SENSOR_NOISE))
        self.lower = np.array([j.lower for j in spec.REVOLUTE_JOINTS])
        self.upper = np.array([j.upper for j in spec.REVOLUTE_JOINTS])
        self.prev_target = np.zeros(n)
        self.ep_len = 0
        self.rng = np.random.default_rng(0)
        self._held = None
        self._frames = None  # (history, frame): the actor's readings, newest first

    # ------------------------------------------------------------------ state
    def reset(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """The env's reset (kernels/reset.py) with numpy's RNG; returns the first observation."""
        import mujoco

        if rng is not None:
            self.rng = rng
        m, d, ids, c = self.model, self.data, self.ids, self.cfg
        mujoco.mj_resetData(m, d)  # qpos0: the layout, identity orientations, joints at 0; zero velocity
        pn, vn = float(c["joint_pos_noise"]), float(c["joint_vel_noise"])
        for j in range(23):  # the kernel's draw order: position, then velocity, per canonical joint
            d.qpos[ids.qadr[j]] = np.clip(self.rng.uniform(-pn, pn), self.lower[j], self.upper[j])
            d.qvel[ids.vadr[j]] = self.rng.uniform(-vn, vn)
        self.prev_target = d.qpos[ids.qadr[self.mode.ctrl_joint]].copy()
        self.ep_len = 0
        mujoco.mj_forward(m, d)
        return self._observe(reset=True)

    def set_state(self, qpos, qvel, prev_target) -> np.ndarray:
        """Put an exact state in (tests: the Newton env's), clear the solver's warm start; returns the obs."""
        import mujoco

        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[:] = qpos
        self.data.qvel[:] = qvel
        self.prev_target = np.asarray(prev_target, dtype=np.float64).copy()
        self.ep_len = 0
        mujoco.mj_forward(self.model, self.data)
        return self._observe(reset=True)

    def _observe(self, reset: bool) -> np.ndarray:
        m, d, ids = self.model, self.data, self.ids
        if not self.deployable:
            return observation(m, d, ids, self.mode, self.prev_target)
        imu, roller = bool(self.cfg["board_imu"]), bool(self.cfg["roller_sensor"])
        v = deployable_reading(m, d, ids, self.mode, self.prev_target, imu, roller)
        n = self.mode.num_controlled
        if self.noise.any():
            std = np.concatenate([np.full(n, self.noise[0]), np.full(n, self.noise[1]), np.zeros(n),
                                  np.full(3, self.noise[2]), np.full(3, self.noise[3]),
                                  [self.noise[4], self.noise[5]] if imu else [], [self.noise[6]] if roller else []])
            v = v + std * self.rng.standard_normal(len(v))
        cur = v if (reset or self._held is None or not int(self.cfg["obs_latency"])) else self._held.copy()
        cur[2 * n:3 * n] = v[2 * n:3 * n]  # the previous targets are the controller's own: never late
        self._held = v
        if reset or self._frames is None:
            self._frames = np.tile(cur, (self.history, 1))
        else:
            self._frames = np.concatenate([cur[None], self._frames[:-1]])
        return self._frames.reshape(-1).copy()

    # ------------------------------------------------------------------ step
    def step(self, action, push=None) -> tuple[np.ndarray, float, int]:
        """One control step: targets, ``substeps`` physics steps with ``push`` [N] (world frame) at the torso COM,
        terminations, reward, observation. Returns (obs, reward, reason bits)."""
        import mujoco

        m, d, ids = self.model, self.data, self.ids
        self.ep_len += 1
        target, self.prev_target = map_actions(action, self.mode)
        d.ctrl[:] = target
        d.xfrc_applied[ids.torso, :3] = 0.0 if push is None else np.asarray(push, dtype=np.float64)
        for _ in range(self.substeps):
            mujoco.mj_step(m, d)
        d.xfrc_applied[ids.torso, :3] = 0.0
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return np.zeros(self.num_obs), 0.0, NON_FINITE
        refresh_kinematics(m, d)
        reason = terminations(d, ids, self.ep_len, self.cfg)
        r, _ = reward(m, d, ids, reason, self.cfg)
        return self._observe(reset=False), r, reason


# ---------------------------------------------------------------------------------------------------- protocol
@dataclass
class Push:
    """balance.evaluation.PushSchedule in numpy (the same formulas)."""

    interval: int = 120
    increment: float = 10.0
    duration: int = 1
    direction: str = "horizontal"

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        if self.direction == "horizontal":
            a = rng.random() * 2 * math.pi
            return np.array([math.cos(a), math.sin(a), 0.0])
        v = rng.standard_normal(3)
        return v / max(np.linalg.norm(v), 1e-9)

    def force(self, t: int, direction: np.ndarray) -> np.ndarray:
        on = (t % self.interval) < self.duration
        return direction * ((t // self.interval) * self.increment * on)

    def survived(self, t: int) -> float:
        return max(t // self.interval - 1, 0) * self.increment


def run_episode(env: MujocoBalanceEnv, policy, rng, push: Push | None = None, max_steps: int | None = None) -> dict:
    """One episode until a failure, a time-out, a non-finite state or ``max_steps`` (censored)."""
    obs = env.reset(rng)
    total, t, direction = 0.0, 0, np.zeros(3)
    reason = 0
    while max_steps is None or t < max_steps:
        f = None
        if push is not None:
            if t % push.interval == 0:
                direction = push.draw(rng)
            f = push.force(t, direction)
        obs, r, reason = env.step(policy(obs), f)
        total += r
        if reason & (FAILURES | TIME_OUT | NON_FINITE):
            return dict(length=t + 1, last_t=t, reward=total, reason=reason, failed=bool(reason & FAILURES),
                        censored=False)
        t += 1
    return dict(length=t, last_t=t, reward=total, reason=reason, failed=False, censored=True)


def _stat(x, fn):
    x = np.asarray(x, dtype=np.float64)
    return float(fn(x)) if x.size else None


def validation(env: MujocoBalanceEnv, policy, n: int, seed: int) -> dict:
    t0 = time.time()
    rng = np.random.default_rng([seed, 1])
    eps = [run_episode(env, policy, rng) for _ in range(n)]
    length = [e["length"] for e in eps]
    counts = {name: sum(1 for e in eps if e["reason"] & bit) for bit, name in REASONS.items()}
    return {
        "episodes": n, "max_episode_length": int(env.cfg["max_episode_length"]),
        "steps_mean": _stat(length, np.mean), "steps_std": _stat(length, np.std),
        "steps_min": int(min(length)) if n else None, "steps_max": int(max(length)) if n else None,
        "reward_mean": _stat([e["reward"] for e in eps], np.mean),
        "reward_std": _stat([e["reward"] for e in eps], np.std),
        "failures": sum(e["failed"] for e in eps), "time_outs": counts["time_out"],
        "non_finite": counts["non_finite"], "terminations": counts, "steps": length,
        "wall_time_s": round(time.time() - t0, 3),
    }


def tolerance(env: MujocoBalanceEnv, policy, n: int, push: Push, seed: int, max_steps: int) -> dict:
    t0 = time.time()
    rng = np.random.default_rng([seed, 2])
    eps = [run_episode(env, policy, rng, push=push, max_steps=max_steps) for _ in range(n)]
    survived = np.array([push.survived(e["last_t"]) for e in eps])
    level = np.array([e["last_t"] // push.interval for e in eps])
    censored = np.array([e["censored"] for e in eps], dtype=bool)
    fatal = level * push.increment
    return {
        "episodes": n, "push_dir": push.direction, "push_duration_steps": int(push.duration),
        "push_duration_s": float(push.duration * env.opts.control_dt), "push_interval_steps": int(push.interval),
        "push_increment_n": float(push.increment), "push_point": "torso_link COM (the robot's root), world frame",
        "tolerance_mean": _stat(survived, np.mean), "tolerance_std": _stat(survived, np.std),
        "tolerance_min": _stat(survived, np.min), "tolerance_max": _stat(survived, np.max),
        "fatal_force_mean": _stat(fatal[~censored], np.mean),
        "fell_before_first_push": int(((level == 0) & ~censored).sum()), "censored": int(censored.sum()),
        "non_finite": sum(1 for e in eps if e["reason"] & NON_FINITE),
        "steps_alive_mean": _stat([e["length"] for e in eps], np.mean), "tolerances": survived.tolist(),
        "wall_time_s": round(time.time() - t0, 3),
    }


class OnnxPolicy:
    """The exported policy (``obs`` (batch, num_obs) -> ``actions``), one observation at a time."""

    def __init__(self, path: Path):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise UsageError(f"{path} is not a loadable ONNX model ({type(e).__name__}: "
                             f"{(str(e).splitlines() or [''])[0][:160]})") from None
        inp, outs = self.session.get_inputs(), self.session.get_outputs()
        if len(inp) != 1 or inp[0].name != "obs" or not any(o.name == "actions" for o in outs):
            raise UsageError(f"{path} is not an exported policy (expected input 'obs' and output 'actions')")
        self.num_obs = inp[0].shape[-1] if isinstance(inp[0].shape[-1], int) else None
        act = next(o for o in outs if o.name == "actions")
        self.num_actions = act.shape[-1] if isinstance(act.shape[-1], int) else None

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        return self.session.run(["actions"], {"obs": x})[0][0]


# ---------------------------------------------------------------------------------------------------- CLI
@dataclass
class Sim2SimConfig:
    """``python -m balance.sim2sim`` options (``key=value`` after the path)."""

    episodes: int = 100  # validation episodes (<= max_episode_length steps each; 0: skip)
    tolerance_episodes: int = 20  # disturbance-test episodes (0: skip)
    seed: Optional[int] = None  # None: the run's training seed
    mode: Optional[str] = None  # must match the run's mode when given
    config: Optional[str] = None  # the run's config.yaml or checkpoint, when the path does not lead to it
    max_episode_length: int = 1000
    push_dir: str = "horizontal"  # horizontal | 3d
    push_duration: int = 1
    push_interval: int = 120
    push_increment: float = 10.0
    tolerance_max_steps: int = 24000  # per episode; an episode still up then is censored
    effort_limit: str = "joint"  # joint: actuatorfrcrange on the joint (as Newton compiles it) | actuator: forcerange
    out_dir: Optional[str] = None  # None: beside the checkpoint (the exported folder's parent)
    sensor_noise: Optional[bool] = None  # obs=deployable: sensor noise other than the run's (None: as trained)
    obs_latency: Optional[int] = None  # obs=deployable: 0 or 1 control step of latency (None: as trained)


def parse_args(argv: list[str]) -> tuple[Path, Sim2SimConfig]:
    if not argv:
        raise UsageError(f"missing checkpoint or exported folder; {USAGE}")
    path, rest = argv[0], argv[1:]
    if "=" in path:
        raise UsageError(f"the first argument must be a checkpoint, run folder or exported folder, got {path!r}; "
                         f"{USAGE}")
    types = {f.name: f.type for f in fields(Sim2SimConfig)}
    vals = {}
    for k, v in split_options(rest, Sim2SimConfig):
        typ = str(types[k])
        try:
            if v.lower() in ("null", "none") and "Optional" in typ:
                vals[k] = None
            elif "bool" in typ:
                if v.lower() not in ("true", "false"):
                    raise UsageError(f"{k}={v!r} is not allowed; allowed: true, false")
                vals[k] = v.lower() == "true"
            elif "int" in typ:
                vals[k] = int(v)
            elif "float" in typ:
                vals[k] = float(v)
            else:
                vals[k] = v
        except ValueError:
            raise UsageError(f"{k}={v!r} is not allowed; it must be {'an integer' if 'int' in typ else 'a number'}") \
                from None
    o = Sim2SimConfig(**vals)
    for k in ("episodes", "tolerance_episodes"):
        if getattr(o, k) < 0:
            raise UsageError(f"{k}={getattr(o, k)} is not allowed; it must be >= 0")
    for k in ("max_episode_length", "push_interval", "tolerance_max_steps"):
        if getattr(o, k) < 1:
            raise UsageError(f"{k}={getattr(o, k)} is not allowed; it must be >= 1")
    if o.push_dir not in ("horizontal", "3d"):
        raise UsageError(f"push_dir={o.push_dir!r} is not allowed; allowed: horizontal, 3d")
    if not 1 <= o.push_duration <= o.push_interval:
        raise UsageError(f"push_duration={o.push_duration} is not allowed; it must be in 1..{o.push_interval}")
    if not o.push_increment > 0:
        raise UsageError(f"push_increment={o.push_increment} is not allowed; it must be > 0")
    if o.effort_limit not in ("joint", "actuator"):
        raise UsageError(f"effort_limit={o.effort_limit!r} is not allowed; allowed: joint, actuator")
    return Path(path), o


def _config_from(path: Path) -> tuple[dict, Path | None]:
    """A run config from a config.yaml or a checkpoint; (config, checkpoint or None)."""
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            cfg = yaml.safe_load(path.read_text())
        except Exception as e:
            raise UsageError(f"config {path} is not readable YAML ({type(e).__name__})") from None
        return cfg, None
    from . import training

    try:
        ckpt = training.load_checkpoint(path)
        return training.checkpoint_config(ckpt, path), path
    except training.UsageError as e:
        raise UsageError(str(e)) from None


def resolve(path: Path, opts: Sim2SimConfig) -> dict:
    """The policy file, the run config and where to write, from the command line's path."""
    path = path.expanduser()
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    ckpt = None
    if path.is_file() and path.suffix == ".onnx":
        exported = path.parent
        onnx = path
    elif path.is_file():
        ckpt = path
        exported = path.parent / "exported"
        onnx = exported / "policy.onnx"
    elif (path / "policy.onnx").is_file():
        exported, onnx = path, path / "policy.onnx"
    else:
        found = sorted((int(f.stem[6:]), f) for f in path.glob("model_*.pt") if f.stem[6:].isdigit())
        if not found:
            raise UsageError(f"{path} holds neither an exported policy (policy.onnx) nor checkpoints (model_<it>.pt)")
        ckpt = found[-1][1]
        exported = path / "exported"
        onnx = exported / "policy.onnx"
    if not onnx.is_file():
        raise UsageError(f"no exported policy at {onnx}; export it first: python play.py {ckpt or path} export=true "
                         "episodes=0 tolerance_episodes=0")
    cfg = None
    if opts.config is not None:
        c = Path(opts.config).expanduser()
        if not c.is_file():
            raise UsageError(f"config={c} does not exist")
        cfg, ck = _config_from(c)
        ckpt = ckpt or ck
    elif ckpt is not None:
        cfg, _ = _config_from(ckpt)
    else:
        for c in (exported / "config.yaml", exported.parent / "config.yaml"):
            if c.is_file():
                cfg, _ = _config_from(c)
                break
        else:
            ev = exported.parent / "eval.json"  # play.py's eval.json names the checkpoint it exported
            try:
                ck = Path(json.loads(ev.read_text())["checkpoint"]) if ev.is_file() else None
            except (ValueError, KeyError, TypeError):
                ck = None
            if ck is not None and ck.is_file():
                cfg, ckpt = _config_from(ck)
    if not isinstance(cfg, dict) or "mode" not in cfg:
        raise UsageError(f"no run config found for {path} (config.yaml beside the policy or its checkpoint, or "
                         "play.py's eval.json); pass config=<config.yaml or checkpoint>")
    beside = exported.parent  # the checkpoint's folder when the policy sits in its exported/ (play.py's layout)
    out = Path(opts.out_dir) if opts.out_dir else beside
    return dict(onnx=onnx, cfg=cfg, checkpoint=ckpt, out_dir=out, beside=beside)


def env_config(run_cfg: dict, max_episode_length: int, time_out: bool, sensors: dict | None = None) -> dict:
    """The env settings of a run (as play.py builds its env), as a dict; ``sensors``:
    :func:`balance.training.sensor_overrides`."""
    from omegaconf import OmegaConf

    from . import training
    from .env import EnvConfig

    try:
        over = training.env_overrides(OmegaConf.create(run_cfg))
    except Exception as e:  # a hand-written or foreign config: missing keys
        raise UsageError(f"the run config is not a training config.yaml ({type(e).__name__}: "
                         f"{(str(e).splitlines() or [''])[0][:160]})") from None
    over.update(randomize=False, time_out=time_out, max_episode_length=int(max_episode_length), num_envs=1,
                **(sensors or {}))
    try:
        return EnvConfig.from_dict({"mode": run_cfg["mode"], **over}).to_dict()
    except ValueError as e:
        raise UsageError(str(e)) from None


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for p in ("mujoco", "onnxruntime", "numpy"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def run(path, opts: Sim2SimConfig) -> dict:
    """Evaluate the exported policy in MuJoCo C; returns the sim2sim.json dict (also written)."""
    import os

    r = resolve(Path(path), opts)
    cfg = r["cfg"]
    mode = cfg["mode"]
    if opts.mode is not None and opts.mode != mode:
        raise UsageError(f"mode={opts.mode} does not match the run's mode {mode}")
    seed = int(cfg.get("seed", 0) if opts.seed is None else opts.seed)
    from . import training

    sensors = training.sensor_overrides(cfg, opts.sensor_noise, opts.obs_latency)
    val_cfg = env_config(cfg, opts.max_episode_length, time_out=True, sensors=sensors)
    tol_cfg = dict(val_cfg, time_out=False)
    policy = OnnxPolicy(r["onnx"])
    env = MujocoBalanceEnv(val_cfg, effort_limit=opts.effort_limit)
    if policy.num_obs is not None and policy.num_obs != env.num_obs:
        raise UsageError(f"{r['onnx']} takes {policy.num_obs} observations but the run's config (mode {mode}, "
                         f"obs={val_cfg['obs']}) gives {env.num_obs}")
    if policy.num_actions is not None and policy.num_actions != env.num_actions:
        raise UsageError(f"{r['onnx']} gives {policy.num_actions} actions but mode {mode} takes {env.num_actions}")
    import mujoco

    result = {
        "simulator": f"MuJoCo {mujoco.__version__} (C engine, CPU, float64)", "policy": str(r["onnx"].resolve()),
        "checkpoint": str(r["checkpoint"].resolve()) if r["checkpoint"] else None, "mode": mode,
        "board_attach": val_cfg["scene"]["board_attach"], "reward": val_cfg["reward"], "obs": val_cfg["obs"],
        "train_seed": cfg.get("seed"), "seed": seed, "deterministic": True, "randomize": False,
        "effort_limit": opts.effort_limit, "timestep": env.opts.timestep, "substeps": env.substeps,
        "sensor_overrides": sensors,
        "validation": None, "tolerance": None,
    }
    if opts.episodes:
        result["validation"] = validation(env, policy, opts.episodes, seed)
    if opts.tolerance_episodes:
        tenv = MujocoBalanceEnv(tol_cfg, effort_limit=opts.effort_limit, model=env.model)
        push = Push(interval=opts.push_interval, increment=opts.push_increment, duration=opts.push_duration,
                    direction=opts.push_dir)
        result["tolerance"] = tolerance(tenv, policy, opts.tolerance_episodes, push, seed, opts.tolerance_max_steps)
    ev = r["beside"] / "eval.json"
    if ev.is_file():  # the Newton numbers of the same checkpoint, for comparison
        try:
            e = json.loads(ev.read_text())
            v, t = e.get("validation") or {}, e.get("tolerance") or {}
            if v or t:
                result["newton_eval"] = {
                    "file": str(ev.resolve()), "episodes": v.get("episodes"), "steps_mean": v.get("steps_mean"),
                    "steps_std": v.get("steps_std"), "tolerance_episodes": t.get("episodes"),
                    "tolerance_mean": t.get("tolerance_mean"), "tolerance_std": t.get("tolerance_std")}
        except (ValueError, AttributeError):
            pass
    result["created"] = datetime.datetime.now().isoformat(timespec="seconds")
    result["versions"] = _versions()
    out = r["out_dir"]
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / f".sim2sim.json.tmp{os.getpid()}"
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    os.replace(tmp, out / "sim2sim.json")
    result["path"] = str(out / "sim2sim.json")
    return result


def summary_line(res: dict) -> str:
    v, t = res["validation"], res["tolerance"]
    steps = (f"steps alive {v['steps_mean']:.1f} ± {v['steps_std']:.1f} over {v['episodes']} episodes"
             if v else "steps alive – (0 episodes)")
    tol = (f"tolerance {t['tolerance_mean']:.1f} ± {t['tolerance_std']:.1f} N over {t['episodes']} episodes"
           if t else "tolerance – (0 episodes)")
    return f"sim2sim {res['mode']} ({res['simulator'].split(' (')[0]}, board_attach {res['board_attach']}): " \
           f"{steps}; {tol} -> {res['path']}"


def main(argv: list[str] | None = None) -> int:
    from . import cli

    def body(args):
        print(summary_line(run(*parse_args(args))), flush=True)

    return cli.main(argv, USAGE, Sim2SimConfig, body)


if __name__ == "__main__":
    sys.exit(main())
