"""Every setting of the project in one typed tree: the defaults, their one-line help and their checks.

Four modules, each name re-exported here (``from balance.config import X``):

* :mod:`balance.config.fields`: the machinery. :class:`UsageError` (the one error type for bad input; the checks
  raise it as :class:`ConfigError`), the choices (``StrEnum`` classes: :class:`Reward`, :class:`Obs`, ...), the
  checks a field carries (:class:`OneOf`, :class:`Int`, :class:`Seeds`, ...), ``setting(default, help, check)``
  and :class:`Settings`, the base of the dataclasses.
* :mod:`balance.config.schema`: the dataclasses, each field written once:

  * :class:`SceneConfig` (the physics of :class:`balance.scene.Scene`; its ``scene:`` part :class:`SceneSettings`),
  * :class:`EnvConfig` (the task of :class:`balance.env.BalanceEnv`: observation variant, reward, terminations,
    domain randomization, sensors; its ``env:`` part :class:`EnvSettings`),
  * :class:`PPOConfig` and :class:`DistillConfig` (``configs/train/ppo.yaml`` and ``distill.yaml``),
  * :class:`TaskConfig` (``task/`` and ``mode/``) and :class:`RunConfig` (``config.yaml``'s own keys), which with
    the algorithm make :class:`TrainConfig` and :class:`DistillTrainConfig`, the config ``python train.py``
    composes: the task switches, ``mode``, the algorithm's keys and the run's keys at the top level,
    ``env.<key>`` and ``scene.<key>`` below.

* :mod:`balance.config.tools`: the options of the other commands: :class:`EvalConfig` (evaluation episodes and
  the disturbance protocols of ``play.py``), :class:`Sim2SimConfig` (``python -m balance.sim2sim``),
  :class:`SweepConfig` (``python -m balance.sweep``), :class:`BenchConfig` (``python -m balance.bench``) and
  :class:`PrecompileConfig` (``python -m balance.precompile``).

* :mod:`balance.config.hydra`: the tree on the command line and in Hydra. :func:`register` stores the training
  schema in the ConfigStore (``ppo_schema``: :class:`TrainConfig`; ``distill_schema``:
  :class:`DistillTrainConfig`, a subclass); ``configs/config.yaml`` names ``ppo_schema`` first in its defaults and
  ``configs/train/distill.yaml`` names ``/distill_schema``, so every YAML value and every override is typed, and
  the YAML files hold only the groups and what differs from these defaults. :func:`compose` composes
  ``configs/`` for a list of overrides (a structured ``DictConfig``; each override's key and value checked first
  by :func:`check_overrides`), :func:`to_object` turns it into the typed tree (every check run),
  :func:`load_run_config` reads a saved run's ``config.yaml`` (or a checkpoint's ``infos["config"]``) back,
  filling a setting that did not exist yet with the value the run was trained with (:data:`LEGACY`).
  :func:`parse_options` and :func:`help_text` are a ``key=value`` command line over any of the dataclasses, with
  Hydra's value grammar; :func:`train_help` is ``python train.py --help``.

Choices are ``StrEnum`` classes, but the fields that hold them are typed ``str`` and checked against the enum's
*values*: OmegaConf matches an Enum-typed field by member *name*, and ``mode=PLS-R`` or ``push_dir=3d`` are not
identifiers; a ``str`` field also keeps the saved ``config.yaml`` plain strings. A bad value, an unknown key
(``unknown key 'num_env'; did you mean num_envs?``) or a broken rule raises :class:`ConfigError` (a
:class:`UsageError`) with one line, which the front ends print as ``error: <line>``.

Nothing here imports warp, torch or newton.
"""

from .fields import (
    Algo,
    BoardAttach,
    Check,
    Choices,
    Cone,
    ConfigError,
    Console,
    Contents,
    ControlMode,
    EffortLimit,
    Flag,
    Folder,
    Int,
    Integrator,
    IntList,
    LossType,
    ModeName,
    Modes,
    Number,
    Obs,
    OneOf,
    PolicyBackend,
    PpoUpdate,
    PushDir,
    PushProtocol,
    Reward,
    RnnType,
    RobotContacts,
    RollerShape,
    Sampling,
    ScaleRange,
    SceneKeys,
    Schedule,
    Seeds,
    Settings,
    Solver,
    TorchCompileMode,
    UsageError,
    check_value,
    field_default,
    field_like,
    hint,
    nested,
    render,
    setting,
    values,
)
from .hydra import (
    CONFIG_DIR,
    GROUPS,
    check_key,
    check_overrides,
    compose,
    format_rows,
    group_options,
    help_rows,
    help_text,
    load_run_config,
    one_line,
    parse_options,
    parse_overrides,
    register,
    resolve_key,
    to_object,
    train_help,
    unknown_key,
)
from .schema import (
    LEGACY,
    RECORD_KEYS,
    REQUIRED_KEYS,
    TRAIN_SCHEMAS,
    DistillConfig,
    DistillTrainConfig,
    EnvConfig,
    EnvSettings,
    PPOConfig,
    RunConfig,
    SceneConfig,
    SceneSettings,
    SensorNoiseStd,
    TaskConfig,
    TeacherModel,
    TrainConfig,
    draws_roller_inertia,
)
from .tools import BenchConfig, EvalConfig, PrecompileConfig, Sim2SimConfig, SweepConfig

__all__ = [
    # fields
    "UsageError",
    "ConfigError",
    "ControlMode",
    "Reward",
    "Obs",
    "BoardAttach",
    "Contents",
    "RobotContacts",
    "RollerShape",
    "Solver",
    "Integrator",
    "Cone",
    "EffortLimit",
    "Algo",
    "Schedule",
    "PpoUpdate",
    "TorchCompileMode",
    "Console",
    "LossType",
    "RnnType",
    "PushDir",
    "PushProtocol",
    "PolicyBackend",
    "Sampling",
    "values",
    "render",
    "Check",
    "OneOf",
    "ModeName",
    "Flag",
    "Int",
    "Number",
    "ScaleRange",
    "Seeds",
    "IntList",
    "Modes",
    "Choices",
    "Folder",
    "SceneKeys",
    "setting",
    "field_like",
    "check_value",
    "Settings",
    "hint",
    "nested",
    "field_default",
    # schema
    "SceneSettings",
    "SensorNoiseStd",
    "SceneConfig",
    "EnvSettings",
    "EnvConfig",
    "TaskConfig",
    "TeacherModel",
    "PPOConfig",
    "DistillConfig",
    "RunConfig",
    "TrainConfig",
    "draws_roller_inertia",
    "DistillTrainConfig",
    "TRAIN_SCHEMAS",
    "LEGACY",
    "REQUIRED_KEYS",
    "RECORD_KEYS",
    "EvalConfig",
    "Sim2SimConfig",
    "SweepConfig",
    "BenchConfig",
    "PrecompileConfig",
    # hydra
    "CONFIG_DIR",
    "GROUPS",
    "unknown_key",
    "resolve_key",
    "check_key",
    "parse_overrides",
    "one_line",
    "register",
    "check_overrides",
    "compose",
    "to_object",
    "load_run_config",
    "parse_options",
    "help_rows",
    "format_rows",
    "help_text",
    "group_options",
    "train_help",
]
