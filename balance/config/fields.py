"""The machinery of the typed config tree: the error type for bad input, the choices (``StrEnum`` classes), the
checks a field can carry, :func:`setting` (a field with its default, one-line help and check), :func:`check_value`
and :class:`Settings`, the base of every config dataclass (:mod:`balance.config.schema`).

Choices are ``StrEnum`` classes, but the fields that hold them are typed ``str`` and checked against the enum's
*values*: OmegaConf matches an Enum-typed field by member *name*, and ``mode=PLS-R`` or ``push_dir=3d`` are not
identifiers; a ``str`` field also keeps the saved ``config.yaml`` plain strings.
"""

from __future__ import annotations

import copy
import dataclasses
import enum
import functools
import math
import numbers
import typing
from collections.abc import Mapping
from dataclasses import MISSING, field, fields, is_dataclass
from typing import Any

from ..modes import MODES


class UsageError(Exception):
    """Bad input -- a setting, an option, a path, a checkpoint: one line, which the front ends print as
    ``error: <message>`` (exit 2). The one error type they catch (:class:`balance.runs.UsageError` is this class);
    the config's checks raise it as :class:`ConfigError`."""


class ConfigError(UsageError, ValueError):
    """A bad setting, found by a check of the config tree: a :class:`UsageError`, and a ``ValueError`` as a bad
    value passed to the scene or the env is."""


# ---------------------------------------------------------------------------------------------------- choices
#: the six control modes of the paper, named by :data:`balance.modes.MODES` (member ``PLS_R`` is ``"PLS-R"``)
ControlMode = enum.StrEnum("ControlMode", [(m.replace("-", "_"), m) for m in MODES], module=__name__)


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


class RobotContacts(enum.StrEnum):
    """Which robot shapes make contacts (with the ground, the board and the roller): every one, or the feet only
    (the others end an episode by their height before they touch anything, so their contact pairs only cost time)."""

    ALL = "all"
    FEET = "feet"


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


class RnnType(enum.StrEnum):
    """The recurrent layer of a recurrent actor (rsl-rl's ``RNNModel``)."""

    GRU = "gru"
    LSTM = "lstm"


class PushDir(enum.StrEnum):
    """Direction of the disturbance test's pushes: uniform in the ground plane, or on the sphere."""

    HORIZONTAL = "horizontal"
    THREE_D = "3d"


class PushProtocol(enum.StrEnum):
    """The disturbance test (:mod:`balance.evaluation`): ours (pushes of whole control steps, the last force
    survived) or the reference code's (3-D pushes of ``push_duration_s``, counted as the next force)."""

    OURS = "ours"
    REFERENCE = "reference"


class PolicyBackend(enum.StrEnum):
    """The runtime of an exported policy (:meth:`balance.deploy.Policy.load`): onnxruntime, numpy, or the first that
    can run it."""

    AUTO = "auto"
    ONNX = "onnx"
    NUMPY = "numpy"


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

    def __init__(
        self, lo: int, hi: int | None = None, text: str | None = None, null: bool = False, show_repr: bool = True
    ):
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

    def __init__(
        self,
        gt: float | None = None,
        ge: float | None = None,
        text: str | None = None,
        null: bool = False,
        finite: bool = False,
        show_raw: bool = False,
    ):
        self.gt, self.ge, self.null, self.finite, self.show_raw = gt, ge, null, finite, show_raw
        self.text = text or (f"> {gt:g}" if gt is not None else f">= {ge:g}" if ge is not None else "a number")

    def __call__(self, name, value, raw=None):
        if value is None and self.null:
            return value
        if (
            _is_number(value)
            and (self.gt is None or value > self.gt)
            and (self.ge is None or value >= self.ge)
            and (not self.finite or math.isfinite(value))
        ):
            return value
        shown = (raw if raw is not None else render(value)) if self.show_raw else repr(value)
        raise ConfigError(f"{name}={shown} is not allowed; it must be {self.text}")


class ScaleRange(Check):
    """A ``(lo, hi)`` pair of scale factors with ``0 < lo <= hi``, normalized to a tuple of floats (``null=True``:
    or None)."""

    def __init__(self, null: bool = False):
        self.null = null

    def __call__(self, name, value, raw=None):
        if value is None and self.null:
            return value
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
            raise ConfigError(
                f"{name}={value!r} is not allowed; it must be a non-empty list of integers, e.g. {name}=[1,2,3]"
            )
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
            raise ConfigError(f"{name}={shown} is not allowed; it must be a mode or a list, e.g. {name}=[PLS-R,PLS-RP]")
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


class TextList(Check):
    """A non-empty list of non-empty strings (one string: a list of one), or null; ``what`` names an item in the
    error (``folder``, ``label``)."""

    def __init__(self, what: str = "text"):
        self.what = what

    def __call__(self, name, value, raw=None):
        if value is None:
            return value
        value = [value] if isinstance(value, str) else value
        if _is_list(value) and value and all(isinstance(v, str) and v.strip() for v in value):
            return list(value)
        shown = raw if raw is not None else render(value)
        raise ConfigError(f"{name}={shown} is not allowed; it must be a list of {self.what}s, e.g. {name}=[a,b]")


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
    """A mapping of the settings of the dataclass ``cls`` (its ``from_dict`` checks their keys and values);
    ``what`` names them in the error."""

    def __init__(self, cls: type, what: str = "scene settings"):
        self.cls, self.what = cls, what

    def __call__(self, name, value, raw=None):
        if not isinstance(value, Mapping):
            raise ConfigError(f"{name}={value!r} is not allowed; it must be a mapping of {self.what}")
        self.cls.from_dict(dict(value))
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


@functools.cache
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
        text = (
            "a mapping"
            if origin is dict or is_dataclass(hint)
            else "a value of type " + getattr(hint, "__name__", str(hint))
        )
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

    #: what one field is called in :meth:`from_dict`'s error ("unknown <ITEM>(s) ...")
    ITEM: typing.ClassVar[str] = "setting"

    @classmethod
    def from_dict(cls, d: Mapping | None):
        """An instance from a dict of some of its fields (the rest at their defaults); a key that is not a field
        is one :class:`ConfigError` line naming the allowed ones."""
        d = dict(d or {})
        names = sorted(f.name for f in fields(cls))
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise ConfigError(f"unknown {cls.ITEM}(s) {', '.join(unknown)}; allowed: {', '.join(names)}")
        return cls(**d)

    def to_dict(self) -> dict:
        """Every field, nested settings as dicts."""
        return dataclasses.asdict(self)


def hint(cls: type, name: str) -> tuple[Any, bool]:
    """The type of the field ``name`` of the dataclass ``cls`` without ``Optional``, and whether it is optional."""
    return _strip_optional(_hints(cls)[name])


def nested(cls: type, name: str) -> type | None:
    """The dataclass the field ``name`` of ``cls`` holds (``None`` for a plain value)."""
    h = hint(cls, name)[0]
    return h if isinstance(h, type) and is_dataclass(h) else None


def field_default(f):
    """A field's default (a fresh copy for a list, dict or dataclass default), or ``MISSING``."""
    if f.default_factory is not MISSING:
        return f.default_factory()
    return f.default
