"""Every setting of the project in one typed tree: the defaults, their one-line help and their checks.

The dataclasses (each field written once, ``setting(default, help, check)``):

* :class:`SceneConfig` (the physics of :class:`balance.scene.Scene`; its ``scene:`` part :class:`SceneSettings`),
* :class:`EnvConfig` (the task of :class:`balance.env.BalanceEnv`: observation variant, reward, terminations, domain
  randomization, sensors; its ``env:`` part :class:`EnvSettings`),
* :class:`PPOConfig` and :class:`DistillConfig` (``configs/train/ppo.yaml`` and ``distill.yaml``),
* :class:`TaskConfig` (``task/`` and ``mode/``) and :class:`RunConfig` (``config.yaml``'s own keys), which with the
  algorithm make :class:`TrainConfig` and :class:`DistillTrainConfig`, the config ``python train.py`` composes:
  the task switches, ``mode``, the algorithm's keys and the run's keys at the top level, ``env.<key>`` and
  ``scene.<key>`` below,
* :class:`EvalConfig` (evaluation episodes and the disturbance protocol of ``play.py``), :class:`Sim2SimConfig`
  (``python -m balance.sim2sim``: the same evaluation in MuJoCo's C engine), :class:`SweepConfig`
  (``python -m balance.sweep``) and :class:`BenchConfig` (``python -m balance.bench``).

Hydra: :func:`register` stores the training schema in the ConfigStore (``ppo_schema``: :class:`TrainConfig`;
``distill_schema``: :class:`DistillTrainConfig`, a subclass); ``configs/config.yaml`` names ``ppo_schema`` first in
its defaults and ``configs/train/distill.yaml`` names ``/distill_schema``, so every YAML value and every override is
typed, and the YAML files hold only the groups and what differs from these defaults.
:func:`compose` composes ``configs/`` for a list of overrides (a structured ``DictConfig``; each override's key and
value checked first by :func:`check_overrides`), :func:`to_object` turns it into the typed tree (every check run),
:func:`load_run_config` reads a saved run's ``config.yaml`` (or a checkpoint's ``infos["config"]``) back, filling a
setting that did not exist yet with the value the run was trained with (:data:`LEGACY`). :func:`parse_options` and
:func:`help_text` are a ``key=value`` command line over any of the dataclasses, with Hydra's value grammar.

Choices are ``StrEnum`` classes (:class:`Reward`, :class:`Obs`, ...), but the fields that hold them are typed
``str`` and checked against the enum's *values*: OmegaConf matches an Enum-typed field by member *name*, and
``mode=PLS-R`` or ``push_dir=3d`` are not identifiers; a ``str`` field also keeps the saved ``config.yaml`` plain
strings. A bad value, an unknown key (``unknown key 'num_env'; did you mean num_envs?``) or a broken rule raises
:class:`ConfigError` with one line, which the front ends print as ``error: <line>``.

Nothing here imports warp, torch or newton.
"""

from __future__ import annotations

import copy
import dataclasses
import difflib
import enum
import functools
import math
import numbers
import re
import typing
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, field, fields, is_dataclass
from pathlib import Path
from typing import Any, Dict, List, Optional, Tuple

from . import robot_spec as spec
from .modes import MODES
from .task import MAX_OBS_HISTORY  # the longest observation history of the deployable actor (env.obs_history)

CONFIG_DIR = Path(__file__).resolve().parents[1] / "configs"
#: Hydra config groups of ``configs/`` (their option names are checked by Hydra)
GROUPS = ("task", "mode", "train")


class ConfigError(ValueError):
    """A bad setting: one line, printed by the front ends as ``error: <message>``."""


# ---------------------------------------------------------------------------------------------------- choices
class ControlMode(enum.StrEnum):
    """The six control modes of the paper (:data:`balance.modes.MODES`)."""

    FA = "FA"
    FL = "FL"
    PA = "PA"
    PL = "PL"
    PLS_R = "PLS-R"
    PLS_RP = "PLS-RP"


class Reward(enum.StrEnum):
    """``reference``: the sum the reference code computes (behind the paper's numbers); ``paper``: eq. 2-6."""

    PAPER = "paper"
    REFERENCE = "reference"


class Obs(enum.StrEnum):
    """The actor's observation: Table III, or on-board sensors only (the critic keeps the full state)."""

    PAPER = "paper"
    DEPLOYABLE = "deployable"


class BoardAttach(enum.StrEnum):
    """The right foot welded to the board (the reference code), or a free board (the paper's text)."""

    RIGHT_FOOT = "right_foot"
    NONE = "none"


class Contents(enum.StrEnum):
    """What a world holds: the full task, or parts of it (tests and physics studies)."""

    ALL = "all"
    ROBOT = "robot"
    ROLLER = "roller"
    BOARD_ROLLER = "board_roller"


class RollerShape(enum.StrEnum):
    """The roller's collision shape: the true cylinder, or a capsule of the same radius and overall length (the
    reference's Isaac Gym loads its cylinder as a capsule; MuJoCo collides capsules with boxes and the ground by
    closed-form primitives instead of the convex (GJK/EPA) path a cylinder-box pair takes)."""

    CYLINDER = "cylinder"
    CAPSULE = "capsule"


class Solver(enum.StrEnum):
    """MuJoCo's constraint solver (MuJoCo Warp has no PGS)."""

    NEWTON = "newton"
    CG = "cg"


class Integrator(enum.StrEnum):
    """MuJoCo's integrator."""

    EULER = "euler"
    RK4 = "rk4"
    IMPLICIT = "implicit"
    IMPLICITFAST = "implicitfast"


class Cone(enum.StrEnum):
    """MuJoCo's friction cone."""

    PYRAMIDAL = "pyramidal"
    ELLIPTIC = "elliptic"


class EffortLimit(enum.StrEnum):
    """Where the MJCF model clamps a joint's effort: the joint's ``actuatorfrcrange`` (as Newton compiles it) or the
    actuator's ``forcerange``."""

    JOINT = "joint"
    ACTUATOR = "actuator"


class Algo(enum.StrEnum):
    """The training algorithm (the ``train/`` group)."""

    PPO = "ppo"
    DISTILL = "distill"


class Schedule(enum.StrEnum):
    """PPO's learning rate: rsl-rl's KL-adaptive schedule, or constant."""

    ADAPTIVE = "adaptive"
    FIXED = "fixed"


class PpoUpdate(enum.StrEnum):
    """The PPO update (:data:`balance.training.PPO_UPDATES`)."""

    RSL_RL = "rsl_rl"
    SYNC_FREE = "sync_free"
    GRAPH = "graph"


class TorchCompileMode(enum.StrEnum):
    """``torch.compile`` modes for the actor and critic (rsl-rl rejects the CUDA-graph modes); null: eager."""

    DEFAULT = "default"
    MAX_AUTOTUNE_NO_CUDAGRAPHS = "max-autotune-no-cudagraphs"


class Console(enum.StrEnum):
    """Console output of training: one line per iteration, or rsl-rl's block as well."""

    LINE = "line"
    FULL = "full"


class LossType(enum.StrEnum):
    """The distillation's loss on the actions."""

    MSE = "mse"
    HUBER = "huber"


class PushDir(enum.StrEnum):
    """Direction of the disturbance test's pushes: uniform in the ground plane, or on the sphere."""

    HORIZONTAL = "horizontal"
    THREE_D = "3d"


class PushProtocol(enum.StrEnum):
    """The disturbance test (:mod:`balance.evaluation`): ours (pushes of whole control steps, the last force
    survived) or the reference code's (3-D pushes of ``push_duration_s``, counted as the next force)."""

    OURS = "ours"
    REFERENCE = "reference"


class Sampling(enum.StrEnum):
    """Which episodes an evaluation counts: a fixed quota per env slot (unbiased), or the first N to finish."""

    QUOTA = "quota"
    FIRST = "first"


