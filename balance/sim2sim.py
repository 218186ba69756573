"""Sim-to-sim: an exported policy in a second simulator, MuJoCo's C engine (the ``mujoco`` package, CPU).

``python -m balance.sim2sim <checkpoint | run dir | exported dir> [episodes=100] [tolerance_episodes=20] [seed=...]``;
the options are ``key=value``, the fields of :class:`balance.config.Sim2SimConfig` (``--help`` lists them).

The policy trained in Newton (MuJoCo Warp) runs in a scene that MuJoCo compiles from the same spec
(:mod:`balance.mjcf`, built from :mod:`balance.robot_spec`), driven by the robot's own runtime and the evaluation's
protocol:

* **observation** and **actions** by :mod:`balance.deploy` (the layout of :mod:`balance.task`; the deployable
  sensors read by :func:`balance.deploy.simulated_readings`, with their noise, latency and history options);
* **domain randomization** (``randomize=true``; off by default, as in play.py): the env's mass, PD gain and
  action-noise draws (:class:`Randomization`), masses and gains drawn at every episode's start;
* **reset** as ``kernels/reset.py``: robot, board and roller at ``spec.scene_layout`` with identity orientations
  and zero velocity, every joint at 0 + U(±joint_pos_noise) clamped to its limits with a velocity
  U(±joint_vel_noise); previous targets = the controlled joints' initial positions (numpy's RNG, not Warp's);
* **physics**: ``substeps`` ``mj_step`` per control step, PD targets in ``ctrl``, pushes in ``xfrc_applied`` at the
  torso COM (world frame), then kinematics refreshed (Newton evaluates forward kinematics after its step);
* **terminations** as ``kernels/terminations.py`` (torso below 0.35 m, board touching the ground, left foot more
  than 0.08 m from its ideal spot, board yaw beyond 5°, a non-foot robot shape below the ground epsilon, time-out,
  non-finite state; the reason bits of :mod:`balance.task`), **reward** as ``kernels/rewards.py`` (paper or
  reference variant).

Validation: ``episodes`` episodes of at most ``max_episode_length`` (1000) steps; steps alive mean ± std.
Disturbance tolerance as :mod:`balance.evaluation` (its :class:`~balance.evaluation.PushSchedule`,
:func:`~balance.evaluation.run_episode` and summaries): no time limit, a push of ``k * push_increment`` N every
``push_interval`` steps for ``push_duration`` steps in a fresh random direction, tolerance = the last force
survived; an episode still up after ``tolerance_max_steps`` steps is censored at the last force it survived.

The policy is the export of the checkpoint given (``<run dir>/exported/model_<it>/``, made by ``python play.py
<checkpoint> export=true``), or an exported folder, whose ``manifest.json`` names its checkpoint (a checkpoint of
another sha256 there is refused), run by the robot's runtime (:meth:`balance.deploy.Policy.load`): ``policy.onnx``
on onnxruntime, or ``policy.npz`` in numpy (``backend=numpy``, and with ``auto`` where there is no ONNX file: git
keeps an export's ``policy.npz`` and manifest, not its ``policy.onnx``). Writes ``sim2sim.json`` into ``<run
dir>/sim2sim/model_<it>/`` for the default settings, ``<run dir>/sim2sim/model_<it>-<options that differ>/``
otherwise (:mod:`balance.outputs`), or into ``out_dir`` (not over the results of another policy or other settings;
beside a loose exported folder whose checkpoint is unknown), with paths relative to that folder; the Newton
comparison (``newton_eval``) is play.py's evaluation of the same checkpoint with the default settings (``<run
dir>/eval/model_<it>/eval.json``). Prints one line. Bad input: one ``error: ...`` line on stderr, exit 2.
"""

from __future__ import annotations

