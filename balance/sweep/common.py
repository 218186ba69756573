"""The sweep's file names, defaults and keys, the paper's numbers it is compared with, and the small file and path
helpers every part of :mod:`balance.sweep` uses."""

from __future__ import annotations

import datetime
import json
import os
from pathlib import Path

from ..config import SweepConfig
from ..runs import atomic_write

MANIFEST = "sweep.json"
EVAL_DIR = "sweep_eval"  # per run dir: eval.json, table_vi.md (play.py's) and options.json (the PlayConfig)
#: ``<out>/records/<mode>/s<seed>``: what the tables need of each finished, evaluated run (config, curve, evaluation),
#: kept with the results so that they survive the loss of the (ignored, machine-local) runs folder
RECORDS = "records"
#: ``<out>/ckpt/<mode>/s<seed>``: each run's latest checkpoint (weights and optimizer), config and full curve, kept
#: in the sweep folder after every training chunk until its record holds the final weights, so that a sweep folder
#: alone (committed, copied) continues an unfinished run where the runs folder is gone
KEPT = "ckpt"
RECORD_FILE = "record.json"
RECORD_COLUMNS = ("iteration", "env_steps", "wall_time_s", "mean_reward", "mean_episode_length")
#: the defaults of out= and threshold=, and a new sweep's runs folder and seeds (balance.config.SweepConfig)
DEFAULT_OUT = SweepConfig.out
DEFAULT_RUNS = SweepConfig.DEFAULT_RUNS
DEFAULT_SEEDS = list(SweepConfig.DEFAULT_SEEDS)
THRESHOLD = SweepConfig.threshold
DEFAULT_REWARD = "reference"
#: train.py keys a rerun may change without changing the sweep's training protocol
FREE_KEYS = ("max_iterations", "device", "console", "save_interval", "save_best_after")
#: config keys that are not part of the protocol (per-seed, per-machine, derived or bookkeeping)
NON_PROTOCOL = {
    "seed",
    "seeds",
    "run_dir",
    "resume",
    "device",
    "console",
    "max_iterations",
    "num_mini_batches",
    "world_size",
    "save_interval",
    "stop_after_s",
    "keep_checkpoints",
    "save_best_after",
}
EVAL_EXCLUDED = ("mode", "out_dir")  # set by the sweep
EVAL_NON_PROTOCOL = ("device",)  # evaluating on another device does not make an evaluation stale
#: Table VI's tolerance columns beside "ours" (eval.json "tolerances" labels, balance.evaluation): the reference
#: code's test at its two possible push lengths; (summary key, label)
REFERENCE_TOLERANCES = (("tolerance_reference", "reference 1/120 s"), ("tolerance_reference_60", "reference 1/60 s"))
#: evaluation options an older evaluation's options.json lacks, with the value it ran with (one disturbance test,
#: ours); a record-only run (no checkpoint to re-evaluate) counts as evaluated with the protocols it has
EVAL_LEGACY = {"push_protocol": "ours", "push_duration_s": 1 / 120, "compare_protocols": False}

# ---------------------------------------------------------------------------------------------------- the paper
#: Table VI of the paper: (mean, std) over 5 seeds of reward, steps alive, disturbance tolerance [N]
PAPER_TABLE_VI = {
    "FA": ((765, 62), (852, 66), (90, 11)),
    "FL": ((470, 101), (612, 133), (37, 4)),
    "PA": ((866, 11), (954, 14), (94, 6)),
    "PL": ((533, 203), (665, 255), (37, 9)),
    "PLS-R": ((922, 14), (974, 13), (104, 3)),
    "PLS-RP": ((900, 16), (967, 16), (105, 10)),
}
#: env steps at which the paper's seed-averaged curves cross the 800 line (§III-B text; the others are not stated)
PAPER_CROSSINGS = {"PLS-R": 140e6, "PLS-RP": 210e6}
PAPER_SEEDS = 5
PAPER_STEPS = 300e6
PAPER_EPISODES = 2048


# ---------------------------------------------------------------------------------------------------- small helpers
def _rel(path: Path, base: Path) -> str:
    return os.path.relpath(Path(path).resolve(), Path(base).resolve())


def _now() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")


def _write_json(path: Path, data) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(data, indent=2) + "\n"))


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def _shown(path: Path) -> str:
    """A path relative to the working directory when it lies below it, else absolute."""
    p, cwd = Path(path).resolve(), Path.cwd().resolve()
    return str(p.relative_to(cwd)) if p.is_relative_to(cwd) else str(p)