def values(choices: type[enum.Enum]) -> tuple:
    """The values of an enum, in order."""
    return tuple(m.value for m in choices)


# ---------------------------------------------------------------------------------------------------- checks
def _is_bool(v) -> bool:
    return type(v).__name__ in ("bool", "bool_")


def _is_int(v) -> bool:
    return isinstance(v, numbers.Integral) and not _is_bool(v)


def _is_number(v) -> bool:
    return isinstance(v, numbers.Real) and not _is_bool(v)


def _is_list(v) -> bool:
    return isinstance(v, (list, tuple)) or type(v).__name__ == "ListConfig"


def render(v) -> str:
    """A value as it is written on the command line (``null``, ``true``, ``[1,2]``)."""
    if v is None:
        return "null"
    if _is_bool(v):
        return "true" if v else "false"
    if _is_list(v):
        return "[" + ",".join(render(x) for x in v) + "]"
    if isinstance(v, Mapping):
        return "{" + ",".join(f"{k}:{render(x)}" for k, x in v.items()) + "}"
    return str(v)


class Check:
    """A field's check: ``check(name, value, raw)`` returns the value (normalized where the check says so) or
    raises :class:`ConfigError`; ``raw`` is the command-line text, when there is one."""

    def __call__(self, name: str, value, raw: str | None = None):
        raise NotImplementedError


class OneOf(Check):
    """One of ``choices`` (an enum or a tuple of values), or null with ``null=True`` (listed as allowed unless
    ``show_null=False``)."""

    def __init__(self, choices, null: bool = False, suffix: str = "", show_null: bool = True):
        self.values = values(choices) if isinstance(choices, type) else tuple(choices)
        self.null, self.suffix, self.show_null = null, suffix, show_null

    def __call__(self, name, value, raw=None):
        if value is None and self.null:
            return value
        if isinstance(value, str) if isinstance(self.values[0], str) else _is_int(value):
            if value in self.values:
                return value.value if isinstance(value, enum.Enum) else value
        allowed = ", ".join((["null"] if self.null and self.show_null else []) + [str(v) for v in self.values])
        raise ConfigError(f"{name}={value!r} is not allowed; allowed: {allowed}{self.suffix}")


class ModeName(Check):
    """A control mode of :data:`balance.modes.MODES` (or null with ``null=True``)."""

    def __init__(self, null: bool = False):
        self.null = null

    def __call__(self, name, value, raw=None):
        if (value is None and self.null) or (isinstance(value, str) and value in MODES):
            return value
        raise ConfigError(f"unknown control mode {value!r}; allowed: {', '.join(MODES)}")


class Flag(Check):
    """``true`` or ``false`` (or null with ``null=True``)."""

    def __init__(self, null: bool = False, show_raw: bool = False):
        self.null, self.show_raw = null, show_raw

    def __call__(self, name, value, raw=None):
        if _is_bool(value) or (value is None and self.null):
            return value
        shown = (raw if raw is not None else render(value)) if self.show_raw else repr(value)
        raise ConfigError(f"{name}={shown} is not allowed; allowed: true, false" + (", null" if self.null else ""))


class Int(Check):
    """An integer ``>= lo`` (and ``<= hi``), or null with ``null=True``; ``text`` is what the message says it must
    be, ``show_repr=False`` shows the value as ``str``."""

    def __init__(self, lo: int, hi: int | None = None, text: str | None = None, null: bool = False,
                 show_repr: bool = True):
        self.lo, self.hi, self.null, self.show_repr = lo, hi, null, show_repr
        self.text = text or (f"an integer from {lo} to {hi}" if hi is not None else f"an integer >= {lo}")

    def __call__(self, name, value, raw=None):
        if value is None and self.null:
            return value
        if _is_int(value) and value >= self.lo and (self.hi is None or value <= self.hi):
            return value
        shown = repr(value) if self.show_repr else str(value)
        raise ConfigError(f"{name}={shown} is not allowed; it must be {self.text}")


class Number(Check):
    """A number ``> gt`` or ``>= ge`` (finite with ``finite=True``), or null with ``null=True``."""

    def __init__(self, gt: float | None = None, ge: float | None = None, text: str | None = None,
                 null: bool = False, finite: bool = False, show_raw: bool = False):
        self.gt, self.ge, self.null, self.finite, self.show_raw = gt, ge, null, finite, show_raw
        self.text = text or (f"> {gt:g}" if gt is not None else f">= {ge:g}" if ge is not None else "a number")

    def __call__(self, name, value, raw=None):
        if value is None and self.null:
            return value
        if _is_number(value) and (self.gt is None or value > self.gt) and (self.ge is None or value >= self.ge) \
                and (not self.finite or math.isfinite(value)):
            return value
        shown = (raw if raw is not None else render(value)) if self.show_raw else repr(value)
        raise ConfigError(f"{name}={shown} is not allowed; it must be {self.text}")


class ScaleRange(Check):
    """A ``(lo, hi)`` pair of scale factors with ``0 < lo <= hi``, normalized to a tuple of floats."""

    def __call__(self, name, value, raw=None):
        if _is_list(value) and len(value) == 2 and all(_is_number(v) for v in value) and 0 < value[0] <= value[1]:
            return tuple(float(v) for v in value)
        raise ConfigError(f"{name}={value!r} is not allowed; it must be (lo, hi) with 0 < lo <= hi")


class Seeds(Check):
    """A non-empty list of different integers, or null; ``single=True`` takes one integer as a list of one."""

    def __init__(self, single: bool = False):
        self.single = single

    def __call__(self, name, value, raw=None):
        if value is None:
            return value
        if self.single and _is_int(value):
            value = [value]
        if not _is_list(value) or not value or any(not _is_int(s) for s in value):
            raise ConfigError(f"{name}={value!r} is not allowed; it must be a non-empty list of integers, e.g. "
                              f"{name}=[1,2,3]")
        seeds = [int(s) for s in value]
        if len(set(seeds)) != len(seeds):
            raise ConfigError(f"{name}={seeds} is not allowed; the seeds must differ")
        return seeds


class IntList(Check):
    """A list of integers (normalized to a list of ints), or null."""

    def __call__(self, name, value, raw=None):
        if value is None:
            return value
        if _is_list(value) and all(_is_int(v) for v in value):
            return [int(v) for v in value]
        raise ConfigError(f"{name}={value!r} is not allowed; it must be a list of integers or null")


class Modes(Check):
    """A non-empty list of different control modes (one mode: a list of one), or null; normalized to the order of
    :data:`balance.modes.MODES`."""

    def __call__(self, name, value, raw=None):
        if value is None:
            return value
        shown = raw if raw is not None else render(value)
        value = [value] if isinstance(value, str) else value
        if not _is_list(value) or not value or not all(isinstance(m, str) for m in value):
            raise ConfigError(f"{name}={shown} is not allowed; it must be a mode or a list, e.g. "
                              f"{name}=[PLS-R,PLS-RP]")
        for m in value:
            if m not in MODES:
                raise ConfigError(f"mode {m!r} is not allowed; allowed: {', '.join(MODES)}")
        if len(set(value)) != len(value):
            raise ConfigError(f"{name}={shown} is not allowed; the modes must differ")
        return [m for m in MODES if m in value]


class Choices(Check):
    """A list of values of ``choices`` (an enum)."""

    def __init__(self, choices):
        self.values = values(choices)

    def __call__(self, name, value, raw=None):
        if _is_list(value) and all(isinstance(v, str) and v in self.values for v in value):
            return list(value)
        raise ConfigError(f"{name}={value!r} is not allowed; it must be a list of {', '.join(self.values)}")


class Folder(Check):
    """A non-empty path (or null with ``null=True``)."""

    def __init__(self, null: bool = False):
        self.null = null

    def __call__(self, name, value, raw=None):
        if value is None and self.null:
            return value
        if isinstance(value, str) and value:
            return value
        raise ConfigError(f"{name}= needs a folder")