import datetime
import json
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from . import robot_spec as spec
from .config import Sim2SimConfig, draws_roller_inertia, parse_options
from .deploy import (
    POLICY_FILES,
    ActionMap,
    BodyPose,
    Observation,
    ObservationLayout,
    Policy,
    PrivilegedState,
    euler_xyz,
    has_policy,
    policy_file,
    simulated_readings,
)
from .evaluation import Progress, PushSchedule, run_episode, tolerance_summary, validation_summary
from .modes import get_mode
from .outputs import check_folder, folder_name, relative, settings, sha256, write_json
from .outputs import resolve as resolve_path  # noqa: I001 (beside this module's own resolve)
from .runs import UsageError, checkpoint_stem
from .task import BOARD_GROUND, BOARD_YAW, BODY_GROUND, FAILURES, FOOT_FAR, NON_FINITE, REASONS, TIME_OUT, TORSO_LOW

if TYPE_CHECKING:
    from .mjcf import Ids

USAGE = "usage: python -m balance.sim2sim <checkpoint.pt | run_dir | exported_dir> [key=value ...]"


# ---------------------------------------------------------------------------------------------------- the state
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


def _pose(data, body) -> BodyPose:
    q = data.xquat[body]
    return BodyPose(data.xpos[body].copy(), np.array([q[1], q[2], q[3], q[0]]), data.xmat[body].reshape(3, 3))


def privileged_state(model, data, ids: Ids) -> PrivilegedState:
    """The rigid-body state :mod:`balance.deploy` reads (Table III, the simulated sensors) from MuJoCo's data."""
    return PrivilegedState(
        torso=_pose(data, ids.torso),
        torso_ang_vel=body_velocity(model, data, ids.torso)[0],
        l_foot_pos=data.xpos[ids.l_foot].copy(),
        r_foot_pos=data.xpos[ids.r_foot].copy(),
        board=_pose(data, ids.board),
        board_ang_vel=body_velocity(model, data, ids.board)[0],
        roller_pos=data.xpos[ids.roller].copy(),
    )


def _ideal_left_foot(board: BodyPose) -> np.ndarray:
    return board.pos + board.rot @ np.asarray(spec.IDEAL_LEFT_FOOT_IN_BOARD)


def left_foot_distance(data, ids: Ids, board: BodyPose | None = None) -> float:
    """How far the free left foot is from its ideal spot on the board [m] (the ``foot_far`` termination's and the
    foot reward term's distance)."""
    board = _pose(data, ids.board) if board is None else board
    return float(np.linalg.norm(data.xpos[ids.l_foot] - _ideal_left_foot(board)))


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
    if data.xpos[ids.torso][2] < cfg["torso_min_z"]:
        r |= TORSO_LOW
    board = _pose(data, ids.board)
    b = spec.BOARD
    if _box_lowest_z(board.pos, board.rot, np.asarray(b.com), b.half_extents) < cfg["ground_eps"]:
        r |= BOARD_GROUND
    if left_foot_distance(data, ids, board) > cfg["foot_max_dist"]:
        r |= FOOT_FAR
    if abs(euler_xyz(board.quat)[2]) > math.radians(cfg["board_max_yaw_deg"]):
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
    """kernels/rewards.py compute_rewards: (reward, the four terms of balance.task.REWARD_TERMS)."""
    if reason & NON_FINITE:
        return 0.0, np.zeros(4)
    board = _pose(data, ids.board)
    theta = euler_xyz(board.quat)[0]
    proj = min(1.0, max(0.0, data.xmat[ids.torso].reshape(3, 3)[2, 2]))
    ang, lin = body_velocity(model, data, ids.board)
    d = left_foot_distance(data, ids, board)
    t0 = 1.0 - cfg["board_weight"] * theta * theta
    t1 = -(1.0 - proj)
    if cfg["reward"] == "reference":
        t2, t3 = -float(np.linalg.norm(lin)), d
    else:
        t2, t3 = -float(np.linalg.norm(ang)), 1.0 - cfg["foot_weight"] * d * d
    t3 -= cfg["foot_penalty"] * d
    terms = np.array([t0, t1, t2, t3])
    r = cfg["failure_reward"] if reason & FAILURES else float(terms.sum())
    return r, terms


