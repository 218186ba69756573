"""The deployment runtime: what the robot's computer runs each control step (60 Hz), in numpy alone.

* :class:`ObservationLayout`: the numbers the policy takes and their order (names, slices, sizes) for a control
  mode and observation variant, from :mod:`balance.task`: ``obs=paper`` (Table III, which also needs the
  simulator's :class:`PrivilegedState`) or ``obs=deployable`` (the robot's own sensors: joint encoders, a torso IMU
  and, as trained, an IMU and a roller range finder on the board, with a history of readings);
* :class:`Readings`: one control step's sensor readings; :class:`Observation` turns them and the controller's
  previous targets into the observation vector, with the env's sensor noise, latency and history options;
* :class:`Policy`: the exported policy (``exported/model_<it>/`` of ``python play.py <checkpoint> export=true``): the
  ONNX file through onnxruntime when installed, or the numpy MLP (or GRU / LSTM and MLP) of ``policy.npz``, checked
  against the folder's ``manifest.json`` (:func:`read_manifest`) when it has one; a recurrent policy keeps its
  memory from call to call, cleared by ``reset()`` at the start of an episode;
* :class:`ActionMap`: actions -> PD targets of all 23 joints (paper §II-C: clip, free joints ``mid + a * half``,
  the parallel legs, held joints, limits);
* :class:`Controller`: the loop, ``Controller.step(readings) -> joint targets``.

Each follows the Newton env's Warp kernels (``kernels/observations.py``, ``kernels/actions.py``); tests/test_deploy.py
checks them against those kernels. :func:`simulated_readings` is what each sensor reads of a rigid-body state, for
simulators (:mod:`balance.sim2sim`) and tests. Conventions: quaternions (x, y, z, w), world z up, controlled joints
in the mode's order (``Mode.controlled``), joint targets in :data:`balance.robot_spec.JOINT_NAMES` order.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from . import robot_spec as spec
from . import task
from .modes import Mode, get_mode

PI = 3.14159265358979  # kernels/common.py's PI


def wrap_angle(a):
    """To (-pi, pi] (kernels/common.py wrap_angle)."""
    return a - 2.0 * PI * np.ceil((a - PI) / (2.0 * PI))


def euler_xyz(q) -> np.ndarray:
    """Roll, pitch, yaw of a unit quaternion (x, y, z, w), R = Rz(yaw) Ry(pitch) Rx(roll) (Isaac Gym's
    get_euler_xyz, kernels/common.py), each wrapped to (-pi, pi]."""
    x, y, z, w = q
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = math.asin(min(1.0, max(-1.0, 2.0 * (w * y - z * x))))
    yaw = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    return wrap_angle(np.array([roll, pitch, yaw]))


# ---------------------------------------------------------------------------------------------------- observation
@dataclass(frozen=True)
class ObservationLayout:
    """The actor observation of a control mode and variant (:func:`balance.task.layout`); ``history`` counts
    deployable readings (1 with ``obs=paper``)."""

    mode: str
    obs: str = "paper"
    board_imu: bool = True  # deployable: the board IMU's angle and rate
    roller_sensor: bool = False  # deployable: the roller range finder
    history: int = 1  # deployable: readings the policy sees, newest first

    def __post_init__(self):
        get_mode(self.mode)
        task.tail_terms(self.obs)
        h = self.history
        if isinstance(h, bool) or not isinstance(h, (int, np.integer)) or not 1 <= h <= task.MAX_OBS_HISTORY:
            raise ValueError(
                f"obs_history={h!r} is not allowed; it must be an integer from 1 to {task.MAX_OBS_HISTORY}"
            )
        if self.obs == "paper":
            object.__setattr__(self, "history", 1)

    @classmethod
    def from_config(cls, cfg) -> ObservationLayout:
        """From an env config (``EnvConfig.to_dict()``) or a run's ``config.yaml`` (its ``env`` section): ``mode``,
        ``obs``, ``board_imu``, ``roller_sensor``, ``obs_history``, the env's defaults where missing."""
        env = {**cfg, **(cfg.get("env") or {})}
        return cls(
            mode=str(cfg["mode"]),
            obs=str(cfg.get("obs", "paper")),
            board_imu=bool(env.get("board_imu", True)),
            roller_sensor=bool(env.get("roller_sensor", False)),
            history=int(env.get("obs_history", 1)),
        )

    @property
    def num_controlled(self) -> int:
        return get_mode(self.mode).num_controlled

    @property
    def terms(self) -> tuple:
        """(name, size) of one frame (the newest reading), in order."""
        return task.frame_terms(self.num_controlled, self.obs, self.board_imu, self.roller_sensor)

    @property
    def frame_size(self) -> int:
        return sum(size for _, size in self.terms)

    @property
    def size(self) -> int:
        return self.frame_size * self.history

    @property
    def slices(self) -> dict[str, slice]:
        """Named slices of the whole vector; older readings as ``<name>[t-k]``."""
        return task.layout(self.num_controlled, self.obs, self.board_imu, self.roller_sensor, self.history)

    @property
    def noise_std(self) -> np.ndarray:
        """(frame_size,) std of each entry of a deployable frame with the default sensor noise on (0 for the
        previous targets)."""
        return self.noise_vector()

    def noise_vector(self, std: Mapping | None = None) -> np.ndarray:
        """(frame_size,) std of each entry of a frame with sensor noise of ``std`` (sensor -> std, the env's
        ``sensor_noise_std``; a sensor it leaves out has :data:`balance.task.SENSOR_NOISE_STD`'s): a deployable
        term's sensor, an ``obs=paper`` term's :data:`balance.task.PAPER_SENSORS` sensor, else 0."""
        return np.array(task.noise_vector(self.terms, self.obs, std))


