"""Where evaluations and exports of a checkpoint are written, and what keeps one from replacing another's.

* ``play.py``: ``<run dir>/eval/model_<it>/`` for the default settings, ``<run dir>/eval/model_<it>-<key=value,...>/``
  for others (:func:`folder_name`: the options that differ from their defaults, in the options' order, a dict's
  entries as ``<name>.<key>=<value>`` sorted by key); options that do not change the numbers (play.py's
  :data:`balance.player.NOT_IN_NAME`) are left out of the name and recorded in eval.json all the same;
* ``python -m balance.sim2sim``: ``<run dir>/sim2sim/model_<it>[-<key=value,...>]/`` likewise;
* ``export=true``: ``<run dir>/exported/model_<it>/`` (``manifest.json`` names the checkpoint and its sha256).

A folder named by its settings is replaced as a whole, written beside it first (:func:`replace_folder`); an explicit
``out_dir`` holding the JSON of another checkpoint or of other settings is refused (:func:`check_folder`). The JSON
files store paths relative to their own folder (:func:`relative`); readers resolve them with :func:`resolve`.
Standard library only (the deployment runtime reads manifests through it).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
from dataclasses import asdict
from pathlib import Path

from .cli import UsageError

#: the longest folder name written; longer settings are cut and end in a hash of them all
MAX_NAME = 160
_UNSAFE = re.compile(r"[^A-Za-z0-9._=,+\-\[\]]")


def sha256(path) -> str:
    """The hex sha256 of a file."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def relative(path, start) -> str:
    """``path`` relative to the folder ``start`` (``..`` where needed), POSIX separators."""
    return Path(os.path.relpath(Path(path).resolve(), Path(start).resolve())).as_posix()


def resolve(value, start) -> Path | None:
    """A path stored by :func:`relative` (or an older absolute one) as a path, from the folder ``start``."""
    if value is None:
        return None
    p = Path(value)
    return p if p.is_absolute() else Path(os.path.normpath(Path(start) / p))


def _text(v) -> str:
    if v is None:
        return "null"
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return format(v, ".12g")
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(_text(x) for x in v) + "]"
    return str(v)


def settings(opts, ignored=()) -> dict:
    """The options of ``opts`` (a :class:`balance.config.Settings` dataclass) that are not in ``ignored``, as JSON
    values."""
    return json.loads(json.dumps({k: v for k, v in asdict(opts).items() if k not in ignored}))


def differing(opts, ignored=()) -> list[tuple[str, object]]:
    """(key, value) of every option of ``opts`` that differs from its default, in the options' order; a dict's
    entries as ``<name>.<key>`` (sorted), every entry of it counting as a difference."""
    now, default = settings(opts, ignored), settings(type(opts)(), ignored)
    out = []
    for k, v in now.items():
        if isinstance(v, dict):
            out += [(f"{k}.{sub}", v[sub]) for sub in sorted(v) if default.get(k, {}).get(sub, object()) != v[sub]]
        elif v != default.get(k):
            out.append((k, v))
    return out


def folder_name(stem: str, opts, ignored=()) -> str:
    """``<stem>`` for the default settings, ``<stem>-<key=value,...>`` otherwise (:func:`differing`), only
    filesystem-safe characters (others become ``_``) and at most :data:`MAX_NAME` characters (a longer one is cut
    and ends in ``~<hash of the settings>``)."""
    diff = differing(opts, ignored)
    if not diff:
        return stem
    name = _UNSAFE.sub("_", f"{stem}-" + ",".join(f"{k}={_text(v)}" for k, v in diff))
    if len(name) > MAX_NAME:
        h = hashlib.sha256(json.dumps(diff, sort_keys=True).encode()).hexdigest()[:12]
        name = name[: MAX_NAME - 13] + "~" + h
    return name


def check_folder(folder: Path, filename: str, identity: dict, options: dict, ignored=()) -> None:
    """Refuse (:class:`UsageError`) to write ``folder/filename`` over one of another checkpoint or other settings:
    ``identity`` (e.g. ``{"checkpoint_sha256": ...}``) must equal the old file's, and ``options`` its ``options``
    outside ``ignored``."""
    old_path = Path(folder) / filename
    if not old_path.is_file():
        return
    try:
        old = json.loads(old_path.read_text())
    except (OSError, ValueError):
        old = None
    if not isinstance(old, dict):
        raise UsageError(f"{old_path} exists and is not readable JSON; choose another out_dir or remove it")
    for key, value in identity.items():
        if old.get(key) != value:
            what = old.get("checkpoint") or "an unknown checkpoint"
            raise UsageError(
                f"{old_path} holds the results of another checkpoint ({what}, {key} "
                f"{str(old.get(key))[:12]}… != {str(value)[:12]}…); choose another out_dir or remove it"
            )
    was = old.get("options")
    if not isinstance(was, dict):
        raise UsageError(
            f"{old_path} does not record the options it was made with; choose another out_dir or remove it"
        )
    now = json.loads(json.dumps(options))
    keys = [k for k in dict.fromkeys([*was, *now]) if k not in ignored]
    diff = [f"{k}={_text(was.get(k))} (now {_text(now.get(k))})" for k in keys if was.get(k) != now.get(k)]
    if diff:
        raise UsageError(
            f"{old_path} holds results with other settings: {', '.join(diff)}; choose another out_dir or remove it"
        )


def staging(final: Path) -> Path:
    """A fresh folder beside ``final`` to write its contents into before :func:`replace_folder`."""
    final = Path(final)
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.with_name(f".{final.name}.tmp{os.getpid()}")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir()
    return tmp


def replace_folder(tmp: Path, final: Path) -> None:
    """Put the finished folder ``tmp`` in place of ``final`` (its old contents removed), by renames."""
    final = Path(final)
    old = final.with_name(f".{final.name}.old{os.getpid()}")
    if final.exists():
        os.replace(final, old)
    os.replace(tmp, final)
    shutil.rmtree(old, ignore_errors=True)


def write_json(path: Path, data: dict) -> None:
    """``data`` as indented JSON at ``path``, through a temp file and ``os.replace``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        tmp.write_text(json.dumps(data, indent=2) + "\n")
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
