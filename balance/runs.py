"""Run directories and what is in them: their naming, checkpoints (find, load, the acting policy's weights, the
config a checkpoint carries), atomic writes, ``config.yaml`` and the truncation of ``metrics.csv`` on resume; and
:class:`UsageError`, the one error type for bad input (defined by :mod:`balance.config`, the lowest layer that
raises it). The bottom of the training code: nothing here imports the rest of the package but that error type
(torch and yaml load on first use).

A run directory ``runs/<mode>/<YYYYmmdd-HHMMSS>_s<seed>/`` holds

* ``config.yaml``: the fully resolved config (also stored in every checkpoint's ``infos["config"]``);
* ``model_<it>.pt``: rsl-rl checkpoints, written atomically (temp file in the same folder, then ``os.replace``);
  ``iter`` is the index of the last finished iteration, so a resume starts at ``iter + 1``;
* ``metrics.csv``: one row per iteration (see :data:`balance.logger.METRIC_COLUMNS`), appended on resume: one
  unbroken line of training. A resume from a checkpoint other than the latest starts a new directory
  (:func:`branch_dir`) whose ``metrics.csv`` begins with the parent's rows up to that checkpoint
  (:func:`copy_metrics`) and whose config names it (``parent``, ``parent_sha256``); the parent is not touched;
* TensorBoard event files and rsl-rl's ``git/`` diffs.

``seeds=[...]`` (seed-batched training, :mod:`balance.batched`) writes one such directory per seed.
"""

from __future__ import annotations

import csv
import datetime
import json
import math
import os
import re
from pathlib import Path

from .config import UsageError

REPO_ROOT = Path(__file__).resolve().parents[1]
CHECKPOINT_RE = re.compile(r"^model_(\d+)\.pt$")
#: ``state_<it>.pt``: the run's state at ``model_<it>.pt`` that an exact continuation needs (:func:`state_path`)
STATE_RE = re.compile(r"^state_(\d+)\.pt$")
#: the checkpoint of the run's highest mean training reward so far (``save_best_after``), and what it was
BEST_CHECKPOINT, BEST_INFO = "model_best.pt", "best.json"


# ---------------------------------------------------------------------------------------------------- run directories
def default_run_dir(cfg, stamp: str | None = None) -> Path:
    stamp = stamp or datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return REPO_ROOT / "runs" / str(cfg.mode) / f"{stamp}_s{cfg.seed}"