@dataclass
class BodyPose:
    """A body frame in the world: position (3,), quaternion (x, y, z, w) and rotation matrix (from ``quat`` when
    not given)."""

    pos: np.ndarray
    quat: np.ndarray
    rot: np.ndarray | None = None

    def __post_init__(self):
        if self.rot is None:
            self.rot = spec.rot_from_quat(self.quat)


@dataclass
class PrivilegedState:
    """What a simulator knows beyond the robot's sensors: Table III's world-frame terms, and the board's angular
    velocity (for a simulated board IMU)."""

    torso: BodyPose
    torso_ang_vel: np.ndarray  # (3,) world frame [rad/s]
    l_foot_pos: np.ndarray  # (3,) left foot link origin [m]
    r_foot_pos: np.ndarray  # (3,)
    board: BodyPose  # origin: the centre of its top face
    board_ang_vel: np.ndarray  # (3,) world frame [rad/s]
    roller_pos: np.ndarray  # (3,) roller centre [m]


@dataclass
class Readings:
    """One control step's sensor readings; ``obs=deployable`` takes the encoders, the torso IMU and the board
    sensors its layout has, ``obs=paper`` the encoders and ``state``."""

    joint_pos: np.ndarray  # (N,) encoder positions of the controlled joints, the mode's order [rad]
    joint_vel: np.ndarray  # (N,) encoder velocities [rad/s]
    gyro: np.ndarray | None = None  # (3,) torso IMU angular velocity, torso frame [rad/s]
    gravity: np.ndarray | None = None  # (3,) torso IMU gravity direction, torso frame (unit)
    board_angle: float | None = None  # board IMU roll about the roller axis, wrapped to (-pi, pi] [rad]
    board_rate: float | None = None  # board IMU angular velocity about the board's own x axis [rad/s]
    roller_offset: float | None = None  # range finder: roller centre along the board's y axis from its centre [m]
    state: PrivilegedState | None = None  # obs=paper: the simulator's state


def simulated_readings(joint_pos, joint_vel, state: PrivilegedState) -> Readings:
    """What each sensor reads of a rigid-body state (kernels/observations.py compute_deployable_observations):
    gyro and gravity direction in the torso frame, the board's roll and its rate about its own x axis, the roller
    centre in the board frame along y; ``state`` kept for ``obs=paper``."""
    rot, brot = state.torso.rot, state.board.rot
    return Readings(
        joint_pos=joint_pos,
        joint_vel=joint_vel,
        gyro=rot.T @ state.torso_ang_vel,
        gravity=rot.T @ np.array([0.0, 0.0, -1.0]),
        board_angle=euler_xyz(state.board.quat)[0],
        board_rate=(brot.T @ state.board_ang_vel)[0],
        roller_offset=(brot.T @ (state.roller_pos - state.board.pos))[1],
        state=state,
    )