# ---------------------------------------------------------------------------------------------------- the env
#: EnvConfig fields this simulator reads (the rest configure Newton's buffers, randomization or training)
ENV_KEYS = (
    "mode",
    "reward",
    "failure_reward",
    "board_weight",
    "foot_weight",
    "foot_penalty",
    "max_episode_length",
    "time_out",
    "torso_min_z",
    "foot_max_dist",
    "board_max_yaw_deg",
    "ground_eps",
    "joint_pos_noise",
    "joint_vel_noise",
    "obs",
    "board_imu",
    "sensor_noise",
    "sensor_noise_std",
    "obs_latency",
    "roller_sensor",
    "obs_history",
    "scene",
    "randomize",
    "mass_range",
    "kp_range",
    "kd_range",
    "action_noise",
    "roller_inertia_range",
)


class Randomization:
    """The env's domain randomization (paper Table IV, kernels/randomization.py and the action noise of
    kernels/actions.py) on one MuJoCo model: :meth:`draw` scales the robot links' and the board's masses (and
    inertias) by U[mass_range], the roller's inertia by U[roller_inertia_range] (when that is not [1, 1]) and the
    actuators' kp / kv by U[kp_range] / U[kd_range] per joint, from the nominal values read at construction, then
    redoes what MuJoCo derives from the masses (``mj_setConst``) and the joint limits' solref from the new inverse
    weights, as Newton does when it is told the masses changed. Newton draws the masses once per world at start-up
    and the gains at every reset; one MuJoCo world running episode after episode draws both at every episode's
    start (each episode a fresh world)."""

    def __init__(self, model, cfg: dict):
        import mujoco

        self.model, self.cfg = model, cfg
        names = (*spec.LINK_NAMES, "board")
        self.bodies = np.array([mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, n) for n in names])
        if (self.bodies < 0).any():
            missing = [n for n, b in zip(names, self.bodies) if b < 0]
            raise ValueError(f"the MuJoCo model has no body {missing[0]!r} to randomize")
        self.mass = model.body_mass[self.bodies].copy()
        self.inertia = model.body_inertia[self.bodies].copy()
        self.kp = model.actuator_gainprm[:, 0].copy()
        self.kd = -model.actuator_biasprm[:, 2].copy()
        self.roller = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "roller")
        self.roller_inertia = model.body_inertia[self.roller].copy() if self.roller >= 0 else None
        self.mass_scale = np.ones(len(self.bodies))
        self.roller_inertia_scale = 1.0

    def draw(self, rng: np.random.Generator, data) -> None:
        """New masses, roller inertia and gains (call before the episode's reset)."""
        c = self.cfg
        mass = rng.uniform(*c["mass_range"], size=len(self.bodies))
        roller = 1.0
        if draws_roller_inertia(c["roller_inertia_range"]) and self.roller >= 0:
            roller = rng.uniform(*c["roller_inertia_range"])
        kp = rng.uniform(*c["kp_range"], size=len(self.kp))
        self.apply(mass, kp, rng.uniform(*c["kd_range"], size=len(self.kd)), data, roller)

    def apply(self, mass_scale, kp_scale, kd_scale, data, roller_inertia_scale: float = 1.0) -> None:
        """Masses (and inertias) of :attr:`bodies`, the roller's inertia and the actuators' kp / kv at these
        multiples of the nominal ones, then what MuJoCo derives from the masses (``mj_setConst`` with ``data``) and
        the limits' solref."""
        import mujoco

        from .mjcf import limit_solrefs

        m = self.model
        self.mass_scale = np.asarray(mass_scale, dtype=np.float64)
        m.body_mass[self.bodies] = self.mass * self.mass_scale
        m.body_inertia[self.bodies] = self.inertia * self.mass_scale[:, None]
        if self.roller_inertia is not None:
            self.roller_inertia_scale = float(roller_inertia_scale)
            m.body_inertia[self.roller] = self.roller_inertia * self.roller_inertia_scale
        kp, kd = self.kp * np.asarray(kp_scale), self.kd * np.asarray(kd_scale)
        m.actuator_gainprm[:, 0] = kp
        m.actuator_biasprm[:, 1] = -kp
        m.actuator_biasprm[:, 2] = -kd
        mujoco.mj_setConst(m, data)
        for name, solref in limit_solrefs(m).items():
            m.jnt_solref[mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, name)] = solref

    def action_noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """N(0, action_noise) per action (added to the clipped actions)."""
        return rng.normal(0.0, float(self.cfg["action_noise"]), size=n)