def truncate_metrics(path: Path, start_it: int) -> None:
    """Drop rows of iterations >= ``start_it``: a resume from a run's latest checkpoint redoes the iterations logged
    after it (an interrupted run's unsaved ones)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) < start_it]
    if len(keep) == len(rows):
        return

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(keep)

    atomic_write(path, write)


def branch_dir(parent_dir: Path, it: int) -> Path:
    """The run directory of a resume from checkpoint ``it`` of ``parent_dir`` that is not its latest:
    ``<parent_dir>-from<it>``, or ``-from<it>-<k>`` (k = 2, 3, ...) beside an earlier branch from it."""
    parent_dir = Path(parent_dir)
    base = parent_dir.with_name(f"{parent_dir.name}-from{it}")
    d, k = base, 2
    while d.exists():
        d, k = base.with_name(f"{base.name}-{k}"), k + 1
    return d


def copy_metrics(src: Path, dst: Path, start_it: int) -> None:
    """Write the header and the rows of iterations < ``start_it`` of ``src`` (``metrics.csv``) to ``dst``, atomically:
    a branched run's metrics begin with its parent's line of training up to the checkpoint it started from."""
    if not Path(src).exists():
        return
    with open(src, newline="") as f:
        rows = list(csv.reader(f))
    keep = rows[:1] + [r for r in rows[1:] if r and int(r[0]) < start_it]

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(keep)

    atomic_write(dst, write)


def file_sha256(path: Path) -> str:
    import hashlib

    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------------- checkpoints
def checkpoints(run_dir: str | os.PathLike) -> list[Path]:
    """The ``model_<it>.pt`` files of a run directory, oldest (lowest ``it``) first."""
    d = Path(run_dir)
    found = (
        sorted((int(m.group(1)), f) for f in d.iterdir() if (m := CHECKPOINT_RE.match(f.name))) if d.is_dir() else []
    )
    return [f for _, f in found]


def read_best(run_dir: str | os.PathLike | None) -> dict | None:
    """``best.json`` of a run directory (the iteration, env steps, mean reward and episode length of its
    ``model_best.pt``), or None where there is none or it is unreadable."""
    if run_dir is None:
        return None
    p = Path(run_dir) / BEST_INFO
    try:
        best = json.loads(p.read_text())
        return best if isinstance(best, dict) and math.isfinite(float(best["mean_reward"])) else None
    except (OSError, ValueError, KeyError, TypeError):
        return None


def checkpoint_stem(path: str | os.PathLike, iteration: int | None = None) -> str:
    """The name of a checkpoint's evaluation and export folders (play.py, ``balance.sim2sim``): the file's stem
    (``model_<it>``), with the iteration added where the name does not carry it (``model_best`` ->
    ``model_best_<it>``: a later best is another policy, in folders of its own). ``iteration``: the checkpoint's
    ``iter`` where already loaded (else it is read from the file)."""
    p = Path(path)
    if CHECKPOINT_RE.match(p.name):
        return p.stem
    if iteration is None:
        iteration = load_checkpoint(p).get("iter")
    return p.stem if iteration is None else f"{p.stem}_{int(iteration)}"


def state_path(checkpoint: str | os.PathLike) -> Path:
    """``state_<it>.pt`` beside ``model_<it>.pt``: the worlds, the RNG states and the episode windows at that
    checkpoint, with which a resume continues exactly as the run would have gone on
    (:meth:`balance.runner.BalanceRunner.continuation_state`). A run keeps it for its newest checkpoint only."""
    p = Path(checkpoint)
    m = CHECKPOINT_RE.match(p.name)
    if m is None:
        raise ValueError(f"{p} is not a model_<iteration>.pt checkpoint")
    return p.with_name(f"state_{m.group(1)}.pt")


def remove_stale_temporaries(run_dir: str | os.PathLike) -> list[Path]:
    """Delete the temporary files an interrupted checkpoint write left in ``run_dir`` (``.model_<it>.pt.tmp<pid>``,
    ``.state_<it>.pt.tmp<pid>``, ``.best.json.tmp<pid>``, see :func:`atomic_write`); returns them."""
    d = Path(run_dir)
    stale = sorted([*d.glob(".model_*.pt.tmp*"), *d.glob(".state_*.pt.tmp*"), *d.glob(f".{BEST_INFO}.tmp*")])
    for f in stale:
        f.unlink(missing_ok=True)
    return stale


def find_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint file as given, or the latest ``model_<it>.pt`` (highest ``it``) of a run directory."""
    p = Path(path).expanduser()
    if p.is_dir():
        found = sorted((int(m.group(1)), f) for f in p.iterdir() if (m := CHECKPOINT_RE.match(f.name)))
        if not found:
            raise UsageError(f"no checkpoint (model_<iteration>.pt) in {p}")
        return found[-1][1]
    if not p.is_file():
        raise UsageError(f"checkpoint {p} does not exist")
    return p


def load_checkpoint(path: Path, map_location="cpu", resume: bool = False) -> dict:
    """``torch.load`` an rsl-rl checkpoint; a missing, unreadable or foreign file is a :class:`UsageError`. A
    weights-only checkpoint (:func:`weights_only`: no optimizer state) evaluates, exports and teaches as any
    other; with ``resume=True`` (training goes on from it) it is a :class:`UsageError` too."""
    import torch

    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # truncated zip, pickle garbage, wrong format
        msg = (str(e).splitlines() or ["unreadable"])[0].split(". ")[0][:160]
        raise UsageError(f"checkpoint {path} is corrupt or not a checkpoint ({type(e).__name__}: {msg})") from None
    needed = ("actor_state_dict", "critic_state_dict", "iter")
    distilled = ("student_state_dict", "teacher_state_dict", "iter")  # algo=distill
    if not isinstance(ckpt, dict) or (any(k not in ckpt for k in needed) and any(k not in ckpt for k in distilled)):
        lacks = ", ".join(needed + ("optimizer_state_dict",))
        raise UsageError(f"checkpoint {path} is not an rsl-rl 5.x checkpoint (it lacks {lacks})")
    if resume and "optimizer_state_dict" not in ckpt:
        raise UsageError(
            f"checkpoint {path} holds the weights only (no optimizer state): it can be evaluated, exported or "
            "teach, not be resumed"
        )
    return ckpt


def weights_only(ckpt: dict) -> dict:
    """A checkpoint dict without what only training on needs (the optimizer state): about a third of the size, for
    the final policies a result keeps (:func:`load_checkpoint` reads it; ``play.py`` evaluates it)."""
    return {k: v for k, v in ckpt.items() if "optimizer" not in k}