def paper_terms(state: PrivilegedState) -> dict:
    """Table III's terms after the joint terms (kernels/observations.py compute_observations)."""
    t, b = state.torso, state.board
    ideal = b.pos + b.rot @ np.asarray(spec.IDEAL_LEFT_FOOT_IN_BOARD)
    return {
        "root_ang_vel": state.torso_ang_vel,
        "root_euler": euler_xyz(t.quat),
        "root_pos": t.pos,
        "l_foot_rel": state.l_foot_pos - t.pos,
        "r_foot_rel": state.r_foot_pos - t.pos,
        "l_foot_dist": np.linalg.norm(state.l_foot_pos - ideal),
        "up_proj": t.rot[2, 2],
        "board_pos": b.pos,
        "board_angle": euler_xyz(b.quat)[0],
        "roller_pos": state.roller_pos,
    }


class Observation:
    """The actor's observation, one control step at a time: ``obs = observation(readings, prev_target)``.

    The env's options: Gaussian ``sensor_noise`` (of ``noise_std``, sensor -> std, else
    :data:`balance.task.SENSOR_NOISE_STD`; drawn from ``rng``; ``obs=paper``: on the terms a sensor reads,
    :data:`balance.task.PAPER_SENSORS`, the roller position's along the board's long axis), ``latency`` 0 or 1
    control step of the sensors (of the whole Table III state with ``obs=paper``; the previous targets stay
    current: the controller holds them), and the last ``layout.history`` readings, newest first. At the first call
    and after :meth:`reset` (or ``reset=True``) the current reading fills every slot and nothing is delayed."""

    def __init__(
        self,
        layout: ObservationLayout,
        sensor_noise: bool = False,
        latency: int = 0,
        rng: np.random.Generator | None = None,
        noise_std: Mapping | None = None,
    ):
        if latency not in (0, 1):
            raise ValueError(f"obs_latency={latency!r} is not allowed; allowed: 0, 1")
        self.layout, self.terms, self.latency = layout, layout.terms, int(latency)
        self.deployable = layout.obs == "deployable"
        self.std = layout.noise_vector(noise_std) if sensor_noise else None
        # obs=paper: the roller position's noise is one draw along the board's long axis, not one per entry
        self.roller = None if (self.deployable or self.std is None) else layout.slices["roller_pos"]
        if self.roller is not None:
            self.roller_std = float(self.std[self.roller.start])
            self.std = self.std.copy()
            self.std[self.roller] = 0.0
        self.rng = rng if rng is not None else np.random.default_rng()
        self.targets = slice(2 * layout.num_controlled, 3 * layout.num_controlled)
        self.reset()

    def reset(self) -> None:
        self._held = self._frames = None

    def frame(self, readings: Readings, prev_target) -> np.ndarray:
        """One frame before noise, latency and history: the layout's terms in order."""
        r = readings
        values = {"joint_pos": r.joint_pos, "joint_vel": r.joint_vel, "prev_target": prev_target}
        if self.deployable:
            values.update(
                imu_ang_vel=r.gyro,
                imu_gravity=r.gravity,
                board_imu_angle=r.board_angle,
                board_imu_rate=r.board_rate,
                roller_offset=r.roller_offset,
            )
        elif r.state is None:
            raise ValueError("obs=paper needs readings.state (the simulator's privileged state)")
        else:
            values.update(paper_terms(r.state))
        parts = []
        for name, size in self.terms:
            if values[name] is None:
                raise ValueError(f"the observation has {name} but the readings give none")
            v = np.asarray(values[name], dtype=np.float64).reshape(-1)
            if v.shape[0] != size:
                raise ValueError(f"{name}: expected {size} values, got {v.shape[0]}")
            parts.append(v)
        return np.concatenate(parts)

    def _noise(self, readings: Readings) -> np.ndarray:
        """One frame's sensor noise: independent per entry, but for ``obs=paper``'s roller position, whose one
        draw lies along the board's long (y) axis."""
        noise = self.std * self.rng.standard_normal(len(self.std))
        if self.roller is not None:
            noise[self.roller] = self.roller_std * self.rng.standard_normal() * readings.state.board.rot[:, 1]
        return noise

    def __call__(self, readings: Readings, prev_target, reset: bool = False) -> np.ndarray:
        v = self.frame(readings, prev_target)
        if self.std is not None:
            v = v + self._noise(readings)
        reset = reset or self._frames is None
        cur = v if (reset or not self.latency) else self._held.copy()
        cur[self.targets] = v[self.targets]  # the previous targets are the controller's own: never late
        self._held = v
        if reset:
            self._frames = np.tile(cur, (self.layout.history, 1))
        else:
            self._frames = np.concatenate([cur[None], self._frames[:-1]])
        return self._frames.reshape(-1).copy()


