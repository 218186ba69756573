"""The sweep's state on disk: the manifest ``<out>/sweep.json``, each run dir's checkpoints, the records of finished,
evaluated runs in ``<out>/records/<mode>/s<seed>/``, the kept checkpoints of runs not yet recorded in
``<out>/ckpt/<mode>/s<seed>/``, and what they say of one (mode, seed) (:func:`run_state`)."""

from __future__ import annotations

import csv
import json
from dataclasses import asdict
from pathlib import Path

from ..modes import MODES
from ..outputs import sha256
from ..runs import (
    BEST_CHECKPOINT,
    BEST_INFO,
    CHECKPOINT_RE,
    UsageError,
    atomic_write,
    load_checkpoint,
    read_best,
    weights_only,
)
from .common import (
    EVAL_DIR,
    EVAL_EXCLUDED,
    EVAL_LEGACY,
    EVAL_NON_PROTOCOL,
    KEPT,
    MANIFEST,
    RECORD_COLUMNS,
    RECORD_FILE,
    RECORDS,
    _now,
    _rel,
    _write_json,
)


# ---------------------------------------------------------------------------------------------------- manifest
class Manifest:
    """``<out>/sweep.json``: the sweep's settings, members, training chunks and evaluations (written atomically)."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.path = self.out / MANIFEST
        self.exists = self.path.is_file()
        if self.exists:
            try:
                self.data = json.loads(self.path.read_text())
            except (OSError, ValueError) as e:
                raise UsageError(f"{self.path} is not readable JSON ({e}); fix or remove it") from None
        else:
            self.data = {
                "version": 1,
                "created": _now(),
                "runs": None,
                "train_overrides": {},
                "eval_overrides": {},
                "members": [],
                "targets": {},
                "chunks": [],
                "evaluations": [],
            }

    @property
    def runs(self) -> Path | None:
        r = self.data.get("runs")
        return (self.out / r).resolve() if r else None

    def members(self) -> list[tuple[str, int]]:
        ms = {(str(m), int(s)) for m, s in self.data.get("members", [])}
        return sorted(ms, key=lambda x: (MODES.index(x[0]) if x[0] in MODES else 99, x[1]))

    def target(self, mode: str, seed: int) -> int | None:
        """The max_iterations last asked of (mode, seed)."""
        t = (self.data.get("targets") or {}).get(f"{mode}/s{seed}")
        return None if t is None else int(t)

    def add_members(self, plan: dict) -> None:
        ms = set(self.members()) | {(m, int(s)) for m, seeds in plan.items() for s in seeds}
        self.data["members"] = [list(x) for x in sorted(ms, key=lambda x: (MODES.index(x[0]), x[1]))]

    def save(self) -> None:
        self.out.mkdir(parents=True, exist_ok=True)
        self.data["updated"] = _now()
        _write_json(self.path, self.data)
        self.exists = True


# ---------------------------------------------------------------------------------------------------- run dirs, records
def run_dir_of(runs: Path, mode: str, seed: int) -> Path:
    return Path(runs) / mode / f"s{seed}"


def latest_iteration(run_dir: Path) -> int | None:
    """The iteration of the latest ``model_<it>.pt`` in ``run_dir`` (None: no checkpoint)."""
    d = Path(run_dir)
    if not d.is_dir():
        return None
    its = [int(m.group(1)) for f in d.iterdir() if (m := CHECKPOINT_RE.match(f.name))]
    return max(its) if its else None


def _run_config(rd: Path) -> dict:
    """A run dir's (or record's) config.yaml as a dict; {} when it has none."""
    import yaml

    path = rd / "config.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def record_dir_of(out: Path, mode: str, seed: int) -> Path:
    return Path(out) / RECORDS / mode / f"s{seed}"


def kept_dir_of(out: Path, mode: str, seed: int) -> Path:
    return Path(out) / KEPT / mode / f"s{seed}"


KEPT_FILES = ("config.yaml", "metrics.csv", BEST_CHECKPOINT, BEST_INFO)  # the best one with its optimizer state


def keep_checkpoint(out: Path, mode: str, seed: int, run_dir: Path) -> Path | None:
    """Copy a run's latest checkpoint (weights and optimizer: what resuming needs), its ``config.yaml``, its full
    ``metrics.csv`` and its best checkpoint so far (``model_best.pt`` and ``best.json``, where it has one) into
    ``<out>/ckpt/<mode>/s<seed>/``, the older kept checkpoint dropped; None when the run has no checkpoint. (The
    worlds' state beside the checkpoint, ``state_<it>.pt``, is not kept: a resume from the kept checkpoint starts
    every world on a new episode.)"""
    it = latest_iteration(run_dir)
    if it is None:
        return None
    dest = kept_dir_of(out, mode, seed)
    dest.mkdir(parents=True, exist_ok=True)
    name = f"model_{it}.pt"
    _copy_files(Path(run_dir), dest, KEPT_FILES + (() if latest_iteration(dest) == it else (name,)))
    for f in dest.iterdir():  # one checkpoint per kept run
        if CHECKPOINT_RE.match(f.name) and f.name != name:
            f.unlink()
    return dest / name


def restore_kept(out: Path, runs: Path, mode: str, seed: int) -> int | None:
    """Put a kept checkpoint (:func:`keep_checkpoint`) back into the run dir where the run dir has none or an older
    one; returns its iteration, None when nothing was restored."""
    kd = kept_dir_of(out, mode, seed)
    kept = latest_iteration(kd)
    rd = run_dir_of(runs, mode, seed)
    have = latest_iteration(rd)
    if kept is None or (have is not None and have >= kept):
        return None
    rd.mkdir(parents=True, exist_ok=True)
    _copy_files(kd, rd, (f"model_{kept}.pt", *KEPT_FILES))
    return kept


def _copy_files(src: Path, dest: Path, names) -> None:
    """Copy each of ``names`` that ``src`` holds into ``dest`` (atomically: no half-written file on a kill)."""
    for n in names:
        if (src / n).is_file():
            data = (src / n).read_bytes()
            atomic_write(dest / n, lambda tmp, data=data: tmp.write_bytes(data))


def read_record(record_dir: Path) -> dict | None:
    """A record's ``record.json`` (None: no complete record there)."""
    try:
        rec = json.loads((Path(record_dir) / RECORD_FILE).read_text())
        int(rec["iteration"])
        return rec
    except (OSError, ValueError, KeyError, TypeError):
        return None