def previous_good_checkpoint(bad: Path) -> str:
    """What to say after the newest checkpoint ``bad`` of a run did not load: the next older one that loads and the
    command that resumes from it (a new run beside this one), or that there is none."""
    found = sorted(
        ((int(m.group(1)), f) for f in bad.parent.iterdir() if (m := CHECKPOINT_RE.match(f.name)) and f != bad),
        reverse=True,
    )
    for _, f in found:
        try:
            load_checkpoint(f)
        except UsageError:
            continue
        return f"the previous good checkpoint is {f.name}; resume from it with: python train.py resume={f}"
    return f"no earlier checkpoint of {bad.parent} loads"


def state_mismatch(saved: dict, current: dict) -> str | None:
    """The first tensor of the networks' state dicts (``<name>_state_dict`` entries, optimizers left out) whose
    shape or presence differs between the checkpoint dict ``saved`` and ``current`` (the same dict of the networks
    that this config builds): ``actor.mlp.0.weight: saved [256, 60], this config [32, 60]``; None when all fit."""
    for part, cur in current.items():
        if not part.endswith("_state_dict") or "optimizer" in part or not isinstance(saved.get(part), dict):
            continue
        name, sav = part[: -len("_state_dict")], saved[part]
        for k, v in cur.items():
            if k not in sav:
                return f"{name}.{k}: not in the checkpoint, this config {list(v.shape)}"
            if tuple(sav[k].shape) != tuple(v.shape):
                return f"{name}.{k}: saved {list(sav[k].shape)}, this config {list(v.shape)}"
        for k in sav:
            if k not in cur:
                return f"{name}.{k}: saved {list(sav[k].shape)}, not in this config"
    return None


def policy_state_dict(ckpt: dict) -> dict:
    """The acting policy's weights: PPO's actor, or a distilled student."""
    return ckpt["actor_state_dict"] if "actor_state_dict" in ckpt else ckpt["student_state_dict"]


def checkpoint_config(ckpt: dict, path: Path) -> dict:
    """The training config of a checkpoint: ``infos["config"]``, else the ``config.yaml`` beside it."""
    infos = ckpt.get("infos") or {}
    if isinstance(infos, dict) and isinstance(infos.get("config"), dict):
        return infos["config"]
    beside = path.parent / "config.yaml"
    if beside.is_file():
        import yaml

        with open(beside) as f:
            return yaml.safe_load(f)
    raise UsageError(f"checkpoint {path} carries no config and there is no config.yaml beside it")


def latest_checkpoint(run_dir: Path) -> Path | None:
    """The ``model_<it>.pt`` of highest ``it`` in ``run_dir``, or None."""
    run_dir = Path(run_dir)
    found = (
        sorted((int(m.group(1)), f) for f in run_dir.iterdir() if (m := CHECKPOINT_RE.match(f.name)))
        if run_dir.is_dir()
        else []
    )
    return found[-1][1] if found else None


def capacity_message(error: str, run_dirs) -> str:
    """The one line of a run (or the seeds' ``run_dirs`` of a batch) stopped by a buffer overflow (``error``, the
    :class:`~balance.scene.CapacityError`'s text): the iteration in progress is not saved; the latest checkpoint was
    saved before the overflow (every rollout is checked before its update); the resume command raises the sizes
    ``error`` names."""
    dirs = [Path(run_dirs)] if isinstance(run_dirs, (str, os.PathLike)) else [Path(d) for d in run_dirs]
    sizes = " ".join(f"scene.{k}=<larger>" for k in ("nconmax", "njmax") if f"scene.{k}" in error) or (
        "scene.nconmax=<larger> scene.njmax=<larger>"
    )
    latest = [latest_checkpoint(d) for d in dirs]
    if all(p is None for p in latest):
        return f"{error}; no checkpoint was written; start again with {sizes}"
    where = (
        latest[0].name
        if len(dirs) == 1
        else ", ".join(f"{d} ({p.name if p else 'none yet'})" for d, p in zip(dirs, latest))
    )
    target = str(dirs[0]) if len(dirs) == 1 else "<run dir>"
    return (
        f"{error}; the iteration in progress was not saved; latest checkpoint: {where}; continue with: "
        f"python train.py resume={target} {sizes}"
    )


def atomic_write(path: Path, write) -> None:
    """``write(tmp_path)`` into a temp file in ``path``'s folder, then ``os.replace`` it onto ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def write_yaml(path: Path, data: dict) -> None:
    """``data`` as YAML (keys in their order), written atomically (:func:`atomic_write`)."""
    import yaml

    def write(tmp):
        with open(tmp, "w") as f:
            yaml.safe_dump(data, f, sort_keys=False)

    atomic_write(path, write)