# ---------------------------------------------------------------------------------------------------- actions
class ActionMap:
    """Policy actions -> PD targets (kernels/actions.py; its training-time action noise only when given): clip to
    [-1, 1]; controlled joint i: ``mid_i + w_i * a[src_i] * half_src_i`` (free joints: w = 1, src = itself;
    parallel knee w = -2, ankle pitch w = +1 on the same leg's hip pitch action); held joints at their fixed
    targets; every target clamped to its joint's limits. Gains: :meth:`gains` (controlled joints soft, held ones
    stiff)."""

    def __init__(self, mode: Mode | str):
        self.mode = get_mode(mode) if isinstance(mode, str) else mode
        self.joint_names = spec.JOINT_NAMES
        self.lower = np.array([j.lower for j in spec.REVOLUTE_JOINTS])
        self.upper = np.array([j.upper for j in spec.REVOLUTE_JOINTS])

    def targets(self, actions, noise=None) -> tuple[np.ndarray, np.ndarray]:
        """(PD targets of the 23 joints, canonical order; the controlled joints' targets before clamping (N,),
        the next observation's ``prev_target``). ``noise`` (num_actions,): added to the clipped actions, as the
        training-time action noise is (simulation only)."""
        m = self.mode
        a = np.clip(np.asarray(actions, dtype=np.float64).reshape(-1), -1.0, 1.0)
        if a.shape[0] != m.num_actions:
            raise ValueError(f"expected {m.num_actions} actions for mode {m.name}, got {a.shape[0]}")
        if noise is not None:
            a = a + np.asarray(noise, dtype=np.float64).reshape(a.shape)
        t = m.ctrl_mid + m.ctrl_weight * a[m.ctrl_action] * m.ctrl_scale
        target = np.zeros(len(self.joint_names))
        target[m.ctrl_joint] = t
        target[m.held_joint] = m.held_target
        return np.clip(target, self.lower, self.upper), t.astype(np.float64)

    def gains(self) -> tuple[np.ndarray, np.ndarray]:
        """(kp, kd) per joint, canonical order."""
        return self.mode.gains()


# ---------------------------------------------------------------------------------------------------- policy
def read_manifest(folder) -> dict | None:
    """An exported folder's ``manifest.json`` (:func:`balance.export.write_manifest`), or None for a folder without
    one (an older export). Raises ``ValueError`` for an unreadable one."""
    import json

    path = Path(folder) / "manifest.json"
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise ValueError(f"{path} is not readable JSON ({type(e).__name__})") from None
    if not isinstance(data, dict) or not isinstance(data.get("files"), dict) or "observation" not in data:
        raise ValueError(f"{path} is not an export manifest (it lacks files or observation)")
    return data


def check_file(manifest: dict | None, path) -> None:
    """Refuse (``ValueError``) an exported file whose sha256 is not the one its manifest lists."""
    if manifest is None:
        return
    from .outputs import sha256

    path = Path(path)
    want = (manifest["files"].get(path.name) or {}).get("sha256")
    if want is None:
        raise ValueError(f"{path.name} is not listed in {path.parent / 'manifest.json'}")
    if sha256(path) != want:
        raise ValueError(
            f"{path} does not match its manifest (sha256 {sha256(path)[:12]}…, the manifest lists "
            f"{want[:12]}…); export the checkpoint again"
        )


def layout_from_manifest(manifest: dict) -> ObservationLayout:
    """The :class:`ObservationLayout` a manifest describes (its size checked)."""
    o = manifest["observation"]
    lay = ObservationLayout(
        mode=str(manifest["mode"]),
        obs=str(o["obs"]),
        board_imu=bool(o["board_imu"]),
        roller_sensor=bool(o["roller_sensor"]),
        history=int(o["history"]),
    )
    if lay.size != int(o["size"]):
        raise ValueError(f"the manifest's observation has size {o['size']}, its layout {lay.size}")
    return lay


#: the exported policy's file per backend (:class:`balance.config.PolicyBackend` other than ``auto``)
POLICY_FILES = {"onnx": "policy.onnx", "numpy": "policy.npz"}


def has_policy(folder) -> bool:
    """Whether ``folder`` holds an exported policy (any backend's file of :data:`POLICY_FILES`)."""
    return any((Path(folder) / name).is_file() for name in POLICY_FILES.values())