class MujocoBalanceEnv:
    """One world of the balance task in MuJoCo C, with the Newton env's semantics (see the module docstring).

    ``cfg``: the env settings (``EnvConfig.to_dict()``, or any dict with :data:`ENV_KEYS`). ``reset(rng)`` ->
    obs; ``step(action, push=None)`` -> (obs, reward, reason bits); the caller resets after a non-zero
    ``reason & (FAILURES | TIME_OUT | NON_FINITE)``. With ``randomize`` on, every reset draws new masses and gains
    and every step adds action noise (:class:`Randomization`; ``randomization=``: another env's, to share its model
    and nominal values)."""

    def __init__(self, cfg: dict, effort_limit: str = "joint", model=None, randomization: Randomization | None = None):
        import mujoco

        from .mjcf import MjcfOptions, build_model, model_ids

        self.cfg = {k: cfg[k] for k in ENV_KEYS}
        self.mode = get_mode(cfg["mode"])
        kp, kd = self.mode.gains()
        self.opts = MjcfOptions.from_scene(cfg["scene"], kp, kd, effort_limit=effort_limit)
        if randomization is not None:
            model = randomization.model
        self.model = model if model is not None else build_model(self.opts)
        self.data = mujoco.MjData(self.model)
        self.ids = model_ids(self.model)
        self.substeps = int(self.opts.substeps)
        self.layout = ObservationLayout.from_config(self.cfg)
        self.num_obs = self.layout.size
        self.num_actions = self.mode.num_actions
        self.action_map = ActionMap(self.mode)
        self.rng = np.random.default_rng(0)
        self.observation = Observation(
            self.layout,
            bool(self.cfg["sensor_noise"]),
            int(self.cfg["obs_latency"]),
            self.rng,
            self.cfg["sensor_noise_std"],
        )
        self.prev_target = np.zeros(self.mode.num_controlled)
        self.ep_len = 0
        self.randomization = None
        if self.cfg["randomize"]:
            self.randomization = randomization or Randomization(self.model, self.cfg)

    # ------------------------------------------------------------------ state
    def reset(self, rng: np.random.Generator | None = None) -> np.ndarray:
        """The env's reset (kernels/reset.py) with numpy's RNG; returns the first observation."""
        import mujoco

        if rng is not None:
            self.rng = self.observation.rng = rng
        m, d, ids, c = self.model, self.data, self.ids, self.cfg
        if self.randomization is not None:
            self.randomization.draw(self.rng, d)
        mujoco.mj_resetData(m, d)  # qpos0: the layout, identity orientations, joints at 0; zero velocity
        pn, vn = float(c["joint_pos_noise"]), float(c["joint_vel_noise"])
        lower, upper = self.action_map.lower, self.action_map.upper
        for j in range(23):  # the kernel's draw order: position, then velocity, per canonical joint
            d.qpos[ids.qadr[j]] = np.clip(self.rng.uniform(-pn, pn), lower[j], upper[j])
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

    def readings(self):
        """What the robot's sensors read now (:func:`balance.deploy.simulated_readings`; with the privileged state
        for ``obs=paper``)."""
        d, ids, ctrl = self.data, self.ids, self.mode.ctrl_joint
        return simulated_readings(d.qpos[ids.qadr[ctrl]], d.qvel[ids.vadr[ctrl]], privileged_state(self.model, d, ids))

    def _observe(self, reset: bool) -> np.ndarray:
        return self.observation(self.readings(), self.prev_target, reset=reset)

    # ------------------------------------------------------------------ step
    def step(self, action, push=None, coverage: float = 1.0) -> tuple[np.ndarray, float, int]:
        """One control step: targets, ``substeps`` physics steps with ``push`` [N] (world frame) at the torso COM
        for the part ``coverage`` of the step from its start (substep ``j`` carries the push times its covered
        fraction, as :attr:`balance.scene.Scene.push_coverage`), terminations, reward, observation. Returns (obs,
        reward, reason bits)."""
        import mujoco

        m, d, ids = self.model, self.data, self.ids
        self.ep_len += 1
        noise = None
        if self.randomization is not None:
            noise = self.randomization.action_noise(self.rng, self.num_actions)
        target, self.prev_target = self.action_map.targets(action, noise)
        d.ctrl[:] = target
        f = np.zeros(3) if push is None else np.asarray(push, dtype=np.float64)
        for j in range(self.substeps):
            d.xfrc_applied[ids.torso, :3] = f * min(max(coverage * self.substeps - j, 0.0), 1.0)
            mujoco.mj_step(m, d)
        d.xfrc_applied[ids.torso, :3] = 0.0
        if not (np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all()):
            return np.zeros(self.num_obs), 0.0, NON_FINITE
        refresh_kinematics(m, d)
        reason = terminations(d, ids, self.ep_len, self.cfg)
        r, _ = reward(m, d, ids, reason, self.cfg)
        return self._observe(reset=False), r, reason