class SceneKeys(Check):
    """A mapping of :class:`SceneConfig` settings (keys and values checked by the scene)."""

    def __call__(self, name, value, raw=None):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name}={value!r} is not allowed; it must be a mapping of scene settings")
        SceneConfig.from_dict(dict(value))
        return value


def setting(default, help: str, check: Check | None = None, keys: type | None = None):
    """A dataclass field: its ``default`` (a list, dict or dataclass default is copied for each instance), its
    one-line ``help``, an optional ``check`` and, for a dict of settings, the dataclass ``keys`` whose fields name
    its keys (so that ``scene.<key>=`` is checked on the command line)."""
    meta = {"help": help}
    if check is not None:
        meta["check"] = check
    if keys is not None:
        meta["keys"] = keys
    if isinstance(default, type) and is_dataclass(default):
        return field(default_factory=default, metadata=meta)
    if isinstance(default, (list, dict)):
        return field(default_factory=functools.partial(copy.deepcopy, default), metadata=meta)
    return field(default=default, metadata=meta)


def field_like(cls: type, name: str, help: str | None = None, default=MISSING):
    """A field with the default, help and check of ``cls.<name>`` (one default for settings several dataclasses
    hold), optionally with its own ``help`` or, where a variant differs, its own ``default``."""
    f = cls.__dataclass_fields__[name]
    meta = dict(f.metadata, **({"help": help} if help is not None else {}))
    if default is not MISSING:
        return field(default=default, metadata=meta)
    if f.default_factory is not MISSING:
        return field(default_factory=f.default_factory, metadata=meta)
    return field(default=f.default, metadata=meta)


@functools.lru_cache(maxsize=None)
def _hints(cls: type) -> dict:
    return typing.get_type_hints(cls)


def _strip_optional(hint):
    if typing.get_origin(hint) is typing.Union:
        args = [a for a in typing.get_args(hint) if a is not type(None)]
        if len(args) == 1:
            return args[0], True
    return hint, False


def _conforms(hint, v) -> bool:
    if hint is Any:
        return True
    hint, optional = _strip_optional(hint)
    if v is None:
        return optional
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if hint is bool:
        return _is_bool(v)
    if hint is int:
        return _is_int(v)
    if hint is float:
        return _is_number(v)
    if hint is str:
        return isinstance(v, str)
    if origin is list:
        return _is_list(v) and all(_conforms(args[0], x) for x in v)
    if origin is tuple:
        if not _is_list(v):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_conforms(args[0], x) for x in v)
        return len(v) == len(args) and all(_conforms(a, x) for a, x in zip(args, v, strict=True))
    if origin is dict:
        return isinstance(v, Mapping)
    if is_dataclass(hint):
        return isinstance(v, (hint, Mapping))
    return isinstance(v, hint) if isinstance(hint, type) else True


def _type_text(hint) -> str:
    hint, optional = _strip_optional(hint)
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    text = {int: "an integer", float: "a number", str: "a string"}.get(hint)
    if text is None and origin in (list, tuple):
        inner = {int: "integers", float: "numbers", str: "strings"}.get(args[0] if args else None, "values")
        text = f"a list of {inner}"
    if text is None:
        text = "a mapping" if origin is dict or is_dataclass(hint) else "a value of type " + getattr(hint, "__name__",
                                                                                                     str(hint))
    return text + (" or null" if optional else "")


def check_value(cls: type, name: str, value, raw: str | None = None):
    """Check ``value`` for the field ``name`` of the dataclass ``cls`` (its check, else its type); returns it,
    normalized where the check says so. A number given for a ``str`` field is that number's text (as OmegaConf
    makes it)."""
    f = cls.__dataclass_fields__[name]
    hint = _hints(cls)[name]
    if _strip_optional(hint)[0] is str and _is_number(value):
        value = str(value)
    check = f.metadata.get("check")
    if check is not None:
        return check(name, value, raw)
    if not _conforms(hint, value):
        if _strip_optional(hint)[0] is bool:
            return Flag(null=_strip_optional(hint)[1])(name, value, raw)
        raise ConfigError(f"{name}={value!r} is not allowed; it must be {_type_text(hint)}")
    if isinstance(value, Settings):
        value.validate()
    return value


class Settings:
    """Base of the config dataclasses: ``validate()`` (also run on construction) checks every field with its
    ``check`` (else its type), stores what a check normalizes, and then applies the class's cross-field
    :meth:`rules`."""

    def __post_init__(self):
        self.validate()

    def validate(self) -> None:
        """Raise :class:`ConfigError` (one line) on the first bad setting."""
        for f in fields(self):
            value = getattr(self, f.name)
            checked = check_value(type(self), f.name, value)
            if checked is not value:
                object.__setattr__(self, f.name, checked)  # frozen dataclasses too
        self.rules()

    def rules(self) -> None:
        """Checks that involve more than one field (none by default)."""