def policy_file(path, backend: str = "auto") -> tuple[Path, str]:
    """The file :meth:`Policy.load` runs and its backend, ``(file, "onnx" | "numpy")``, for ``path`` (an exported
    folder or its ``policy.onnx`` / ``policy.npz``) and ``backend`` (a :class:`balance.config.PolicyBackend`;
    ``auto``: onnxruntime when installed and the ONNX file is there, else numpy). ValueError (one line) when the
    file is missing."""
    from .config.fields import PolicyBackend, values

    backends = values(PolicyBackend)
    path = Path(path)
    folder = path.parent if path.suffix in (".onnx", ".npz") else path
    onnx = path if path.suffix == ".onnx" else folder / POLICY_FILES["onnx"]
    npz = path if path.suffix == ".npz" else folder / POLICY_FILES["numpy"]
    if backend not in backends:
        raise ValueError(f"backend={backend!r} is not allowed; allowed: {', '.join(backends)}")
    if backend == "auto":
        import importlib.util

        backend = "onnx" if onnx.is_file() and importlib.util.find_spec("onnxruntime") else "numpy"
    if backend == "onnx" and not onnx.is_file():
        raise ValueError(f"no policy.onnx at {folder} (run its policy.npz with backend=numpy)")
    if backend == "numpy" and not npz.is_file():
        raise ValueError(
            f"no policy.npz at {folder} (export it with python play.py <checkpoint> export=true, "
            "or run policy.onnx with onnxruntime)"
        )
    return (onnx if backend == "onnx" else npz), backend


class Policy:
    """An exported policy, one observation at a time: ``policy(obs (num_obs,)) -> actions (num_actions,)``, the
    deterministic mean before the action map's clipping. :meth:`load` picks the backend. A recurrent policy
    (``is_recurrent``) also carries its memory from one call to the next; :meth:`reset` clears it."""

    backend = ""
    is_recurrent = False
    num_obs: int | None = None
    num_actions: int | None = None
    manifest: dict | None = None  # the exported folder's manifest.json, when it has one

    def reset(self) -> None:
        """Clear the memory at the start of an episode (a recurrent policy's state to zeros; nothing for an MLP)."""

    @staticmethod
    def load(path, backend: str = "auto") -> Policy:
        """``path``: an exported folder or its ``policy.onnx`` / ``policy.npz``. ``backend``: ``onnx``
        (onnxruntime), ``numpy`` (policy.npz: :class:`MlpPolicy`, or :class:`RecurrentPolicy` for a recurrent one)
        or ``auto`` (onnxruntime when installed and the ONNX file is there, else numpy). With a ``manifest.json`` in
        the folder the file's sha256, sizes and recurrence are checked against it."""
        file, backend = policy_file(path, backend)
        manifest = read_manifest(file.parent)
        if file.is_file():
            check_file(manifest, file)
        policy = OnnxPolicy(file) if backend == "onnx" else numpy_policy(file)
        if manifest is not None:
            for key in ("num_obs", "num_actions"):
                if getattr(policy, key) not in (None, manifest.get(key)):
                    raise ValueError(f"{file} has {key} {getattr(policy, key)}, its manifest {manifest.get(key)}")
            if "recurrent" in manifest and (manifest["recurrent"] is not None) != policy.is_recurrent:
                kind = "a recurrent" if policy.is_recurrent else "an MLP"
                raise ValueError(f"{file} is {kind} policy, its manifest says recurrent={manifest['recurrent']}")
            policy.manifest = manifest
        return policy