# ---------------------------------------------------------------------------------------------------- protocol
def _episodes(n: int, progress: Progress | None, episode) -> list[dict]:
    """``n`` results of ``episode()``, telling ``progress`` (:class:`~balance.evaluation.Progress`) after each."""
    eps = []
    for _ in range(n):
        eps.append(episode())
        if progress is not None:
            progress(len(eps))
    return eps


def validation(env: MujocoBalanceEnv, policy, n: int, seed: int, progress: Progress | None = None) -> dict:
    t0 = time.time()
    rng = np.random.default_rng([seed, 1])
    eps = _episodes(n, progress, lambda: run_episode(env, policy, rng))
    length = [e["length"] for e in eps]
    counts = {name: sum(1 for e in eps if e["reason"] & bit) for bit, name in REASONS.items()}
    out = validation_summary(
        [e["reward"] for e in eps],
        length,
        sum(e["failed"] for e in eps),
        counts["time_out"],
        counts["non_finite"],
        env.cfg["max_episode_length"],
    )
    out.update(terminations=counts, steps=length, wall_time_s=round(time.time() - t0, 3))
    return out


def tolerance(
    env: MujocoBalanceEnv,
    policy,
    n: int,
    push: PushSchedule,
    seed: int,
    max_steps: int,
    progress: Progress | None = None,
) -> dict:
    t0 = time.time()
    rng = np.random.default_rng([seed, 2])
    eps = _episodes(n, progress, lambda: run_episode(env, policy, rng, push=push, max_steps=max_steps))
    survived = np.array([push.survived(e["last_t"]) for e in eps])
    out = tolerance_summary(
        push,
        env.opts.control_dt,
        survived,
        [e["last_t"] for e in eps],
        [e["censored"] for e in eps],
        sum(1 for e in eps if e["reason"] & NON_FINITE),
        [e["length"] for e in eps],
    )
    out.update(tolerances=survived.tolist(), wall_time_s=round(time.time() - t0, 3))
    return out


# ---------------------------------------------------------------------------------------------------- CLI
def parse_args(argv: list[str]) -> tuple[Path, Sim2SimConfig]:
    """The policy's path and the options (:class:`balance.config.Sim2SimConfig`), every option checked."""
    if not argv:
        raise UsageError(f"missing checkpoint or exported folder; {USAGE}")
    path, rest = argv[0], argv[1:]
    if "=" in path:
        raise UsageError(
            f"the first argument must be a checkpoint, run folder or exported folder, got {path!r}; {USAGE}"
        )
    return Path(path), parse_options(rest, Sim2SimConfig)


def _config_from(path: Path) -> tuple[dict, Path | None]:
    """A run config from a config.yaml or a checkpoint; (config, checkpoint or None)."""
    if path.suffix in (".yaml", ".yml"):
        import yaml

        try:
            cfg = yaml.safe_load(path.read_text())
        except Exception as e:
            raise UsageError(f"config {path} is not readable YAML ({type(e).__name__})") from None
        return cfg, None
    from . import runs

    try:
        ckpt = runs.load_checkpoint(path)
        return runs.checkpoint_config(ckpt, path), path
    except runs.UsageError as e:
        raise UsageError(str(e)) from None


#: options that do not change the numbers or name files: left out of an output folder's name and of the check
#: that an ``out_dir`` holds the same settings (``config`` is recorded as a path of its own; what ``backend`` changes
#: is the policy file run, checked by its sha256)
NOT_IN_NAME = ("mode", "config", "out_dir", "progress_s", "backend")
_POLICY_NAMES = " or ".join(POLICY_FILES.values())  # for the error lines