def _shallow(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


# ---------------------------------------------------------------------------------------------------- the scene
@dataclass
class SceneSettings(Settings):
    """The physics settings of the scene (the training config's ``scene:``). Defaults are the measured choice
    recorded in ``results/physics_choice.md``."""

    roller_fixed: bool = setting(False, "weld the roller to the ground (a plank on a fixed cylinder: a stable rocker)")
    # The reference's roller URDF has its symmetry axis mis-oriented: 0.0296 kg m^2 about the rolling axis, ~12x the
    # true 0.0024 (reference facts section 4). 12 is the roller the paper's numbers were trained on; with the true
    # roller PLS-R training collapses after ~25 M steps (results/pls_r/NOTES.md).
    roller_inertia_scale: float = setting(
        12.0, "x the true solid-cylinder inertia of the roller: 12 ~ the reference URDF's roller (1: the true one)",
        Number(gt=0))
    roller_shape: str = setting(
        "capsule", "capsule | cylinder (collision only; the reference's Isaac Gym loads its cylinder as a capsule)",
        OneOf(RollerShape))
    control_dt: float = setting(1.0 / 60.0, "[s] one policy step (paper: 60 Hz)", Number(gt=0))
    # 4 substeps take 23 % more time per step (results/physics_choice.md)
    substeps: int = setting(3, "physics steps per control step: 180 Hz (the reference: 2 PhysX substeps)", Int(1))
    armature: float = setting(0.01, "[kg m^2] added to every revolute joint (reflected rotor inertia)",
                              Number(ge=0))
    self_collisions: bool = setting(False, "robot-robot contacts (arms vs. legs, ...)")
    friction: float = setting(spec.FRICTION, "static = dynamic friction of every contact (Table IV)", Number(gt=0))
    rigid_gap: float = setting(0.005, "[m] contact detection gap", Number(ge=0))
    clearance: float = setting(0.0005, "[m] initial air gap between roller, board and feet", Number(ge=0))
    iterations: int = setting(20, "MuJoCo solver iterations", Int(1))
    ls_iterations: int = setting(10, "MuJoCo line-search iterations", Int(1))
    solver: str = setting("newton", "MuJoCo constraint solver: newton | cg", OneOf(Solver))
    integrator: str = setting("implicitfast", "euler | rk4 | implicit | implicitfast", OneOf(Integrator))
    cone: str = setting("pyramidal", "friction cone: pyramidal | elliptic", OneOf(Cone))
    multiccd: bool = setting(True, "MuJoCo's multi-point convex collision detection")
    # printed from the kernels, often many per step at thousands of worlds; they flag slow convergence, not lost data
    solver_warnings: bool = setting(False, "MuJoCo Warp's \"(linesearch) iteration limit reached\" console notes")
    nconmax: int = setting(48, "contacts per world", Int(1))
    njmax: int = setting(256, "constraint rows per world", Int(1))


@dataclass
class SceneConfig(SceneSettings):
    """Physics settings of :class:`balance.scene.Scene`: :class:`SceneSettings` plus the board variant and what a
    world holds."""

    board_attach: str = setting("right_foot", "right_foot: welded to the board, as in the reference code; none: a "
                                "free board (the paper's text)", OneOf(BoardAttach))
    contents: str = setting("all", "what a world holds: all | robot | roller | board_roller (tests, physics studies)",
                            OneOf(Contents))

    @classmethod
    def from_dict(cls, d: Mapping | None) -> SceneConfig:
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown scene setting(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
        return cls(**d)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------------- the env
@dataclass
class EnvSettings(Settings):
    """The env settings below the task's switches (the training config's ``env:``). Defaults follow the paper and
    the reference code (``shared/docs`` §5-§9)."""

    failure_reward: float = setting(-1.0, "replaces the reward of a failure step")
    board_weight: float = setting(20.0, "weight of the board's roll angle in its reward term (20 in eq. 3)")
    foot_weight: float = setting(20.0, "weight of the left foot's distance in its reward term (20 in eq. 6)")
    torso_min_z: float = setting(0.35, "[m] a torso lower than this is a failure")
    foot_max_dist: float = setting(0.08, "[m] the left foot farther than this from its ideal spot is a failure")
    board_max_yaw_deg: float = setting(5.0, "[deg] a board yawed more than this is a failure")
    ground_eps: float = setting(0.002, "[m] board or robot body (not the feet) lower than this touches the ground")
    joint_pos_noise: float = setting(0.03, "[rad] U(+-) joint position noise at reset (Table IV)")
    joint_vel_noise: float = setting(0.1, "[rad/s] U(+-) joint velocity noise at reset (Table IV)")
    action_noise: float = setting(0.003, "std of the additive Gaussian action noise")
    mass_range: Tuple[float, float] = setting(
        (0.85, 1.15), "mass scale of the robot links and the board, drawn once at start-up", ScaleRange())
    kp_range: Tuple[float, float] = setting((0.75, 1.25), "PD stiffness scale, re-drawn at every reset of a world",
                                            ScaleRange())
    kd_range: Tuple[float, float] = setting((0.9, 1.1), "PD damping scale, re-drawn at every reset of a world",
                                            ScaleRange())
    board_imu: bool = setting(True, "obs=deployable: an IMU on the board (roll angle and rate)", Flag())
    sensor_noise: bool = setting(False, "obs=deployable: Gaussian sensor noise (balance/env.py SENSOR_NOISE)", Flag())
    obs_latency: int = setting(
        0, "obs=deployable: control steps of sensor latency (0 or 1; the previous targets are never late)",
        OneOf((0, 1)))
    roller_sensor: bool = setting(False, "obs=deployable: a range finder on the board (where the roller is along it)",
                                  Flag())
    obs_history: int = setting(
        1, f"obs=deployable: consecutive readings the actor sees, newest first (1-{MAX_OBS_HISTORY})",
        Int(1, MAX_OBS_HISTORY))
    capture: bool = setting(True, "run each step as one captured graph (CUDA graph / Warp CPU graph)")
    capacity_check_every: int = setting(250, "control steps between buffer-overflow checks (one host sync; 0: never)")
    # None: the per-world RNG streams come from ``seed``. A list of K seeds splits the worlds into K equal blocks;
    # world w of block k gets the stream that world w of a standalone env with ``seed=seeds[k]`` and
    # ``num_envs // K`` worlds gets (seed-batched training, balance/batched.py). ``seed`` is then unused.
    seeds: Optional[List[int]] = setting(
        None, "per-block world seeds: set only by seed-batched training (use the top-level seeds=[...])", IntList())


@dataclass
class EnvConfig(EnvSettings):
    """Task settings of :class:`balance.env.BalanceEnv`: :class:`EnvSettings` plus the mode, the number of worlds,
    the seed, the task's switches and the scene (a dict of :class:`SceneConfig` settings is taken too)."""

    mode: str = setting("PLS-R", "control mode (paper §II-C, Table V)", ModeName())
    num_envs: int = setting(4096, "parallel worlds", Int(1))
    seed: int = setting(42, "seeds the per-world RNG streams")
    reward: str = setting("reference", "reference: the sum the reference code computes (behind the paper's numbers; "
                          "it learns, results/pls_r/NOTES.md); paper: eq. 2-6 as printed", OneOf(Reward))
    randomize: bool = setting(True, "domain randomization (Table IV)")
    max_episode_length: int = setting(
        1000, "control steps at 60 Hz (16.7 s); a time-out is a truncation, not a failure",
        Int(1, text=">= 1", show_repr=False))
    time_out: bool = setting(True, "false: episodes end only by failure (the disturbance test)")
    obs: str = setting("paper", "actor observation: paper (Table III) or deployable (on-board sensors; the critic "
                       "keeps the full state)", OneOf(Obs))
    scene: SceneConfig = setting(SceneConfig, "the physics (SceneConfig)")

    def __post_init__(self):
        if isinstance(self.scene, Mapping):
            self.scene = SceneConfig.from_dict(self.scene)
        super().__post_init__()

    def rules(self) -> None:
        if self.seeds is not None and (not self.seeds or self.num_envs % len(self.seeds)):
            raise ConfigError(f"seeds={self.seeds!r} is not allowed with num_envs={self.num_envs}; it must be a "
                              "non-empty list whose length divides num_envs")

    @classmethod
    def from_dict(cls, d: Mapping) -> EnvConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown env setting(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
        return cls(**d)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------------- training
@dataclass
class TaskConfig(Settings):
    """The ``task/`` group (the balance task: its common switches at the top level, every other env and scene
    setting below ``env:`` and ``scene:``) and the ``mode/`` group's ``mode``."""

    task: str = setting("balance", "the task (configs/task/)")
    reward: str = field_like(EnvConfig, "reward")
    randomize: bool = field_like(EnvConfig, "randomize")
    board_attach: str = field_like(SceneConfig, "board_attach")
    max_episode_length: int = field_like(EnvConfig, "max_episode_length")
    time_out: bool = field_like(EnvConfig, "time_out")
    obs: str = field_like(EnvConfig, "obs")
    env: EnvSettings = setting(EnvSettings, "every other env setting (EnvSettings)")
    scene: SceneSettings = setting(SceneSettings, "the physics (SceneSettings)")
    mode: str = field_like(EnvConfig, "mode", help="control mode (configs/mode/: paper §II-C, Table V)")


@dataclass
class TeacherModel(Settings):
    """The network of a distillation's teacher, read from the teacher's config (so that a resumed run rebuilds the
    teacher without its file)."""

    hidden_dims: List[int] = setting(MISSING, "hidden layer widths")
    activation: str = setting(MISSING, "activation function")
    obs_normalization: bool = setting(MISSING, "observation normalization")
    init_std: float = setting(MISSING, "initial action std")


@dataclass
class PPOConfig(Settings):
    """PPO (rsl-rl 5.5.1) as in the paper's Table II and the reference's rl_games config (shared/docs §10)."""

    algo: str = setting("ppo", "the training algorithm: ppo | distill (set by train=ppo | train=distill)",
                        OneOf(Algo, suffix=" (train=ppo | train=distill)"))
    max_iterations: int = setting(2250, "Table II \"PPO epochs\": PPO iterations (2250 x 32 x 4096 = 295 M steps)",
                                  Int(0))
    num_steps_per_env: int = setting(32, "horizon per env and iteration (reference horizon_length)", Int(1))
    save_interval: int = setting(50, "iterations between checkpoints (the last one is always saved)", Int(1))
    learning_rate: float = setting(3.0e-5, "Table II; with schedule=adaptive only the starting value")
    schedule: str = setting("adaptive", "adaptive: rsl-rl's KL schedule with desired_kl; fixed: the reference's "
                            "constant rate", OneOf(Schedule))
    desired_kl: float = setting(0.008, "Table II \"KL threshold\"")
    clip_param: float = setting(0.2, "Table II")
    entropy_coef: float = setting(0.0, "Table II")
    gamma: float = setting(0.99, "Table II")
    lam: float = setting(0.95, "Table II (GAE lambda)")
    num_learning_epochs: int = setting(4, "passes over each rollout (reference mini_epochs)", Int(1))
    mini_batch_size: int = setting(
        32768, "Table II \"PPO batch size\" (a mini-batch); count = max(1, num_envs * horizon // this)", Int(1))
    num_mini_batches: Optional[int] = setting(None, "null: from mini_batch_size; an integer overrides it")
    value_loss_coef: float = setting(1.0, "rl_games 0.5 * critic_coef 2 = 1.0 on the squared error, as rsl-rl's 1.0")
    max_grad_norm: float = setting(1.0, "rsl-rl always clips (the reference does not: truncate_grads False)")
    use_clipped_value_loss: bool = setting(True, "reference clip_value True")
    normalize_advantage_per_mini_batch: bool = setting(False, "normalize advantages per mini-batch, not per rollout")
    hidden_dims: List[int] = setting([256, 128, 64], "actor and critic hidden layers (paper Fig. 2)")
    activation: str = setting("elu", "actor and critic activation")
    obs_normalization: bool = setting(True, "actor and critic observation normalization (reference normalize_input)")
    init_std: float = setting(1.0, "initial action std (reference sigma_init 0: log std -> std 1)")
    init_at_random_ep_len: bool = setting(False, "start episodes at random lengths (the reference starts at step 0)")
    torch_compile_mode: Optional[str] = setting(
        None, "null: eager; default | max-autotune-no-cudagraphs: torch.compile actor and critic",
        OneOf(TorchCompileMode, null=True))
    # sync_free: rsl-rl's update without host syncs per mini-batch (balance/fast_ppo.py; fused Adam, rounding-level
    # differences); graph: sync_free with one mini-batch step replayed from a CUDA graph (CUDA only; sync_free
    # elsewhere), the update 3.4x faster than rsl_rl's on an H200 (results/speed/)
    ppo_update: str = setting("graph", "rsl_rl: rsl-rl's PPO.update; sync_free: without host syncs per mini-batch; "
                              "graph: sync_free replayed from a CUDA graph", OneOf(PpoUpdate))


@dataclass
class DistillConfig(PPOConfig):
    """Teacher-student distillation (rsl-rl 5.5.1's Distillation, DAgger-style): the student acts (its own mean
    plus fixed noise of std ``init_std``), the teacher -- a trained policy with the privileged Table III actor
    observation -- labels every visited state with its action, and the student regresses those actions from its
    own observation (``obs=deployable``: on-board sensors only). PPO's settings, five of them with other defaults,
    and the distillation's own: ``python train.py mode=PLS-R obs=deployable env.obs_history=8 train=distill
    teacher=<checkpoint or run dir>``."""

    algo: str = field_like(PPOConfig, "algo", default="distill")
    max_iterations: int = field_like(PPOConfig, "max_iterations", default=300,
                                     help="300 x 32 x 4096 = 39 M env steps")
    learning_rate: float = field_like(PPOConfig, "learning_rate", default=1.0e-3,
                                      help="Adam; constant unless learning_rate_final is set")
    num_learning_epochs: int = field_like(PPOConfig, "num_learning_epochs", default=2,
                                          help="passes over each rollout")
    init_std: float = field_like(PPOConfig, "init_std", default=0.1, help="the student's action noise while it "
                                 "collects (fixed: the loss trains the mean only)")
    teacher: Optional[str] = setting(None, "required: a checkpoint (or run dir) of the same mode trained with "
                                     "obs=paper")
    teacher_model: Optional[TeacherModel] = setting(None, "filled at the start from the teacher's config")
    learning_rate_final: Optional[float] = setting(
        None, "e.g. 1.0e-4: linear decay from learning_rate (iteration 0) to this (the last iteration)",
        Number(gt=0, text="a number > 0 or null", null=True))
    gradient_length: int = setting(4, "rollout steps (of num_envs transitions each) per optimizer step", Int(1))
    loss_type: str = setting("mse", "mse | huber, on the actions", OneOf(LossType))


@dataclass
class RunConfig(Settings):
    """The run's own settings (``configs/config.yaml``)."""

    seed: int = field_like(EnvConfig, "seed", help="seeds torch, numpy, python's random and the env (before the "
                           "env is built)")
    seeds: Optional[List[int]] = setting(
        None, "e.g. [1,2,3]: seed-batched training, one policy and num_envs worlds per seed, one env "
        "(balance/batched.py); each seed's run equals seed=<that seed> trained alone", Seeds())
    device: Optional[str] = setting(None, "null: cuda:0 when there is one, else cpu (with a warning)")
    num_envs: int = field_like(EnvConfig, "num_envs")
    run_dir: Optional[str] = setting(None, "null: runs/<mode>/<YYYYmmdd-HHMMSS>_s<seed>")
    resume: Optional[str] = setting(None, "a checkpoint (model_<it>.pt) or a run directory (its latest checkpoint); "
                                    "reuses that run's config")
    console: str = setting("line", "line: one console line per iteration; full: rsl-rl's block as well",
                           OneOf(Console))
    stop_after_s: Optional[float] = setting(
        None, "wall seconds: after the iteration that passes it, save a checkpoint and stop (exit 0); resume= "
        "continues", Number(gt=0, text="a number of seconds > 0 or null", null=True))


@dataclass
class TrainConfig(RunConfig, PPOConfig, TaskConfig):
    """The config ``python train.py`` composes with ``train=ppo``: the task and mode, PPO's settings and the run's,
    all at the top level (``env.<key>`` and ``scene.<key>`` below)."""

    def rules(self) -> None:
        expected = Algo.DISTILL if isinstance(self, DistillConfig) else Algo.PPO
        if self.algo != expected:
            raise ConfigError(f"algo={self.algo} is not allowed with train={expected}; pass train={self.algo}")
        if self.env.seeds is not None:
            raise ConfigError("env.seeds is set only by seed-batched training; pass seeds=[...] instead")

    def env_config(self) -> EnvConfig:
        """The env of this run: the task's switches, ``env:``, ``scene:`` and the run's mode, worlds and seed."""
        scene = SceneConfig(board_attach=self.board_attach, **_shallow(self.scene))
        return EnvConfig(**_shallow(self.env), mode=self.mode, num_envs=self.num_envs, seed=self.seed,
                         reward=self.reward, randomize=self.randomize, max_episode_length=self.max_episode_length,
                         time_out=self.time_out, obs=self.obs, scene=scene)


@dataclass
class DistillTrainConfig(DistillConfig, TrainConfig):
    """The config ``python train.py train=distill`` composes: :class:`TrainConfig` with :class:`DistillConfig`'s
    settings."""

    def rules(self) -> None:
        super().rules()
        steps = self.num_learning_epochs * self.num_steps_per_env
        if steps % self.gradient_length:
            raise ConfigError(f"gradient_length={self.gradient_length} must divide num_learning_epochs x "
                              f"num_steps_per_env = {steps} (else rollout steps are never learned from)")


#: ``train=`` -> the schema of the composed config
TRAIN_SCHEMAS = {"ppo": TrainConfig, "distill": DistillTrainConfig}
#: settings introduced after runs were saved without them, with the value such a run was trained with; every other
#: setting added since the first saved runs (seeds, obs and its sensors, stop_after_s, torch_compile_mode,
#: scene.solver_warnings, env.obs_history, env.roller_sensor, learning_rate_final) came with the behaviour before it
#: as its default
LEGACY = {
    "scene.roller_shape": "cylinder",  # the cylinder roller was the only shape before scene.roller_shape
    "scene.roller_inertia_scale": 1.0,  # the true roller's inertia before scene.roller_inertia_scale
    "ppo_update": "rsl_rl",  # rsl-rl's own update before ppo_update
}
#: the keys without which a dict is no training config (the mode, the seed and the task's switches)
REQUIRED_KEYS = ("mode", "seed", "reward", "randomize", "board_attach", "max_episode_length", "time_out")
#: keys a run adds to its saved config that are no settings (torchrun: the number of processes)
RECORD_KEYS = ("world_size",)


# ---------------------------------------------------------------------------------------------------- other tools
def _push_rules(cfg) -> None:
    """The disturbance test's rules across fields (of an :class:`EvalConfig` or a :class:`Sim2SimConfig`): the
    checks of :class:`balance.evaluation.PushSchedule`, at the scene's default control step."""
    if not 1 <= cfg.push_duration <= cfg.push_interval:
        raise ConfigError(f"push_duration={cfg.push_duration} is not allowed; it must be in 1..{cfg.push_interval}")
    window = cfg.push_interval * SceneSettings.control_dt
    if not 0 < cfg.push_duration_s <= window:
        raise ConfigError(f"push_duration_s={cfg.push_duration_s!r} is not allowed; it must be in (0, {window:g}] "
                          "(push_interval x the control step)")


@dataclass
class EvalConfig(Settings):
    """Evaluation of a checkpoint (``play.py``'s options): validation episodes and the disturbance protocol of
    :mod:`balance.evaluation`, rendering, recording and export."""

    episodes: int = setting(2048, "validation episodes (0: skip)", Int(0, text=">= 0", show_repr=False))
    tolerance_episodes: int = setting(2048, "disturbance-test episodes (0: skip)",
                                      Int(0, text=">= 0", show_repr=False))
    num_envs: Optional[int] = setting(None, "null: min(episodes, 2048 on CUDA / 64 on CPU)",
                                      Int(1, text=">= 1", null=True, show_repr=False))
    device: Optional[str] = setting(None, "null: cuda:0 when there is one, else cpu")
    seed: Optional[int] = setting(None, "null: the run's training seed")
    mode: Optional[str] = setting(None, "must match the checkpoint's mode when given", ModeName(null=True))
    randomize: bool = setting(False, "training-time domain randomization during evaluation")
    max_episode_length: int = field_like(EnvConfig, "max_episode_length",
                                         help="validation episodes: at most this many control steps (16.7 s at 60 Hz)")
    sampling: str = setting("quota", "quota: fixed episodes per env slot (unbiased); first: the first N to finish",
                            OneOf(Sampling))
    push_protocol: str = setting("ours", "the headline disturbance test (eval.json \"tolerance\", Table VI's first "
                                 "tolerance): ours | reference (the reference code's: 3-D pushes of push_duration_s, "
                                 "the next force counted)", OneOf(PushProtocol))
    push_duration_s: float = setting(1 / 120, "push_protocol=reference: each push's length [s] (1/120 or 1/60)")
    compare_protocols: bool = setting(True, "also run the other protocols (ours, reference at 1/120 s and 1/60 s)")
    push_dir: str = setting("horizontal", "push_protocol=ours: horizontal | 3d", OneOf(PushDir))
    push_duration: int = setting(1, "push_protocol=ours: control steps each push lasts (1 = 1/60 s)")
    push_interval: int = setting(120, "control steps between pushes (2 s)", Int(1, text=">= 1", show_repr=False))
    push_increment: float = setting(10.0, "[N] per push", Number(gt=0))
    tolerance_max_steps: int = setting(24000, "safety cap on the disturbance test's length (censors what is still up)",
                                       Int(0, text=">= 0", show_repr=False))
    video: bool = setting(False, "MP4 + GIF of a few episodes (software renderer, headless)")
    video_frames: int = setting(1200, "20 s at 60 Hz: a full 1000-step episode and the start of the next",
                                Int(0, text=">= 0", show_repr=False))
    video_width: int = setting(640, "video width [px]")
    video_height: int = setting(480, "video height [px]")
    record_usd: bool = setting(False, "time-sampled USD of a rollout (usdview)")
    usd_frames: int = setting(300, "frames of the USD rollout", Int(0, text=">= 0", show_repr=False))
    export: bool = setting(False, "exported/policy.onnx and exported/policy.pt (normalizer folded in), checked")
    out_dir: Optional[str] = setting(None, "null: the checkpoint's folder")
    sensor_noise: Optional[bool] = setting(None, "obs=deployable: Gaussian sensor noise other than the run's (null: "
                                           "as trained)")
    obs_latency: Optional[int] = setting(None, "obs=deployable: 0 or 1 control step of latency (null: as trained)",
                                         OneOf((0, 1), null=True, show_null=False))
    scene: Dict[str, Any] = setting({}, "physics other than the run's, e.g. scene.roller_shape=cylinder (robustness "
                                    "checks); empty: the scene the policy was trained in", SceneKeys(),
                                    keys=SceneConfig)

    def rules(self) -> None:
        _push_rules(self)
        if self.video and self.video_frames < 2:
            raise ConfigError("video_frames must be >= 2")


@dataclass
class Sim2SimConfig(Settings):
    """The options of ``python -m balance.sim2sim`` (an exported policy in MuJoCo's C engine): the evaluation's
    episodes and disturbance test (:class:`EvalConfig`'s settings, with fewer episodes: one CPU world) and the
    second simulator's own."""

    episodes: int = field_like(EvalConfig, "episodes", default=100,
                               help="validation episodes (<= max_episode_length steps each; 0: skip)")
    tolerance_episodes: int = field_like(EvalConfig, "tolerance_episodes", default=20)
    seed: Optional[int] = field_like(EvalConfig, "seed")
    mode: Optional[str] = field_like(EvalConfig, "mode", help="must match the run's mode when given")
    config: Optional[str] = setting(None, "the run's config.yaml or checkpoint, when the path does not lead to it")
    max_episode_length: int = field_like(EvalConfig, "max_episode_length")
    push_protocol: str = field_like(EvalConfig, "push_protocol", help="the disturbance test: ours | reference (the "
                                    "reference code's: 3-D pushes of push_duration_s, the next force counted)")
    push_duration_s: float = field_like(EvalConfig, "push_duration_s")
    push_dir: str = field_like(EvalConfig, "push_dir")
    push_duration: int = field_like(EvalConfig, "push_duration")
    push_interval: int = field_like(EvalConfig, "push_interval")
    push_increment: float = field_like(EvalConfig, "push_increment")
    tolerance_max_steps: int = field_like(EvalConfig, "tolerance_max_steps",
                                          help="per episode (>= 1); an episode still up then is censored")
    effort_limit: str = setting("joint", "joint: actuatorfrcrange on the joint (as Newton compiles it) | actuator: "
                                "the actuator's forcerange", OneOf(EffortLimit))
    out_dir: Optional[str] = field_like(EvalConfig, "out_dir", help="null: beside the checkpoint (the exported "
                                        "folder's parent)")
    sensor_noise: Optional[bool] = field_like(EvalConfig, "sensor_noise")
    obs_latency: Optional[int] = field_like(EvalConfig, "obs_latency")

    def rules(self) -> None:
        if self.tolerance_max_steps < 1:
            raise ConfigError(f"tolerance_max_steps={self.tolerance_max_steps} is not allowed; it must be >= 1")
        _push_rules(self)


@dataclass
class SweepConfig(Settings):
    """The options of a seed sweep (``python -m balance.sweep``) beyond its command and the train.py and play.py
    settings it passes on."""

    #: a new sweep's runs folder and seeds (runs=null, seeds=null and nothing recorded)
    DEFAULT_RUNS: typing.ClassVar[str] = "runs/sweep"
    DEFAULT_SEEDS: typing.ClassVar[Tuple[int, ...]] = (1, 2, 3, 4, 5)

    modes: Optional[List[str]] = setting(None, "null: the sweep's recorded modes, else all six", Modes())
    seeds: Optional[List[int]] = setting(None, f"null: each mode's recorded seeds, else {render(DEFAULT_SEEDS)} (the "
                                         "paper's count)", Seeds(single=True))
    out: str = setting("results/repro", "the sweep's folder (sweep.json, figures, tables, records)", Folder())
    runs: Optional[str] = setting(None, f"null: the recorded runs folder, else {DEFAULT_RUNS} (run dirs "
                                  "<runs>/<mode>/s<seed>)", Folder(null=True))
    evaluate: bool = setting(True, "false: train only", Flag(show_raw=True))
    threshold: float = setting(800.0, "the reward line of Fig. 5 and the threshold crossings",
                               Number(text="a number", finite=True, show_raw=True))
    stop_after_s: Optional[float] = setting(
        None, "this command's time budget [s] (not part of the sweep's settings)",
        Number(gt=0, text="a number of seconds > 0", null=True, finite=True, show_raw=True))


@dataclass
class BenchConfig(Settings):
    """Throughput benchmark options (``python -m balance.bench``)."""

    worlds: List[int] = setting([1024, 4096, 16384], "worlds per row")
    substeps: Optional[List[int]] = setting(None, "substeps per control step, one set of rows each (null: the "
                                            "scene's default)")
    device: Optional[str] = setting(None, "warp device (null: cuda:0 if present, else cpu)")
    steps: int = setting(200, "timed control steps per row", Int(1))
    warmup: int = setting(20, "untimed control steps before each row", Int(0))
    env: bool = setting(False, "also time the full env step (random actions)")
    ppo: int = setting(0, "with env=true: also time end-to-end PPO training over this many iterations (0: off)",
                       Int(0))
    ppo_compile: Optional[str] = setting(None, "with ppo: one more PPO row with torch.compile'd actor and critic",
                                         OneOf(TorchCompileMode, null=True))
    ppo_update: List[str] = setting([], "with ppo: one more PPO row per ppo_update (balance/fast_ppo.py)",
                                    Choices(PpoUpdate))
    profile: Optional[int] = setting(None, "with env=true: split one training iteration at this many worlds (one of "
                                     "worlds) into its phases")
    kernels: int = setting(0, "CUDA: also time every physics kernel over this many eager control steps at the first "
                           "worlds and substeps (0: off)", Int(0))
    mode: str = field_like(EnvConfig, "mode")
    scene: Dict[str, Any] = setting({}, "scene settings for every row, e.g. scene.iterations=10 scene.cone=elliptic",
                                    SceneKeys(), keys=SceneConfig)
    json: Optional[str] = setting(None, "write the rows to this JSON file")
    md: Optional[str] = setting(None, "write the table to this Markdown file")

    def rules(self) -> None:
        if not self.worlds or any(n < 1 for n in self.worlds):
            raise ConfigError(f"worlds={render(self.worlds)} is not allowed; it must be a non-empty list of "
                              "integers >= 1")
        if self.substeps is not None and (not self.substeps or any(s < 1 for s in self.substeps)):
            raise ConfigError(f"substeps={render(self.substeps)} is not allowed; it must be a non-empty list of "
                              "integers >= 1 or null")
        if (self.ppo_compile or self.ppo_update) and not self.ppo:
            raise ConfigError("ppo_compile and ppo_update need ppo=<iterations>")
        if (self.ppo or self.profile is not None) and not self.env:
            raise ConfigError("ppo and profile need env=true")
        if self.profile is not None and self.profile not in self.worlds:
            raise ConfigError(f"profile={self.profile} must be one of worlds={render(self.worlds)}")
        if "substeps" in self.scene:
            raise ConfigError("scene.substeps is not a bench setting; use substeps=[...] (one set of rows each)")


# ---------------------------------------------------------------------------------------------------- keys
def _child(hint):
    """The dataclass a nested field holds (None for a plain value)."""
    hint = _strip_optional(hint)[0]
    return hint if isinstance(hint, type) and is_dataclass(hint) else None


def _paths(cls: type, prefix: str = "") -> list[str]:
    out = []
    for f in fields(cls):
        out.append(prefix + f.name)
        child = _child(_hints(cls)[f.name]) or f.metadata.get("keys")
        if child is not None:
            out += _paths(child, f"{prefix}{f.name}.")
    return out


def unknown_key(key: str, cls: type) -> ConfigError:
    """``unknown key 'num_env'; did you mean num_envs?`` (difflib over the keys of ``cls``, nested ones as
    ``env.<key>``), else the keys at that level."""
    paths = _paths(cls)
    last = key.rsplit(".", 1)[-1]
    same = [p for p in paths if p.rsplit(".", 1)[-1] == last]  # the right name in the wrong group
    near = same or difflib.get_close_matches(key, paths, n=1, cutoff=0.75)
    if not near:  # a typo in the last part: close names of the same group
        group = key.rsplit(".", 1)[0] + "." if "." in key else ""
        level = [p for p in paths if p.startswith(group) and "." not in p[len(group):]]
        near = [group + m for m in difflib.get_close_matches(last, [p[len(group):] for p in level], n=1)]
        if not near:
            return ConfigError(f"unknown key {key!r}; allowed: {', '.join(level) if level else ', '.join(paths)}")
    return ConfigError(f"unknown key {key!r}; did you mean {near[0]}?")


def resolve_key(cls: type, key: str) -> tuple[type, str, str | None]:
    """The dataclass that holds the dotted ``key`` of ``cls``, the field's name and, for an entry of a dict field,
    the entry's name; an unknown key is a :class:`ConfigError`."""
    owner, parts = cls, key.split(".")
    for i, part in enumerate(parts):
        names = owner.__dataclass_fields__
        if part not in names:
            raise unknown_key(key, cls)
        rest = parts[i + 1:]
        if not rest:
            return owner, part, None
        f = names[part]
        child = _child(_hints(owner)[part])
        if child is not None:
            owner = child
            continue
        keys = f.metadata.get("keys")
        if keys is not None:  # a dict of settings named by a dataclass's fields
            if len(rest) != 1 or rest[0] not in keys.__dataclass_fields__:
                raise unknown_key(key, cls)
            return owner, part, rest[0]
        if typing.get_origin(_strip_optional(_hints(owner)[part])[0]) is dict:
            return owner, part, ".".join(rest)
        raise unknown_key(key, cls)
    raise unknown_key(key, cls)  # pragma: no cover (an empty key)


def check_key(cls: type, key: str, value, raw: str | None = None):
    """Check one ``key=value`` (a dotted key) against the dataclass ``cls``; returns the value, normalized where
    the field's check says so."""
    owner, name, entry = resolve_key(cls, key)
    if entry is None:
        return check_value(owner, name, value, raw)
    keys = owner.__dataclass_fields__[name].metadata.get("keys")
    return check_value(keys, entry, value, raw) if keys is not None else value


def _resolves(cls: type, key: str) -> bool:
    try:
        resolve_key(cls, key)
    except ConfigError:
        return False
    return True


def _parse(overrides) -> list:
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.errors import HydraException

    try:
        return OverridesParser.create().parse_overrides(list(overrides))
    except HydraException as e:
        raise ConfigError(one_line(str(e))) from None


def one_line(msg: str) -> str:
    """Hydra's multi-line composition errors as one line (option lists joined by commas)."""
    msg = msg.split("Config search path:")[0]
    head, *rest = [ln.strip() for ln in msg.strip().splitlines() if ln.strip()] or ["unknown error"]
    out = head
    for ln in rest:
        if ln.endswith(":"):
            out += "; " + ln
        elif out.endswith((":", ".")):
            out += " " + ln
        else:
            out += (", " if "Available options" in out else "; ") + ln
    return out


# ---------------------------------------------------------------------------------------------------- hydra
_registered = False


def register() -> None:
    """Store the training schema in Hydra's ConfigStore (``ppo_schema`` and ``distill_schema``, named first in the
    defaults of ``configs/config.yaml`` and ``configs/train/distill.yaml``). Idempotent."""
    global _registered
    if _registered:
        return
    from hydra.core.config_store import ConfigStore

    cs = ConfigStore.instance()
    for name, node in TRAIN_SCHEMAS.items():
        cs.store(name=f"{name}_schema", node=node)
    _registered = True


def check_overrides(overrides) -> type:
    """Check each ``key=value`` override's key and value against the training schema (:class:`TrainConfig`, or
    with ``train=distill`` :class:`DistillTrainConfig`, which it returns): an unknown key (``+key=`` too) is
    ``unknown key ...; did you mean ...?``, a bad value the field's own one-line message. Group choices are
    Hydra's to check."""
    parsed = _parse(overrides)
    train = next((ov.value() for ov in parsed if ov.key_or_group == "train" and not ov.is_sweep_override()), "ppo")
    schema = TRAIN_SCHEMAS.get(str(train), TrainConfig)
    for ov in parsed:
        key = ov.key_or_group
        if key in GROUPS or "/" in key or key.split(".")[0] == "hydra":
            continue
        if ov.is_delete():
            raise ConfigError(f"~{key}: settings cannot be deleted; set {key}=<value>")
        try:
            resolve_key(schema, key)
        except ConfigError:
            if schema is DistillTrainConfig or not _resolves(DistillTrainConfig, key):
                raise
            raise ConfigError(f"{key} is for train=distill only"
                              + (" (PPO sets its rate with schedule=adaptive | fixed)"
                                 if key == "learning_rate_final" else "")) from None
        value = ov.value()
        if not ov.is_sweep_override() and not (isinstance(value, str) and "${" in value):
            check_key(schema, key, value)
    return schema


def compose(overrides=()):
    """The training config (``configs/config.yaml`` and its groups, typed by :class:`TrainConfig` or, with
    ``train=distill``, :class:`DistillTrainConfig`) for a list of ``key=value`` overrides, as Hydra's structured
    ``DictConfig``; the overrides are checked first (:func:`check_overrides`)."""
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from hydra.errors import HydraException

    register()
    check_overrides(overrides)
    try:
        with initialize_config_dir(config_dir=str(CONFIG_DIR), version_base="1.3"):
            return hydra_compose("config", overrides=list(overrides))
    except HydraException as e:
        raise ConfigError(one_line(str(e))) from None


def to_object(cfg) -> TrainConfig:
    """The typed tree (:class:`TrainConfig` or :class:`DistillTrainConfig`) of a composed config, every check
    run; an untyped config or a dict is read as a saved run's (:func:`load_run_config`)."""
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    if not isinstance(cfg, DictConfig) or not is_dataclass(OmegaConf.get_type(cfg)):
        return load_run_config(cfg)
    try:
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise ConfigError(_omegaconf_line(e)) from None


def _omegaconf_line(e) -> str:
    key = getattr(e, "full_key", None)
    return (f"{key}: " if key else "") + (str(e).splitlines() or [type(e).__name__])[0]


def _check_tree(cls: type, d: Mapping, prefix: str, root: type) -> None:
    for key, value in d.items():
        path = f"{prefix}{key}"
        if key not in cls.__dataclass_fields__:
            raise unknown_key(path, root)
        child = _child(_hints(cls)[key])
        if child is not None and isinstance(value, Mapping):
            _check_tree(child, value, f"{path}.", root)
        else:
            check_value(cls, key, value)


def load_run_config(saved) -> TrainConfig:
    """A saved run's config (its ``config.yaml``, or a checkpoint's ``infos["config"]``; a dict or a
    ``DictConfig``) as the typed tree: a setting the run's config lacks gets the value the run was trained with
    (:data:`LEGACY`), else its default; the keys a run adds (:data:`RECORD_KEYS`) are dropped, the
    :data:`REQUIRED_KEYS` must be there."""
    from omegaconf import DictConfig, OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    d = OmegaConf.to_container(saved, resolve=True) if isinstance(saved, DictConfig) else copy.deepcopy(dict(saved))
    missing = [k for k in REQUIRED_KEYS if k not in d]
    if missing:
        raise ConfigError(f"not a training config: it lacks {', '.join(missing)}")
    for key in RECORD_KEYS:
        d.pop(key, None)
    for path, value in LEGACY.items():
        *groups, name = path.split(".")
        node = d
        for g in groups:
            node = node.setdefault(g, {})
        node.setdefault(name, value)
    algo = OneOf(Algo, suffix=" (train=ppo | train=distill)")("algo", d.get("algo", Algo.PPO.value))
    schema = TRAIN_SCHEMAS[algo]
    _check_tree(schema, d, "", schema)
    try:
        cfg = OmegaConf.merge(OmegaConf.structured(schema), d)
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise ConfigError(_omegaconf_line(e)) from None


# ---------------------------------------------------------------------------------------------------- key=value
def parse_options(argv, cls: type):
    """``key=value`` arguments -> an instance of the dataclass ``cls``, every check run. Values follow Hydra's
    override grammar (``seeds=[1,2]``, ``x=null``, ``'a b'``), and a float setting also takes a fraction
    (``push_duration_s=1/120``); dotted keys reach nested dataclasses and dicts (``scene.friction=0.8``); a leading
    ``+`` is ignored; a later value of a key replaces an earlier one. An unknown key is ``unknown key ...; did you
    mean ...?``, a bad value the field's own one-line message, a setting without a default that is not given
    ``<key>= is required: <its help>``."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    items = {}
    for a in argv:
        if "=" not in a or a.startswith("~"):
            raise ConfigError(f"unknown argument {a!r}: options are key=value")
        key, raw = a.split("=", 1)
        key = key.lstrip("+")
        resolve_key(cls, key)
        try:
            value = _parse([f"{key}={raw}"])[0].value()
        except ConfigError as e:
            raise ConfigError(f"{a!r} cannot be parsed: {e}") from None
        items[key] = check_key(cls, key, _fraction(cls, key, value), raw)
    for f in fields(cls):
        if _default(f) is MISSING and f.name not in items:
            raise ConfigError(f"{f.name}= is required: {f.metadata.get('help', f.name)}")
    try:
        cfg = OmegaConf.structured(cls)
        for key, value in items.items():
            OmegaConf.update(cfg, key, value, merge=False, force_add=True)
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise ConfigError(_omegaconf_line(e)) from None


_NUMBER = r"(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"
_FRACTION = re.compile(rf"\s*([-+]?{_NUMBER})\s*/\s*({_NUMBER})\s*")


def _fraction(cls: type, key: str, value):
    """``a/b`` given for a float setting (an entry of a dict of settings too): the number ``a / b``."""
    if not isinstance(value, str):
        return value
    owner, name, entry = resolve_key(cls, key)
    if entry is not None:
        owner, name = owner.__dataclass_fields__[name].metadata.get("keys"), entry
    match = _FRACTION.fullmatch(value) if owner is not None else None
    if match is None or _strip_optional(_hints(owner)[name])[0] is not float or float(match[2]) == 0:
        return value
    return float(match[1]) / float(match[2])


def _default(f):
    if f.default_factory is not MISSING:
        return f.default_factory()
    return f.default


def help_text(cls: type, prefix: str = "") -> str:
    """One line per option of the dataclass ``cls``: ``key=default`` and its one-line description (nested
    dataclasses as ``group.key=default``, a dict of settings as ``group.<key>=<value>``)."""
    rows = []

    def walk(c, pre):
        for f in fields(c):
            child = _child(_hints(c)[f.name])
            default = _default(f)
            if child is not None and default is not None:
                walk(child, f"{pre}{f.name}.")
            elif f.metadata.get("keys") is not None or isinstance(default, dict):
                rows.append((f"{pre}{f.name}.<key>=<value>", f.metadata.get("help", "")))
            else:
                rows.append((f"{pre}{f.name}={'???' if default is MISSING else render(default)}",
                             f.metadata.get("help", "")))

    walk(cls, prefix)
    width = min(max(len(k) for k, _ in rows), 40)
    return "\n".join(f"  {k:<{width}}  {h}" if len(k) <= width else f"  {k}\n  {'':<{width}}  {h}"
                     for k, h in rows)