class OnnxPolicy(Policy):
    """``policy.onnx`` (input ``obs`` (batch, num_obs), output ``actions``) on onnxruntime's CPU provider, one
    thread. A recurrent export (:class:`balance.export.FoldedRecurrentPolicy`: inputs ``obs``, ``h_in``[, ``c_in``]
    (num_layers, batch, hidden_dim), outputs ``actions``, ``h_out``[, ``c_out``]) runs with batch 1 and keeps its
    state here: zeros after construction and :meth:`reset`, then each call's output state."""

    backend = "onnx"

    def __init__(self, path):
        import onnxruntime as ort

        so = ort.SessionOptions()
        so.intra_op_num_threads = 1
        so.inter_op_num_threads = 1
        try:
            self.session = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
        except Exception as e:
            raise ValueError(
                f"{path} is not a loadable ONNX model ({type(e).__name__}: {(str(e).splitlines() or [''])[0][:160]})"
            ) from None
        inp, outs = self.session.get_inputs(), self.session.get_outputs()
        names, out_names = [i.name for i in inp], [o.name for o in outs]
        self.state_in = names[1:]
        self.state_out = [f"{n[: -len('_in')]}_out" for n in self.state_in]
        if (
            names[:1] != ["obs"]
            or self.state_in not in ([], ["h_in"], ["h_in", "c_in"])
            or not {"actions", *self.state_out} <= set(out_names)
        ):
            raise ValueError(
                f"{path} is not an exported policy (expected inputs 'obs' [, 'h_in' [, 'c_in']] and outputs "
                f"'actions' [, 'h_out' [, 'c_out']]; it has {names} -> {out_names})"
            )
        self.num_obs = inp[0].shape[-1] if isinstance(inp[0].shape[-1], int) else None
        act = next(o for o in outs if o.name == "actions")
        self.num_actions = act.shape[-1] if isinstance(act.shape[-1], int) else None
        self.is_recurrent = bool(self.state_in)
        self._shapes = []
        for i in inp[1:]:
            if len(i.shape) != 3 or not all(isinstance(d, int) for d in (i.shape[0], i.shape[2])):
                raise ValueError(
                    f"{path}: input {i.name} has shape {i.shape}, expected (num_layers, batch, hidden_dim)"
                )
            self._shapes.append((i.shape[0], 1, i.shape[2]))
        self.reset()

    def reset(self) -> None:
        self.state = [np.zeros(shape, np.float32) for shape in self._shapes]

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(1, -1)
        if not self.is_recurrent:
            return self.session.run(["actions"], {"obs": x})[0][0]
        actions, *self.state = self.session.run(
            ["actions", *self.state_out], {"obs": x, **dict(zip(self.state_in, self.state))}
        )
        return actions[0]


#: activations of ``policy.npz``: name -> f(x, param)
ACTIVATIONS = {
    "identity": lambda x, p: x,
    "elu": lambda x, p: np.where(x > 0, x, p * np.expm1(np.minimum(x, 0))),
    "selu": lambda x, p: (
        np.float32(1.0507009873554805) * np.where(x > 0, x, np.float32(1.6732632423543772) * np.expm1(np.minimum(x, 0)))
    ),
    "relu": lambda x, p: np.maximum(x, 0),
    "leaky_relu": lambda x, p: np.where(x >= 0, x, p * x),
    "tanh": lambda x, p: np.tanh(x),
    "sigmoid": lambda x, p: 0.5 * (1 + np.tanh(0.5 * x)),
    "silu": lambda x, p: x * 0.5 * (1 + np.tanh(0.5 * x)),
}