def resolve(path: Path, opts: Sim2SimConfig) -> dict:
    """The policy file and its loaded runtime (``runtime``: :meth:`balance.deploy.Policy.load`, which checks the
    file against its manifest), the run config, the checkpoint (when known) and where to write, from the command
    line's path: a checkpoint or run dir uses the export of that checkpoint (``<run dir>/exported/model_<it>/``); an
    exported folder names its checkpoint in its manifest, whose sha256 must match the checkpoint's."""
    path = path.expanduser()
    if not path.exists():
        raise UsageError(f"{path} does not exist")
    ckpt = stem = None  # stem: the checkpoint's folder name (runs.checkpoint_stem), read once
    if path.is_file() and path.suffix in (".onnx", ".npz"):
        exported = path.parent
    elif path.is_file():
        ckpt, stem = path, checkpoint_stem(path)
        exported = path.parent / "exported" / stem
    elif has_policy(path):
        exported = path
    else:
        found = sorted((int(f.stem[6:]), f) for f in path.glob("model_*.pt") if f.stem[6:].isdigit())
        if not found:
            raise UsageError(
                f"{path} holds neither an exported policy ({_POLICY_NAMES}) nor checkpoints (model_<it>.pt)"
            )
        ckpt = found[-1][1]
        exported = path / "exported" / ckpt.stem
    if not has_policy(exported):
        raise UsageError(
            f"no exported policy of {ckpt.name if ckpt else path} at {exported} ({_POLICY_NAMES}); export "
            f"it first: python play.py {ckpt or path} export=true episodes=0 tolerance_episodes=0"
        )
    try:
        policy, backend = policy_file(path if path.suffix in (".onnx", ".npz") else exported, opts.backend)
        runtime = Policy.load(policy, backend)
    except ValueError as e:
        raise UsageError(str(e)) from None
    manifest = runtime.manifest
    if manifest is not None:
        named = resolve_path(manifest.get("run_dir"), exported) / str(manifest.get("checkpoint"))
        ckpt = ckpt or (named if named.is_file() else None)
        if ckpt is not None and sha256(ckpt) != manifest.get("checkpoint_sha256"):
            raise UsageError(
                f"the export {exported} is not of checkpoint {ckpt} (its manifest lists sha256 "
                f"{str(manifest.get('checkpoint_sha256'))[:12]}…, the checkpoint has "
                f"{sha256(ckpt)[:12]}…); export it again: python play.py {ckpt} export=true "
                "episodes=0 tolerance_episodes=0"
            )
    cfg = config_path = None
    if opts.config is not None:
        config_path = Path(opts.config).expanduser()
        if not config_path.is_file():
            raise UsageError(f"config={config_path} does not exist")
        cfg, ck = _config_from(config_path)
        ckpt = ckpt or ck
    elif ckpt is not None:
        cfg, _ = _config_from(ckpt)
    else:
        for c in (exported / "config.yaml", exported.parent / "config.yaml"):
            if c.is_file():
                cfg, _ = _config_from(c)
                break
        else:
            ev = exported.parent / "eval.json"  # an older play.py's eval.json names the checkpoint it exported
            try:
                ck = resolve_path(json.loads(ev.read_text())["checkpoint"], ev.parent) if ev.is_file() else None
            except (ValueError, KeyError, TypeError):
                ck = None
            if ck is not None and ck.is_file():
                cfg, ckpt = _config_from(ck)
    if not isinstance(cfg, dict) or "mode" not in cfg:
        raise UsageError(
            f"no run config found for {path} (config.yaml beside the policy or its checkpoint, or "
            "play.py's eval.json); pass config=<config.yaml or checkpoint>"
        )
    if ckpt is not None and stem is None:
        stem = checkpoint_stem(ckpt)
    if opts.out_dir:
        out = Path(opts.out_dir)
    elif ckpt is not None:
        out = ckpt.parent / "sim2sim" / folder_name(stem, opts, NOT_IN_NAME)
    else:
        out = exported.parent  # a loose exported folder: beside it
    newton = ckpt.parent / "eval" / stem / "eval.json" if ckpt is not None else None  # play.py's, default settings
    return dict(
        policy=policy,
        backend=backend,
        runtime=runtime,
        cfg=cfg,
        checkpoint=ckpt,
        out_dir=out,
        newton_eval=newton,
        config=config_path,
        manifest=manifest,
    )


