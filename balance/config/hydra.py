"""The config tree on the command line and in Hydra: dotted keys and their did-you-mean (:func:`unknown_key`,
:func:`check_key`), the training schema in Hydra's ConfigStore (:func:`register`), the composition of ``configs/``
(:func:`check_overrides`, :func:`compose`, :func:`to_object`), a saved run's config read back
(:func:`load_run_config`), ``key=value`` options over any config dataclass (:func:`parse_options`) and their help
(:func:`help_text`, :func:`train_help`).

Nothing here imports hydra or omegaconf at module level.
"""

from __future__ import annotations

import copy
import difflib
import re
import typing
from collections.abc import Mapping
from dataclasses import MISSING, fields, is_dataclass
from pathlib import Path

from .fields import Algo, ConfigError, OneOf, check_value, field_default, hint, nested, render
from .schema import LEGACY, RECORD_KEYS, REQUIRED_KEYS, TRAIN_SCHEMAS, DistillTrainConfig, TrainConfig

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"
#: the Hydra config groups of ``configs/`` -> the key their option's file sets (Hydra checks the option names)
GROUPS = {"task": "task", "mode": "mode", "train": "algo"}


# ---------------------------------------------------------------------------------------------------- keys
def _paths(cls: type, prefix: str = "") -> list[str]:
    out = []
    for f in fields(cls):
        out.append(prefix + f.name)
        child = nested(cls, f.name) or f.metadata.get("keys")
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
        level = [p for p in paths if p.startswith(group) and "." not in p[len(group) :]]
        near = [group + m for m in difflib.get_close_matches(last, [p[len(group) :] for p in level], n=1)]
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
        rest = parts[i + 1 :]
        if not rest:
            return owner, part, None
        f = names[part]
        child = nested(owner, part)
        if child is not None:
            owner = child
            continue
        keys = f.metadata.get("keys")
        if keys is not None:  # a dict of settings named by a dataclass's fields
            if len(rest) != 1 or rest[0] not in keys.__dataclass_fields__:
                raise unknown_key(key, cls)
            return owner, part, rest[0]
        if typing.get_origin(hint(owner, part)[0]) is dict:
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


def parse_overrides(overrides) -> list:
    """Hydra's parse of ``key=value`` overrides; a grammar error is one line."""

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


def check_overrides(overrides, schema: type | None = None) -> type:
    """Check each ``key=value`` override's key and value against the training schema (``schema``; by default
    :class:`TrainConfig`, or with ``train=distill`` :class:`DistillTrainConfig`), which it returns: an unknown
    key (``+key=`` too) is ``unknown key ...; did you mean ...?``, a bad value the field's own one-line message.
    Group choices are Hydra's to check."""
    parsed = parse_overrides(overrides)
    if schema is None:
        train = next(
            (ov.value() for ov in parsed if ov.key_or_group == "train" and not ov.is_sweep_override()), Algo.PPO
        )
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
            raise ConfigError(
                f"{key} is for train=distill only"
                + (" (PPO sets its rate with schedule=adaptive | fixed)" if key == "learning_rate_final" else "")
            ) from None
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
        child = nested(cls, key)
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
            value = parse_overrides([f"{key}={raw}"])[0].value()
        except ConfigError as e:
            raise ConfigError(f"{a!r} cannot be parsed: {e}") from None
        items[key] = check_key(cls, key, _fraction(cls, key, value), raw)
    for f in fields(cls):
        if field_default(f) is MISSING and f.name not in items:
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
    if match is None or hint(owner, name)[0] is not float or float(match[2]) == 0:
        return value
    return float(match[1]) / float(match[2])


def help_rows(cls: type, prefix: str = "") -> list[tuple[str, str]]:
    """``(key=default, one-line description)`` for every option of the dataclass ``cls`` (nested dataclasses as
    ``group.key=default``, a dict of settings as ``group.<key>=<value>``)."""
    rows = []

    def walk(c, pre):
        for f in fields(c):
            child = nested(c, f.name)
            default = field_default(f)
            if child is not None and default is not None:
                walk(child, f"{pre}{f.name}.")
            elif f.metadata.get("keys") is not None or isinstance(default, dict):
                rows.append((f"{pre}{f.name}.<key>=<value>", f.metadata.get("help", "")))
            else:
                rows.append(
                    (f"{pre}{f.name}={'???' if default is MISSING else render(default)}", f.metadata.get("help", ""))
                )

    walk(cls, prefix)
    return rows


def format_rows(rows) -> str:
    """Rows of :func:`help_rows` as indented lines, the descriptions aligned (a long key on a line of its own)."""
    width = min(max(len(k) for k, _ in rows), 40)
    return "\n".join(f"  {k:<{width}}  {h}" if len(k) <= width else f"  {k}\n  {'':<{width}}  {h}" for k, h in rows)


def help_text(cls: type, prefix: str = "") -> str:
    """One line per option of the dataclass ``cls``: ``key=default`` and its one-line description (nested
    dataclasses as ``group.key=default``, a dict of settings as ``group.<key>=<value>``)."""
    return format_rows(help_rows(cls, prefix))


def group_options() -> dict[str, tuple[list[str], str]]:
    """Each config group of ``configs/`` -> (its options, the one ``configs/config.yaml`` picks by default)."""
    import yaml

    picked = {}
    for entry in yaml.safe_load((CONFIG_DIR / "config.yaml").read_text())["defaults"]:
        if isinstance(entry, dict):
            picked.update({k: v for k, v in entry.items() if k in GROUPS})
    return {g: (sorted(p.stem for p in (CONFIG_DIR / g).glob("*.yaml")), picked[g]) for g in GROUPS}


def train_help() -> str:
    """``python train.py --help``: the config groups and their options, every setting of :class:`TrainConfig`
    with its default and one-line description, and the settings ``train=distill`` sets otherwise or adds."""
    ppo, distill = help_rows(TrainConfig), help_rows(DistillTrainConfig)
    sets = TrainConfig.__dataclass_fields__
    groups = [
        (f"{g}={'|'.join(options)}", f"default {picked}: {sets[GROUPS[g]].metadata['help']}")
        for g, (options, picked) in group_options().items()
    ]
    return "\n".join(
        [
            "usage: python train.py [group=option ...] [key=value ...]",
            "       python train.py --cfg job [key=value ...]   print the composed config (Hydra)",
            "       python train.py -m key=a,b ...               one run per value (Hydra's multirun)",
            "",
            "Train a balance policy (rsl-rl PPO, or distillation with train=distill); bad input is one error line.",
            "",
            "config groups (configs/<group>/<option>.yaml):",
            format_rows(groups),
            "",
            "settings (key=default):",
            format_rows(ppo),
            "",
            "train=distill: these settings instead, and its own:",
            format_rows([r for r in distill if r not in ppo]),
        ]
    )