def _read_npz(path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as f:
            return dict(f)
    except Exception as e:
        raise ValueError(f"{path} is not a readable policy.npz ({type(e).__name__})") from None


def _mlp_layers(path, data: dict) -> list:
    """The MLP of a policy.npz: (kind, weight or param, bias) per layer, float32."""
    kinds = [str(k) for k in data.get("layers", [])]
    if "linear" not in kinds or not set(kinds) <= {"linear", *ACTIVATIONS}:
        raise ValueError(f"{path}: layers {kinds} are not linear layers and {', '.join(ACTIVATIONS)}")
    return [
        (k, data[f"weight_{i}"].astype(np.float32), data[f"bias_{i}"].astype(np.float32))
        if k == "linear"
        else (k, np.float32(data.get(f"param_{i}", 0.0)), None)
        for i, k in enumerate(kinds)
    ]


def _run_mlp(layers: list, x: np.ndarray) -> np.ndarray:
    for kind, a, b in layers:
        x = a @ x + b if kind == "linear" else ACTIVATIONS[kind](x, a)
    return x


def numpy_policy(path) -> Policy:
    """``policy.npz`` in numpy: :class:`RecurrentPolicy` when it holds recurrent layers (``rnn_type``), else
    :class:`MlpPolicy`."""
    return RecurrentPolicy(path) if "rnn_type" in _read_npz(path) else MlpPolicy(path)


class MlpPolicy(Policy):
    """``policy.npz`` (:func:`balance.export.export_policy`) in numpy, float32: ``layers`` (``linear`` or an
    :data:`ACTIVATIONS` name, in order), ``weight_<i>`` / ``bias_<i>`` of linear layer i, ``param_<i>`` of an
    activation (ELU alpha, leaky ReLU slope)."""

    backend = "numpy"

    def __init__(self, path):
        data = _read_npz(path)
        if "rnn_type" in data:
            raise ValueError(f"{path} is a recurrent policy; load it with RecurrentPolicy or Policy.load")
        self.layers = _mlp_layers(path, data)
        linear = [w for k, w, _ in self.layers if k == "linear"]
        self.num_obs, self.num_actions = int(linear[0].shape[1]), int(linear[-1].shape[0])

    def __call__(self, obs) -> np.ndarray:
        return _run_mlp(self.layers, np.asarray(obs, dtype=np.float32).reshape(-1))


def _sigmoid(x):
    return np.float32(0.5) * (np.float32(1.0) + np.tanh(np.float32(0.5) * x))


def gru_cell(x, h, w_ih, w_hh, b_ih, b_hh) -> np.ndarray:
    """One step of a ``torch.nn.GRU`` layer: gates r, z, n stacked in that order in ``w_ih`` (3H, inputs), ``w_hh``
    (3H, H), ``b_ih``, ``b_hh`` (3H,); ``r = s(W_ir x + b_ir + W_hr h + b_hr)``, ``z`` likewise,
    ``n = tanh(W_in x + b_in + r * (W_hn h + b_hn))``, ``h' = (1 - z) * n + z * h``."""
    gi, gh = w_ih @ x + b_ih, w_hh @ h + b_hh
    i_r, i_z, i_n = np.split(gi, 3)
    h_r, h_z, h_n = np.split(gh, 3)
    r, z = _sigmoid(i_r + h_r), _sigmoid(i_z + h_z)
    n = np.tanh(i_n + r * h_n)
    return (np.float32(1.0) - z) * n + z * h


def lstm_cell(x, h, c, w_ih, w_hh, b_ih, b_hh) -> tuple[np.ndarray, np.ndarray]:
    """One step of a ``torch.nn.LSTM`` layer: gates i, f, g, o stacked in that order in ``w_ih`` (4H, inputs),
    ``w_hh`` (4H, H), ``b_ih``, ``b_hh`` (4H,); ``i, f, o = s(W x + b_i + W_h h + b_h)`` of their rows,
    ``g = tanh(...)``, ``c' = f * c + i * g``, ``h' = o * tanh(c')``. Returns (h', c')."""
    i, f, g, o = np.split(w_ih @ x + b_ih + w_hh @ h + b_hh, 4)
    c = _sigmoid(f) * c + _sigmoid(i) * np.tanh(g)
    return _sigmoid(o) * np.tanh(c), c


#: recurrent layers of ``policy.npz``: rnn_type -> (gates per unit, state names)
RNN_TYPES = {"gru": (3, ("h",)), "lstm": (4, ("h", "c"))}


class RecurrentPolicy(Policy):
    """A recurrent ``policy.npz`` (:func:`balance.export.export_policy` of a GRU or LSTM actor) in numpy, float32:
    the recurrent layers (``rnn_type``, ``rnn_num_layers``, ``rnn_hidden_dim``, per layer l ``rnn_weight_ih_<l>``,
    ``rnn_weight_hh_<l>``, ``rnn_bias_ih_<l>``, ``rnn_bias_hh_<l>`` as torch stores them, the normalizer folded
    into layer 0), then the MLP of :class:`MlpPolicy` on the last layer's output. ``state``: ``(h,)`` for a GRU,
    ``(h, c)`` for an LSTM, each (num_layers, hidden_dim); zeros after construction and :meth:`reset`."""

    backend = "numpy"
    is_recurrent = True

    def __init__(self, path):
        data = _read_npz(path)
        self.rnn_type = str(data.get("rnn_type", ""))
        if self.rnn_type not in RNN_TYPES:
            raise ValueError(f"{path}: rnn_type {self.rnn_type!r} is not allowed; allowed: {', '.join(RNN_TYPES)}")
        gates, self.state_names = RNN_TYPES[self.rnn_type]
        keys = ("weight_ih", "weight_hh", "bias_ih", "bias_hh")
        try:
            self.num_layers, self.hidden_dim = int(data["rnn_num_layers"]), int(data["rnn_hidden_dim"])
            if self.num_layers < 1:
                raise ValueError(f"{path}: rnn_num_layers {self.num_layers} is not allowed; it must be at least 1")
            self.rnn = [
                tuple(data[f"rnn_{k}_{layer}"].astype(np.float32) for k in keys) for layer in range(self.num_layers)
            ]
        except KeyError as e:
            raise ValueError(f"{path}: a recurrent policy.npz without {e.args[0]}") from None
        g, h = gates * self.hidden_dim, self.hidden_dim
        self.num_obs = int(self.rnn[0][0].shape[-1])
        for layer, weights in enumerate(self.rnn):
            want = ((g, self.num_obs if layer == 0 else h), (g, h), (g,), (g,))
            got = tuple(w.shape for w in weights)
            if got != want:
                raise ValueError(
                    f"{path}: recurrent layer {layer} ({', '.join(keys)}) has shapes {got}; a {self.rnn_type} of {h} "
                    f"units takes {want}"
                )
        self.layers = _mlp_layers(path, data)
        linear = [w for k, w, _ in self.layers if k == "linear"]
        if linear[0].shape[1] != h:
            raise ValueError(f"{path}: the MLP takes {linear[0].shape[1]} inputs, the recurrent layers give {h}")
        self.num_actions = int(linear[-1].shape[0])
        self.reset()

    def reset(self) -> None:
        self.state = tuple(np.zeros((self.num_layers, self.hidden_dim), np.float32) for _ in self.state_names)

    def __call__(self, obs) -> np.ndarray:
        x = np.asarray(obs, dtype=np.float32).reshape(-1)
        if x.shape[0] != self.num_obs:
            raise ValueError(f"expected {self.num_obs} observations, got {x.shape[0]}")
        new = [np.empty_like(s) for s in self.state]
        for layer, weights in enumerate(self.rnn):
            if self.rnn_type == "gru":
                x = new[0][layer] = gru_cell(x, self.state[0][layer], *weights)
            else:
                x, new[1][layer] = lstm_cell(x, self.state[0][layer], self.state[1][layer], *weights)
                new[0][layer] = x
        self.state = tuple(new)
        return _run_mlp(self.layers, x)


# ---------------------------------------------------------------------------------------------------- the loop
class Controller:
    """The robot's control loop: readings -> :class:`Observation` -> :class:`Policy` -> :class:`ActionMap`.

    ``step(readings)`` returns the 23 joints' PD targets (canonical order) for this control step; the first step
    after construction or :meth:`reset` takes the joints' measured positions as the previous targets (the env's
    reset does the same). ``sensor_noise`` (of ``noise_std``) / ``latency`` add the env's simulated sensor effects
    (off on a robot, whose sensors have their own)."""

    def __init__(
        self,
        layout: ObservationLayout,
        policy: Policy,
        sensor_noise: bool = False,
        latency: int = 0,
        rng: np.random.Generator | None = None,
        noise_std: Mapping | None = None,
    ):
        self.layout, self.policy = layout, policy
        self.action_map = ActionMap(layout.mode)
        na = self.action_map.mode.num_actions
        if policy.num_obs not in (None, layout.size) or policy.num_actions not in (None, na):
            raise ValueError(
                f"the policy takes {policy.num_obs} observations and gives {policy.num_actions} actions; "
                f"the layout (mode {layout.mode}, obs={layout.obs}) has {layout.size}, the mode {na}"
            )
        self.observation = Observation(layout, sensor_noise, latency, rng, noise_std)
        self.prev_target = self.obs = None

    @classmethod
    def load(cls, exported, config=None, backend: str = "auto") -> Controller:
        """From an exported folder: the observation layout of its ``manifest.json``, or (``config``: a path or a
        dict, or a folder without a manifest) of the run's ``config.yaml`` (default: the folder's or its parent's)."""
        exported = Path(exported)
        policy = Policy.load(exported, backend)
        if config is None and policy.manifest is not None:
            lay = layout_from_manifest(policy.manifest)
            joints = policy.manifest.get("actions", {}).get("controlled_joints")
            if joints is not None and tuple(joints) != get_mode(lay.mode).controlled:
                raise ValueError(f"the manifest's controlled joints are not mode {lay.mode}'s")
            return cls(lay, policy)
        if config is None:
            found = [c for c in (exported / "config.yaml", exported.parent / "config.yaml") if c.is_file()]
            if not found:
                raise ValueError(f"no config.yaml in {exported} or {exported.parent}; pass config=")
            config = found[0]
        if not isinstance(config, dict):
            import yaml

            config = yaml.safe_load(Path(config).read_text())
        return cls(ObservationLayout.from_config(config), policy)

    def reset(self) -> None:
        """Start an episode: the observation's history, the previous targets and the policy's memory."""
        self.observation.reset()
        self.policy.reset()
        self.prev_target = None

    def step(self, readings: Readings) -> np.ndarray:
        first = self.prev_target is None
        if first:
            self.prev_target = np.asarray(readings.joint_pos, dtype=np.float64).copy()
        self.obs = self.observation(readings, self.prev_target, reset=first)
        targets, self.prev_target = self.action_map.targets(self.policy(self.obs))
        return targets