def newton_eval(ev: Path | None, ckpt_sha: str | None, out: Path) -> dict | None:
    """The Newton numbers of the same checkpoint (play.py's default-settings eval.json), for comparison; None when
    there are none or they are of another checkpoint."""
    if ev is None or not ev.is_file():
        return None
    try:
        e = json.loads(ev.read_text())
        if e.get("checkpoint_sha256") != ckpt_sha:
            return None
        v, t = e.get("validation") or {}, e.get("tolerance") or {}
    except (ValueError, AttributeError):
        return None
    if not (v or t):
        return None
    return {
        "file": relative(ev, out),
        "episodes": v.get("episodes"),
        "steps_mean": v.get("steps_mean"),
        "steps_std": v.get("steps_std"),
        "tolerance_episodes": t.get("episodes"),
        "tolerance_mean": t.get("tolerance_mean"),
        "tolerance_std": t.get("tolerance_std"),
    }


def env_config(
    run_cfg: dict,
    max_episode_length: int,
    time_out: bool,
    sensors: dict | None = None,
    randomize: bool = False,
    scene: dict | None = None,
    roller_inertia_range=None,
) -> dict:
    """The env settings of a run (as play.py builds its env: :func:`balance.train_config.eval_env_overrides`), as a
    dict, one world; ``sensors``: :func:`balance.train_config.sensor_overrides`; ``scene``: physics settings over
    the run's; ``roller_inertia_range``: the randomization's other than the run's (None: the run's)."""
    from . import train_config
    from .env import EnvConfig

    try:
        over = train_config.eval_env_overrides(
            run_cfg,
            time_out=time_out,
            max_episode_length=max_episode_length,
            randomize=randomize,
            scene=scene,
            roller_inertia_range=roller_inertia_range,
            sensors=sensors,
        )
    except Exception as e:  # a hand-written or foreign config: missing keys
        raise UsageError(
            f"the run config is not a training config.yaml ({type(e).__name__}: "
            f"{(str(e).splitlines() or [''])[0][:160]})"
        ) from None
    over["num_envs"] = 1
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


def validation_env(r: dict, opts: Sim2SimConfig) -> tuple[MujocoBalanceEnv, dict, dict]:
    """The validation episodes' env of a :func:`resolve`d policy (its run's settings with ``opts``' sensors,
    episode length, randomization and physics over them), its settings (:func:`env_config`) and the sensor
    overrides applied; refuses a policy whose observation or action count is not the env's."""
    from . import train_config

    cfg, policy = r["cfg"], r["runtime"]
    mode = cfg["mode"]
    if opts.mode is not None and opts.mode != mode:
        raise UsageError(f"mode={opts.mode} does not match the run's mode {mode}")
    sensors = train_config.sensor_overrides(cfg, opts.sensor_noise, opts.obs_latency, opts.sensor_noise_std)
    val_cfg = env_config(
        cfg,
        opts.max_episode_length,
        time_out=True,
        sensors=sensors,
        randomize=opts.randomize,
        scene=opts.scene,
        roller_inertia_range=opts.roller_inertia_range,
    )
    env = MujocoBalanceEnv(val_cfg, effort_limit=opts.effort_limit)
    if policy.num_obs is not None and policy.num_obs != env.num_obs:
        raise UsageError(
            f"{r['policy']} takes {policy.num_obs} observations but the run's config (mode {mode}, "
            f"obs={val_cfg['obs']}) gives {env.num_obs}"
        )
    if policy.num_actions is not None and policy.num_actions != env.num_actions:
        raise UsageError(f"{r['policy']} gives {policy.num_actions} actions but mode {mode} takes {env.num_actions}")
    return env, val_cfg, sensors