def write_record(out: Path, mode: str, seed: int, run_dir: Path, iteration: int) -> Path:
    """Copy what the tables need of a finished, evaluated run into ``<out>/records/<mode>/s<seed>/``: its
    ``config.yaml``, the curve columns of its ``metrics.csv`` (up to ``iteration``), ``sweep_eval/eval.json`` and
    ``options.json``, the final policy's weights (``model_<iteration>.pt`` without the optimizer state, ~0.5 MB:
    what re-evaluating it needs), the best checkpoint's weights and ``best.json`` where the run kept one
    (``model_best.pt``: the highest mean training reward, ``save_best_after``), then ``record.json`` (written last:
    a record without it is incomplete and ignored). Its ``weights`` names that file, its sha256 and the sha256 of
    the checkpoint it was cut from (the one the evaluation ran and its ``eval.json`` lists): the same weights in two
    files; its ``best``, where there is one, what ``best.json`` says with the file and its sha256."""
    rec = record_dir_of(out, mode, seed)
    run_dir = Path(run_dir)
    names = ("config.yaml", f"{EVAL_DIR}/eval.json", f"{EVAL_DIR}/options.json")
    final = f"model_{int(iteration)}.pt"
    old = read_record(rec)
    if (
        old is not None
        and int(old["iteration"]) == int(iteration)
        and ((rec / final).is_file() or not (run_dir / final).is_file())
        and all(
            (rec / n).is_file() and (rec / n).read_bytes() == (run_dir / n).read_bytes()
            for n in names
            if (run_dir / n).is_file()
        )
    ):
        _drop_kept(out, mode, seed, rec / final)
        return rec  # up to date (a re-aggregation does not rewrite it)
    (rec / EVAL_DIR).mkdir(parents=True, exist_ok=True)
    kept = old.get("weights") if old is not None and int(old["iteration"]) == int(iteration) else None
    if (run_dir / final).is_file():
        import torch

        weights = weights_only(load_checkpoint(run_dir / final))
        atomic_write(rec / final, lambda tmp: torch.save(weights, tmp))
        kept = {"file": final, "sha256": sha256(rec / final), "of_checkpoint_sha256": sha256(run_dir / final)}
        for f in rec.iterdir():  # one final policy per record
            if CHECKPOINT_RE.match(f.name) and f.name != final:
                f.unlink()
    best = _record_best(run_dir, rec)
    with open(run_dir / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        cols = [c for c in RECORD_COLUMNS if c in (reader.fieldnames or [])]
        rows = [
            [r[c] for c in cols]
            for r in reader
            if r.get("iteration", "").isdigit() and int(r["iteration"]) <= iteration
        ]

    def metrics(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            w.writerows(rows)

    atomic_write(rec / "metrics.csv", metrics)
    _copy_files(run_dir, rec, names)
    steps = next(
        (
            int(float(r[cols.index("env_steps")]))
            for r in rows
            if "env_steps" in cols and int(r[cols.index("iteration")]) == iteration
        ),
        None,
    )
    _write_json(
        rec / RECORD_FILE,
        {
            "mode": mode,
            "seed": seed,
            "iteration": int(iteration),
            "env_steps": steps,
            "source": "run dir",
            "run_dir": _rel(run_dir, out),
            **({"weights": kept} if kept is not None and (rec / final).is_file() else {}),
            **({"best": best} if best is not None else {}),
            "created": _now(),
        },
    )
    _drop_kept(out, mode, seed, rec / final)
    return rec


def _record_best(run_dir: Path, rec: Path) -> dict | None:
    """The run's ``model_best.pt`` (weights only) and ``best.json`` into the record; what ``best.json`` says plus
    the weights' file and sha256, or None (and neither file in the record) where the run has no best checkpoint."""
    import torch

    info = read_best(run_dir)
    if info is None or not (run_dir / BEST_CHECKPOINT).is_file():
        for n in (BEST_CHECKPOINT, BEST_INFO):
            (rec / n).unlink(missing_ok=True)
        return None
    weights = weights_only(load_checkpoint(run_dir / BEST_CHECKPOINT))
    atomic_write(rec / BEST_CHECKPOINT, lambda tmp: torch.save(weights, tmp))
    _copy_files(run_dir, rec, (BEST_INFO,))
    return {**info, "file": BEST_CHECKPOINT, "sha256": sha256(rec / BEST_CHECKPOINT)}


def _drop_kept(out: Path, mode: str, seed: int, recorded_weights: Path) -> None:
    """Once a record holds the final weights, the run's kept checkpoint has served: removed."""
    import shutil

    kd = kept_dir_of(out, mode, seed)
    if recorded_weights.is_file() and kd.is_dir():
        shutil.rmtree(kd)
        for parent in (kd.parent, kd.parent.parent):  # <out>/ckpt/<mode>, <out>/ckpt: removed once empty
            if parent.is_dir() and not any(parent.iterdir()):
                parent.rmdir()


def run_state(runs: Path, mode: str, seed: int, target: int, opts=None, out: Path | None = None) -> dict:
    """What is on disk for one (mode, seed): latest checkpoint, finished, evaluated (for the eval options). A run
    dir without a checkpoint falls back on the sweep's record in ``<out>/records`` (``record_only``): a finished,
    evaluated run whose run dir was lost counts as what its record says; without a record, on the checkpoint kept in
    ``<out>/ckpt`` (``kept_only``: :func:`keep_checkpoint`). A run dir whose ``sweep_eval/`` is gone keeps its
    record's evaluation of the same iteration (``eval_dir``)."""
    rd = run_dir_of(runs, mode, seed)
    it = latest_iteration(rd)
    src, rec, kept = rd, None, None
    rec_dir = None if out is None else record_dir_of(out, mode, seed)
    if it is None and rec_dir is not None:
        rec = read_record(rec_dir)
        if rec is not None:
            src, it = rec_dir, int(rec["iteration"])
        elif (kept := latest_iteration(kd := kept_dir_of(out, mode, seed))) is not None:
            src, it = kd, kept
    st = {
        "mode": mode,
        "seed": seed,
        "run_dir": rd,
        "source": src,
        "record_only": rec is not None,
        # neither run dir nor record: the checkpoint the sweep folder keeps (a run command restores it first)
        "kept_only": kept is not None,
        # the checkpoint an evaluation reads: the run's latest, or the final weights a record keeps
        "checkpoint": None if it is None else src / f"model_{it}.pt",
        "target": target,
        "iteration": it,
        "iterations": 0 if it is None else it + 1,
        "finished": it is not None and it + 1 >= target,
        "evaluated": False,
        "eval_iteration": None,
    }
    ev = src / EVAL_DIR
    if not (ev / "eval.json").is_file() and src == rd and it is not None and rec_dir is not None:
        r = read_record(rec_dir)
        if r is not None and int(r["iteration"]) == it:  # the run dir lost its evaluation; its record keeps it
            ev = rec_dir / EVAL_DIR
    st["eval_dir"] = ev  # where the evaluation that counts lies (eval.json, options.json)
    ej = ev / "eval.json"
    if ej.is_file():
        try:
            e = json.loads(ej.read_text())
            st["eval_iteration"] = e.get("iteration")
            same_opts = True
            if opts is not None:
                oj = ev / "options.json"
                saved = json.loads(oj.read_text()) if oj.is_file() else None
                want = {k: v for k, v in asdict(opts).items() if k not in EVAL_NON_PROTOCOL + EVAL_EXCLUDED}
                same_opts = saved is not None and {k: saved.get(k, EVAL_LEGACY.get(k)) for k in want} == want
                if rec is not None and saved is not None and not same_opts and not st["checkpoint"].is_file():
                    # a record cannot be re-evaluated: it counts with the protocols it ran, if nothing else differs
                    same_opts = all(saved.get(k) == v for k, v in want.items() if k in saved or k not in EVAL_LEGACY)
            st["evaluated"] = it is not None and e.get("iteration") == it and same_opts
        except (OSError, ValueError):
            pass
    return st