def run(path, opts: Sim2SimConfig) -> dict:
    """Evaluate the exported policy in MuJoCo C; returns the sim2sim.json dict (also written)."""
    r = resolve(Path(path), opts)
    cfg, policy = r["cfg"], r["runtime"]
    mode = cfg["mode"]
    env, val_cfg, sensors = validation_env(r, opts)
    tol_cfg = dict(val_cfg, time_out=False)
    seed = int(cfg.get("seed", 0) if opts.seed is None else opts.seed)
    import mujoco

    out = r["out_dir"]
    ck = r["checkpoint"]
    ck_sha, policy_sha = (sha256(ck) if ck else None), sha256(r["policy"])
    options = settings(opts, ("out_dir", "config"))
    check_folder(out, "sim2sim.json", {"checkpoint_sha256": ck_sha, "policy_sha256": policy_sha}, options, NOT_IN_NAME)
    result = {
        "simulator": f"MuJoCo {mujoco.__version__} (C engine, CPU, float64)",
        "policy": relative(r["policy"], out),
        "policy_sha256": policy_sha,
        "backend": policy.backend,
        "checkpoint": relative(ck, out) if ck else None,
        "checkpoint_sha256": ck_sha,
        "run_dir": relative(ck.parent, out) if ck else None,
        "iteration": (r["manifest"] or {}).get("iteration"),
        "config": relative(r["config"], out) if r["config"] else None,
        "options": options,
        "mode": mode,
        "board_attach": val_cfg["scene"]["board_attach"],
        "reward": val_cfg["reward"],
        "obs": val_cfg["obs"],
        "train_seed": cfg.get("seed"),
        "seed": seed,
        "deterministic": True,
        "randomize": bool(opts.randomize),
        "scene_overrides": dict(opts.scene),
        "effort_limit": opts.effort_limit,
        "timestep": env.opts.timestep,
        "substeps": env.substeps,
        "sensor_overrides": sensors,
        "validation": None,
        "tolerance": None,
    }
    if opts.episodes:
        result["validation"] = validation(
            env, policy, opts.episodes, seed, Progress("validation", opts.episodes, opts.progress_s)
        )
    if opts.tolerance_episodes:
        tenv = MujocoBalanceEnv(
            tol_cfg, effort_limit=opts.effort_limit, model=env.model, randomization=env.randomization
        )
        push = PushSchedule(
            interval=opts.push_interval,
            increment=opts.push_increment,
            duration=opts.push_duration,
            direction=opts.push_dir,
            protocol=opts.push_protocol,
            duration_s=opts.push_duration_s,
            step_dt=env.opts.control_dt,
        )
        progress = Progress(f"tolerance ({push.label})", opts.tolerance_episodes, opts.progress_s)
        result["tolerance"] = tolerance(
            tenv, policy, opts.tolerance_episodes, push, seed, opts.tolerance_max_steps, progress
        )
    ne = newton_eval(r["newton_eval"], ck_sha, out)
    if ne is not None:
        result["newton_eval"] = ne
    result["created"] = datetime.datetime.now().isoformat(timespec="seconds")
    result["versions"] = _versions()
    out.mkdir(parents=True, exist_ok=True)
    write_json(out / "sim2sim.json", result)
    result["path"] = str(out / "sim2sim.json")
    return result


def summary_line(res: dict) -> str:
    v, t = res["validation"], res["tolerance"]
    steps = (
        f"steps alive {v['steps_mean']:.1f} ± {v['steps_std']:.1f} over {v['episodes']} episodes"
        if v
        else "steps alive – (0 episodes)"
    )
    tol = (
        f"tolerance {t['tolerance_mean']:.1f} ± {t['tolerance_std']:.1f} N over {t['episodes']} episodes"
        if t
        else "tolerance – (0 episodes)"
    )
    return (
        f"sim2sim {res['mode']} ({res['simulator'].split(' (')[0]}, board_attach {res['board_attach']}): "
        f"{steps}; {tol} -> {res['path']}"
    )


def main(argv: list[str] | None = None) -> int:
    from . import cli

    def body(args):
        print(summary_line(run(*parse_args(args))), flush=True)

    return cli.main(argv, USAGE, Sim2SimConfig, body)


if __name__ == "__main__":
    sys.exit(main())
