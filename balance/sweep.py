"""Seed sweeps: train control modes x seeds, evaluate every final policy, aggregate Fig. 5, the 800-reward
threshold crossings and Table VI beside the paper's numbers.

::

    python -m balance.sweep modes=[PLS-R,PLS-RP] seeds=[1,2,3,4,5] max_iterations=763 out=results/repro runs=runs/sweep
    python -m balance.sweep out=results/repro max_iterations=2250     # later: extend the same sweep to ~295 M steps
    python -m balance.sweep status out=results/repro                   # what is trained / evaluated
    python -m balance.sweep aggregate out=results/repro                # only (re)write the figure, tables and README

Commands: ``run`` (the default), ``aggregate``, ``status``. Options (``key=value``, train.py's syntax):

* ``modes=[...]`` (default: the sweep's recorded modes, else all six), ``seeds=[...]`` (default: each mode's
  recorded seeds, else ``[1,2,3,4,5]``, the paper's count), ``out=`` (default ``results/repro``), ``runs=``
  (default ``runs/sweep``; run dirs are ``<runs>/<mode>/s<seed>``), ``evaluate=false`` (train only),
  ``threshold=`` (default 800), ``stop_after_s=N`` (this command's time budget: after N s the batch in training
  stops with a checkpoint per seed and nothing new starts but the command's first batch; an evaluation under way
  finishes; rerun to continue);
* ``eval.<key>=``: play.py's options for the evaluation of each final policy (``eval.episodes=``,
  ``eval.tolerance_episodes=``, ``eval.num_envs=``, ``eval.push_dir=``, ...; defaults: play.py's, 2048 + 2048);
* every other ``key=value`` is a train.py override (``num_envs=``, ``max_iterations=``, ``num_steps_per_env=``,
  ``device=``, ``board_attach=``, ...). ``reward=reference`` is the default here: the reward the reference code
  computed, the one behind the paper's Table VI and Fig. 5. ``mode``, ``seed``, ``run_dir`` and ``resume`` are
  the sweep's own business.

State: ``<out>/sweep.json`` (the manifest) records the runs folder, the sweep's train and eval settings, the
(mode, seed) members, every training chunk (iterations, device, card, wall time, git commit) and every evaluation.
The files stay the truth about progress: a (mode, seed) is *finished* when its run dir holds
``model_<max_iterations - 1>.pt`` (or later), *evaluated* when ``<run dir>/sweep_eval/eval.json`` belongs to its
latest checkpoint and to the current eval settings. Each finished, evaluated run is also copied (config, the
curve columns of metrics.csv, the evaluation) to ``<out>/records/<mode>/s<seed>/``, kept with the results: a run
whose run dir is gone (the runs folder is machine-local) counts as its record says, finished and evaluated, and
is neither trained nor evaluated again (training it on or re-evaluating it needs its run dir back, and is refused
in one line). Rerunning a command therefore skips finished runs, resumes
unfinished ones from their latest checkpoint, and a larger ``max_iterations`` continues finished ones. Fresh
seeds of a mode train in one seed-batched simulation (:func:`balance.batched.run_batched`); seeds that stand at
the same checkpoint resume together (:func:`balance.batched.resume_batched`). A rerun reuses the recorded
settings for every option it leaves out (without ``max_iterations=`` each run keeps its recorded target; a run
already longer than asked is kept as it is); an option that would change the recorded training protocol
(anything but ``max_iterations``, ``device``, ``console``, ``save_interval``) is refused once runs exist. Run one
sweep command at a time per ``out``/``runs`` (there is no lock). Ctrl-C exits 130; rerun to continue.

Outputs in ``out``: ``fig5.png`` (seed-averaged reward vs env steps, ±1 std, one line per mode, the 800 line),
``fig5_curves.csv``, ``curves_per_seed.csv``, ``thresholds.md``/``.csv``, ``table_vi.md``/``.csv``, ``per_seed.csv``,
``summary.json`` and ``README.md`` (protocol actually run, side by side with the paper, and what was not run). Bad
input: one ``error: ...`` line, exit 2.
"""

from __future__ import annotations

import csv
import datetime
import gc
import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np

from .modes import MODES
from .runs import CHECKPOINT_RE, REPO_ROOT, UsageError, atomic_write

USAGE = ("usage: python -m balance.sweep [run|aggregate|status] [modes=[PLS-R,PLS-RP]] [seeds=[1,2,3,4,5]] "
         "[max_iterations=N] [num_envs=N] [out=results/repro] [runs=runs/sweep] [eval.episodes=N] [key=value ...]")
COMMANDS = ("run", "aggregate", "status")
MANIFEST = "sweep.json"
EVAL_DIR = "sweep_eval"  # per run dir: eval.json, table_vi.md (play.py's) and options.json (the PlayConfig)
#: ``<out>/records/<mode>/s<seed>``: what the tables need of each finished, evaluated run (config, curve, evaluation),
#: kept with the results so that they survive the loss of the (ignored, machine-local) runs folder
RECORDS = "records"
RECORD_FILE = "record.json"
RECORD_COLUMNS = ("iteration", "env_steps", "wall_time_s", "mean_reward", "mean_episode_length")
DEFAULT_OUT = "results/repro"
DEFAULT_RUNS = "runs/sweep"
DEFAULT_SEEDS = [1, 2, 3, 4, 5]
DEFAULT_REWARD = "reference"
THRESHOLD = 800.0
SWEEP_KEYS = ("modes", "seeds", "out", "runs", "evaluate", "threshold", "stop_after_s")
RESERVED_KEYS = {"mode": "modes=[...]", "seed": "seeds=[...]", "run_dir": "runs=<folder>",
                 "resume": "rerunning the sweep command"}
#: train.py keys a rerun may change without changing the sweep's training protocol
FREE_KEYS = ("max_iterations", "device", "console", "save_interval")
#: config keys that are not part of the protocol (per-seed, per-machine, derived or bookkeeping)
NON_PROTOCOL = {"seed", "seeds", "run_dir", "resume", "device", "console", "max_iterations", "num_mini_batches",
                "world_size", "save_interval", "stop_after_s"}
EVAL_EXCLUDED = ("mode", "out_dir")  # set by the sweep
EVAL_NON_PROTOCOL = ("device",)  # evaluating on another device does not make an evaluation stale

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


# ---------------------------------------------------------------------------------------------------- arguments
@dataclass
class Args:
    command: str = "run"
    modes: list | None = None
    seeds: list | None = None
    out: Path = Path(DEFAULT_OUT)
    runs: Path | None = None
    evaluate: bool = True
    threshold: float = THRESHOLD
    stop_after_s: float | None = None  # this command's time budget [s] (not part of the sweep's settings)
    train: dict = field(default_factory=dict)  # train.py key -> "key=value"
    eval: dict = field(default_factory=dict)  # PlayConfig key -> "key=value"


def _eval_keys() -> list[str]:
    from .player import PlayConfig

    return [f.name for f in fields(PlayConfig) if f.name not in EVAL_EXCLUDED]


def parse_args(argv: list[str]) -> Args:
    """Command and options; every mistake is a :class:`UsageError` with one line."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    args = Args()
    argv = list(argv)
    if argv and "=" not in argv[0]:
        if argv[0] not in COMMANDS:
            raise UsageError(f"unknown command {argv[0]!r}; commands: {', '.join(COMMANDS)} (default run); {USAGE}")
        args.command = argv.pop(0)
    parser = OverridesParser.create()
    seen = set()
    for a in argv:
        if "=" not in a or a.startswith(("-", "+", "~")):
            raise UsageError(f"unknown argument {a!r}: options are key=value; {USAGE}")
        key, raw = a.split("=", 1)
        if key in seen:
            raise UsageError(f"{key}= is given twice")
        seen.add(key)
        if key in RESERVED_KEYS:
            raise UsageError(f"{key}= is set by the sweep; use {RESERVED_KEYS[key]}")
        if key.startswith("hydra.") or key == "hydra":
            raise UsageError(f"{key}= is not a sweep option")
        if key in ("out", "runs"):
            if not raw:
                raise UsageError(f"{key}= needs a folder")
            setattr(args, key, Path(raw).expanduser())
            continue
        if key.startswith("eval."):
            sub = key[len("eval."):]
            allowed = _eval_keys()
            if sub not in allowed:
                raise UsageError(f"unknown evaluation option {key!r}; allowed: "
                                 + ", ".join(f"eval.{k}" for k in allowed))
            args.eval[sub] = f"{sub}={raw}"
            continue
        if key not in SWEEP_KEYS:
            args.train[key] = a  # checked when composed with configs/ (unknown keys fail there)
            continue
        try:
            value = parser.parse_overrides([a])[0].value()
        except Exception as e:  # hydra's grammar errors
            raise UsageError(f"{a!r} cannot be parsed: {str(e).splitlines()[0]}") from None
        if key == "modes":
            value = [value] if isinstance(value, str) else value
            if not isinstance(value, list) or not value or not all(isinstance(m, str) for m in value):
                raise UsageError(f"modes={raw} is not allowed; it must be a mode or a list, e.g. modes=[PLS-R,PLS-RP]")
            for m in value:
                if m not in MODES:
                    raise UsageError(f"mode {m!r} is not allowed; allowed: {', '.join(MODES)}")
            if len(set(value)) != len(value):
                raise UsageError(f"modes={raw} is not allowed; the modes must differ")
            args.modes = [m for m in MODES if m in value]
        elif key == "seeds":
            value = [value] if isinstance(value, int) and not isinstance(value, bool) else value
            from .batched import _seed_list

            args.seeds = _seed_list(value)
        elif key == "evaluate":
            if not isinstance(value, bool):
                raise UsageError(f"evaluate={raw} is not allowed; allowed: true, false")
            args.evaluate = value
        elif key == "stop_after_s":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not value > 0 \
                    or not math.isfinite(value):
                raise UsageError(f"stop_after_s={raw} is not allowed; it must be a number of seconds > 0")
            args.stop_after_s = float(value)
        elif key == "threshold":
            if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
                raise UsageError(f"threshold={raw} is not allowed; it must be a number")
            args.threshold = float(value)
    if args.command != "run":
        extra = [k for k in seen if k not in ("out", "runs", "threshold")]
        if extra:
            raise UsageError(f"{args.command} takes only out=, runs= and threshold=, not {', '.join(sorted(extra))}=")
    return args


# ---------------------------------------------------------------------------------------------------- small helpers
def _rel(path: Path, base: Path) -> str:
    return os.path.relpath(Path(path).resolve(), Path(base).resolve())


def _now() -> str:
    return datetime.datetime.now().isoformat(timespec="seconds")


def _write_json(path: Path, data) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(json.dumps(data, indent=2) + "\n"))


def _write_text(path: Path, text: str) -> None:
    atomic_write(path, lambda tmp: tmp.write_text(text))


def run_dir_of(runs: Path, mode: str, seed: int) -> Path:
    return Path(runs) / mode / f"s{seed}"


def latest_iteration(run_dir: Path) -> int | None:
    """The iteration of the latest ``model_<it>.pt`` in ``run_dir`` (None: no checkpoint)."""
    d = Path(run_dir)
    if not d.is_dir():
        return None
    its = [int(m.group(1)) for f in d.iterdir() if (m := CHECKPOINT_RE.match(f.name))]
    return max(its) if its else None


def git_version(exclude: Path | None = None, root: Path = REPO_ROOT) -> dict:
    """The code's commit and whether tracked files differ from it. ``exclude`` (the sweep's ``out`` folder, which
    the sweep itself rewrites before each chunk) does not count as a change to the code."""
    def git(*a):
        try:
            return subprocess.run(["git", "-C", str(root), *a], capture_output=True, text=True,
                                  timeout=20).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "--short=12", "HEAD")
    paths = []
    if exclude is not None:
        try:
            rel = Path(exclude).resolve().relative_to(Path(root).resolve())
            paths = ["--", ".", f":(exclude){rel.as_posix()}"]
        except ValueError:  # outside the repository: it cannot make it dirty
            pass
    return {"commit": commit or None, "dirty": bool(git("status", "--porcelain", "--untracked-files=no", *paths))}


def card_name(device: str) -> str:
    """The accelerator's name (``torch.cuda.get_device_name``) or the CPU model."""
    if str(device).startswith("cuda"):
        import torch

        return torch.cuda.get_device_name(torch.device(device))
    model = platform.processor() or platform.machine()
    try:
        for ln in Path("/proc/cpuinfo").read_text().splitlines():
            if ln.startswith("model name"):
                model = ln.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"CPU ({model}, {os.cpu_count()} threads)"


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def protocol(config: dict) -> dict:
    """The flattened training config without per-seed, per-machine and bookkeeping keys."""
    return {k: v for k, v in _flat(config).items() if k.split(".")[0] not in NON_PROTOCOL}


def protocol_diff(a: dict, b: dict) -> list[tuple[str, object, object]]:
    """Keys (present in both) in which two protocols differ."""
    pa, pb = protocol(a), protocol(b)
    return [(k, pa[k], pb[k]) for k in sorted(set(pa) & set(pb)) if pa[k] != pb[k]]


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
            self.data = {"version": 1, "created": _now(), "runs": None, "train_overrides": {}, "eval_overrides": {},
                         "members": [], "targets": {}, "chunks": [], "evaluations": []}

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


# ---------------------------------------------------------------------------------------------------- the plan
@dataclass
class Settings:
    out: Path
    runs: Path
    modes: list
    plan: dict  # mode -> the seeds this command trains and evaluates
    max_iterations: int | None  # the command's max_iterations= (None: each member's recorded target)
    targets: dict  # (mode, seed) -> max_iterations for this command's members
    train_overrides: dict  # key -> "key=value" (protocol + free keys but device)
    device: str | None  # the command's device= (None: auto)
    eval_overrides: dict
    evaluate: bool
    threshold: float
    configs: dict  # mode -> composed config (dict) of a fresh run of that mode


def _compose(overrides: list[str], mode: str) -> dict:
    from omegaconf import OmegaConf

    from . import training

    cfg = training.compose(list(overrides) + [f"mode={mode}"])
    c = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))
    training._validate(c)
    return OmegaConf.to_container(c, resolve=True)


def _check_keys(keys) -> None:
    """Every train.py key must exist in the composed default config (a clearer line than Hydra's)."""
    from omegaconf import OmegaConf

    from . import train_config, training

    base = training.compose([])
    for k in keys:
        if k in train_config.GROUPS or OmegaConf.select(base, k, default="__missing__") != "__missing__":
            continue
        raise UsageError(f"unknown option {k!r}: neither a sweep option ({', '.join(SWEEP_KEYS)}, eval.<key>) nor a "
                         "train.py config key (python train.py --cfg job lists them)")


def _check_env_config(config: dict) -> None:
    from omegaconf import OmegaConf

    from . import training
    from .env import EnvConfig

    try:
        EnvConfig.from_dict({"mode": config["mode"], "num_envs": int(config["num_envs"]),
                             **training.env_overrides(OmegaConf.create(config))})
    except (ValueError, TypeError) as e:
        raise UsageError(str(e).splitlines()[0]) from None


def eval_options(eval_overrides: dict, device: str | None = None):
    """The :class:`balance.player.PlayConfig` of the sweep's evaluations (play.py's own checks)."""
    from . import player

    items = list(eval_overrides.values())
    if device is not None and "device" not in eval_overrides:
        items.append(f"device={device}")
    try:
        return player.parse_args(["<checkpoint>"] + items)[1]
    except UsageError as e:
        raise UsageError(f"eval.{e}") from None


def resolve_settings(args: Args, man: Manifest) -> Settings:
    """The command's options merged with the manifest's recorded ones, checked against the runs on disk."""
    d = man.data
    runs = args.runs.resolve() if args.runs else (man.runs or Path(DEFAULT_RUNS).resolve())
    if args.runs and man.runs and args.runs.resolve() != man.runs:
        raise UsageError(f"runs={args.runs} differs from this sweep's runs folder {man.runs} ({man.path}); "
                         "leave runs= out or use another out=")
    recorded = dict(d.get("train_overrides") or {})
    given = {k: v for k, v in args.train.items() if k != "device"}
    merged = dict(recorded)
    merged.update(given)
    if "reward" not in merged:
        merged["reward"] = f"reward={DEFAULT_REWARD}"
    max_it = merged.pop("max_iterations", None)
    members = man.members()
    modes = args.modes or [m for m in MODES if m in {x for x, _ in members}] or list(MODES)
    all_seeds = sorted({s for _, s in members}) or list(DEFAULT_SEEDS)
    # seeds= given: those for every mode; else each mode's recorded seeds (a new mode: all the sweep's seeds)
    plan = {m: list(args.seeds) if args.seeds else (sorted(s for x, s in members if x == m) or all_seeds)
            for m in modes}
    device = args.train["device"].split("=", 1)[1] if "device" in args.train else None
    _check_keys(list(args.train))
    over = list(merged.values()) + ([max_it] if max_it else [])
    configs = {m: _compose(over + ([f"device={device}"] if device else []), m) for m in modes}
    for c in configs.values():
        _check_env_config(c)
    max_iterations = int(next(iter(configs.values()))["max_iterations"]) if max_it else None
    default_it = int(next(iter(configs.values()))["max_iterations"])  # configs/' value when max_it is not given
    targets = {(m, s): max_iterations if max_iterations is not None else (man.target(m, s) or default_it)
               for m in modes for s in plan[m]}
    # a rerun must not change the protocol of runs that exist
    out = args.out.resolve()
    trained = [(m, s) for m, s in man.members() if run_state(runs, m, s, 0, out=out)["iteration"] is not None]
    if trained and recorded:
        for m in {m for m, _ in trained} & set(configs):
            old = _compose(list(recorded.values()), m)
            diff = protocol_diff(old, configs[m])
            if diff:
                k, a, b = diff[0]
                raise UsageError(f"{k}={b} differs from this sweep's {k}={a} ({man.path}); keep the sweep's settings "
                                 "(leave the option out) or start another sweep with a new out= and runs=")
    ev = dict(d.get("eval_overrides") or {})
    ev.update(args.eval)
    opts = eval_options(ev, device)  # check now, before any training
    for m in modes:
        for s in plan[m]:
            x = run_state(runs, m, s, targets[(m, s)], opts, out=out)
            rd = x["source"]
            # runs on disk (with or without a manifest) must have been trained with this protocol
            if x["iteration"] is not None and (rd / "config.yaml").is_file():
                diff = protocol_diff(_run_config(rd), configs[m])
                if diff:
                    k, a, b = diff[0]
                    raise UsageError(f"{rd} was trained with {k}={a}, this sweep asks for {k}={b}; use the run's "
                                     "settings or another runs= folder")
            if not x["record_only"]:
                continue
            # a run known only from its record cannot train on or be evaluated again
            what = (f"{m} s{s}: {x['run_dir']} holds no checkpoint, only this sweep's record of its {x['iterations']} "
                    f"iterations ({_shown(rd)})")
            if not x["finished"]:
                raise UsageError(f"{what}, so it cannot train on to {x['target']}; bring the run dir back, or delete "
                                 "the record to train it again from 0")
            if args.evaluate and not x["evaluated"]:
                raise UsageError(f"{what}, evaluated with other eval settings than this command's; keep the sweep's "
                                 "eval settings, bring the run dir back, or delete the record to train it again")
    return Settings(out=out, runs=runs, modes=modes, plan=plan, max_iterations=max_iterations,
                    targets=targets,
                    train_overrides=merged, device=device, eval_overrides=ev, evaluate=args.evaluate,
                    threshold=args.threshold, configs=configs)


def record_dir_of(out: Path, mode: str, seed: int) -> Path:
    return Path(out) / RECORDS / mode / f"s{seed}"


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
    ``options.json``, then ``record.json`` (written last: a record without it is incomplete and ignored)."""
    rec = record_dir_of(out, mode, seed)
    run_dir = Path(run_dir)
    names = ("config.yaml", f"{EVAL_DIR}/eval.json", f"{EVAL_DIR}/options.json")
    old = read_record(rec)
    if old is not None and int(old["iteration"]) == int(iteration) and all(
            (rec / n).is_file() and (rec / n).read_bytes() == (run_dir / n).read_bytes()
            for n in names if (run_dir / n).is_file()):
        return rec  # up to date (a re-aggregation does not rewrite it)
    (rec / EVAL_DIR).mkdir(parents=True, exist_ok=True)
    with open(run_dir / "metrics.csv", newline="") as f:
        reader = csv.DictReader(f)
        cols = [c for c in RECORD_COLUMNS if c in (reader.fieldnames or [])]
        rows = [[r[c] for c in cols] for r in reader if r.get("iteration", "").isdigit()
                and int(r["iteration"]) <= iteration]

    def metrics(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            w.writerows(rows)

    atomic_write(rec / "metrics.csv", metrics)
    for name in names:
        if (run_dir / name).is_file():
            data = (run_dir / name).read_bytes()
            atomic_write(rec / name, lambda tmp: tmp.write_bytes(data))
    steps = next((int(float(r[cols.index("env_steps")])) for r in rows
                  if "env_steps" in cols and int(r[cols.index("iteration")]) == iteration), None)
    _write_json(rec / RECORD_FILE, {"mode": mode, "seed": seed, "iteration": int(iteration), "env_steps": steps,
                                    "source": "run dir", "run_dir": _rel(run_dir, out), "created": _now()})
    return rec


def run_state(runs: Path, mode: str, seed: int, target: int, opts=None, out: Path | None = None) -> dict:
    """What is on disk for one (mode, seed): latest checkpoint, finished, evaluated (for the eval options). A run
    dir without a checkpoint falls back on the sweep's record in ``<out>/records`` (``record_only``): a finished,
    evaluated run whose run dir was lost counts as what its record says."""
    rd = run_dir_of(runs, mode, seed)
    it = latest_iteration(rd)
    src, rec = rd, None
    if it is None and out is not None:
        rec = read_record(record_dir_of(out, mode, seed))
        if rec is not None:
            src, it = record_dir_of(out, mode, seed), int(rec["iteration"])
    st = {"mode": mode, "seed": seed, "run_dir": rd, "source": src, "record_only": rec is not None, "target": target,
          "iteration": it, "iterations": 0 if it is None else it + 1,
          "finished": it is not None and it + 1 >= target, "evaluated": False, "eval_iteration": None}
    ej = src / EVAL_DIR / "eval.json"
    if ej.is_file():
        try:
            e = json.loads(ej.read_text())
            st["eval_iteration"] = e.get("iteration")
            same_opts = True
            if opts is not None:
                oj = src / EVAL_DIR / "options.json"
                saved = json.loads(oj.read_text()) if oj.is_file() else None
                want = {k: v for k, v in asdict(opts).items() if k not in EVAL_NON_PROTOCOL + EVAL_EXCLUDED}
                same_opts = saved is not None and {k: saved.get(k) for k in want} == want
            st["evaluated"] = it is not None and e.get("iteration") == it and same_opts
        except (OSError, ValueError):
            pass
    return st


def _describe(st: dict, evaluate: bool) -> str:
    if st["iteration"] is None:
        return f"new (target {st['target']} it)"
    if st["record_only"]:
        s = f"trained ({st['iterations']} it)" + (", evaluated" if st["evaluated"] or not evaluate else "")
        return s + " (its record only: no checkpoint)"
    if not st["finished"]:
        return f"at model_{st['iteration']}.pt of {st['target']} it, to resume"
    s = f"trained ({st['iterations']} it)"
    if evaluate:
        s += ", evaluated" if st["evaluated"] else ", to evaluate"
    return s


# ---------------------------------------------------------------------------------------------------- running
def _clear_stale(run_dir: Path) -> None:
    """A run dir without any checkpoint (interrupted before its first save) starts over: drop its files."""
    import shutil

    if run_dir.is_dir() and latest_iteration(run_dir) is None:
        shutil.rmtree(run_dir)


def _release(device: str) -> None:
    gc.collect()
    if str(device).startswith("cuda"):
        import torch

        torch.cuda.empty_cache()


class Budget:
    """A command's time budget (``stop_after_s``): a batch under way stops at ``stop_at`` (a ``time.time()``) with
    a checkpoint per seed, and no new batch starts after it, except the command's first (so that every command
    makes progress)."""

    def __init__(self, seconds: float | None, t0: float):
        self.stop_at = None if seconds is None else t0 + seconds
        self.started = False

    def expired(self) -> bool:
        return self.stop_at is not None and time.time() >= self.stop_at

    def may_start(self) -> bool:
        return not self.started or not self.expired()


def train_mode(st: Settings, man: Manifest, mode: str, device: str, card: str, budget: Budget | None = None) -> bool:
    """Bring every seed of ``mode`` to its target iterations: fresh seeds in one batch, resumed seeds in batches
    of one starting iteration, within ``budget``. Returns whether every seed reached its target."""
    budget = budget or Budget(None, 0.0)
    from . import batched, training

    groups: dict[tuple[int, int], list[int]] = {}
    for s in st.plan[mode]:
        target = st.targets[(mode, s)]
        state = run_state(st.runs, mode, s, target, out=st.out)
        if state["finished"]:
            continue
        if state["iteration"] is None:
            _clear_stale(state["run_dir"])
        groups.setdefault((state["iterations"], target), []).append(s)
    free = [v for k, v in st.train_overrides.items() if k in FREE_KEYS]
    for (start, target), seeds in sorted(groups.items()):
        if not budget.may_start():
            return False
        budget.started = True
        chunk = {"mode": mode, "seeds": seeds, "from_iteration": start, "to_iteration": target - 1,
                 "kind": "fresh" if start == 0 else "resume", "device": device, "card": card,
                 "num_envs_per_seed": int(st.configs[mode]["num_envs"]), "started": _now(), "finished": False,
                 "git": git_version(exclude=st.out)}
        man.data["chunks"].append(chunk)
        man.save()
        t0 = time.time()
        try:
            if start == 0:
                over = (list(st.train_overrides.values()) + [f"max_iterations={target}", f"device={device}",
                        f"mode={mode}", f"seeds=[{','.join(map(str, seeds))}]", f"run_dir={st.runs / mode}"])
                batched.run_batched(training.compose(over), over, stop_at=budget.stop_at)
            else:
                over = free + [f"max_iterations={target}", f"device={device}"]
                batched.resume_batched([run_dir_of(st.runs, mode, s) for s in seeds], over, stop_at=budget.stop_at)
        finally:
            chunk["wall_time_s"] = round(time.time() - t0, 1)
            reached = {s: latest_iteration(run_dir_of(st.runs, mode, s)) for s in seeds}
            chunk["reached"] = {f"s{s}": 0 if it is None else it + 1 for s, it in reached.items()}
            chunk["finished"] = all(v >= target for v in chunk["reached"].values())
            man.save()
            _release(device)
    return all(run_state(st.runs, mode, s, st.targets[(mode, s)], out=st.out)["finished"] for s in st.plan[mode])


def evaluate_mode(st: Settings, man: Manifest, mode: str, device: str, card: str) -> None:
    """play.py's evaluation of the final policy of every finished, not yet evaluated seed of ``mode``."""
    from . import player

    opts = eval_options(st.eval_overrides, st.device)
    for s in st.plan[mode]:
        state = run_state(st.runs, mode, s, st.targets[(mode, s)], opts, out=st.out)
        if not state["finished"] or state["evaluated"] or state["record_only"]:
            continue
        rd = state["run_dir"]
        out = rd / EVAL_DIR
        out.mkdir(parents=True, exist_ok=True)
        o = player.PlayConfig(**dict(asdict(opts), out_dir=str(out)))
        t0 = time.time()
        res = player.run(rd / f"model_{state['iteration']}.pt", o)
        _write_json(out / "options.json", {k: v for k, v in asdict(opts).items() if k not in EVAL_EXCLUDED})
        write_record(st.out, mode, s, rd, state["iteration"])
        man.data["evaluations"].append({"mode": mode, "seed": s, "iteration": state["iteration"],
                                        "device": res["device"], "card": card_name(res["device"]),
                                        "wall_time_s": round(time.time() - t0, 1), "created": _now()})
        man.save()
        _release(res["device"])


def run_sweep(args: Args) -> Path:
    from . import training

    t_start = time.time()
    man = Manifest(args.out)
    st = resolve_settings(args, man)
    training.quiet()
    device = training.resolve_device(st.device)
    card = card_name(device)
    st.out.mkdir(parents=True, exist_ok=True)
    man.data["runs"] = _rel(st.runs, st.out)
    man.data["train_overrides"] = st.train_overrides
    man.data["eval_overrides"] = st.eval_overrides
    man.add_members(st.plan)
    man.data.setdefault("targets", {}).update({f"{m}/s{s}": t for (m, s), t in st.targets.items()})
    man.save()
    c0 = st.configs[st.modes[0]]
    per_it = int(c0["num_envs"]) * int(c0["num_steps_per_env"])
    its = sorted(set(st.targets.values()))
    seed_lists = sorted({tuple(v) for v in st.plan.values()})
    print(f"sweep {st.out}: modes {', '.join(st.modes)}; seeds "
          f"{' / '.join(', '.join(map(str, x)) for x in seed_lists)}; "
          f"{' / '.join(map(str, its))} iterations per seed ({' / '.join(_steps(i * per_it) for i in its)} env steps "
          f"at {c0['num_envs']} envs x {c0['num_steps_per_env']} steps); reward={c0['reward']}; runs {st.runs}; "
          f"{device} ({card})", flush=True)
    opts = eval_options(st.eval_overrides, st.device)
    for m in st.modes:
        states = [run_state(st.runs, m, s, st.targets[(m, s)], opts, out=st.out) for s in st.plan[m]]
        print(f"  {m}: " + ", ".join(f"s{x['seed']} {_describe(x, st.evaluate)}" for x in states), flush=True)
    budget = Budget(args.stop_after_s, t_start)
    for m in st.modes:
        done = train_mode(st, man, m, device, card, budget)
        if budget.expired():
            if done and st.evaluate:
                print(f"  {m}: trained; its evaluation waits for the next command", flush=True)
            print(f"time budget reached (stop_after_s={args.stop_after_s:g}): every run has its checkpoint; rerun "
                  "the same command to continue", flush=True)
            break
        if st.evaluate:
            evaluate_mode(st, man, m, device, card)
    return aggregate(st.out, threshold=st.threshold)


def status(args: Args) -> int:
    man = Manifest(args.out)
    if not man.exists:
        raise UsageError(f"no sweep in {args.out} (no {MANIFEST})")
    d = man.data
    opts = eval_options(d.get("eval_overrides") or {})
    print(f"sweep {args.out.resolve()}: runs {man.runs}, "
          f"settings {' '.join((d.get('train_overrides') or {}).values())}")
    for m, s in man.members():
        x = run_state(man.runs, m, s, man.target(m, s) or 0, opts, out=man.out.resolve())
        print(f"  {m:<7} s{s:<3} {_describe(x, True)}")
    return 0


# ---------------------------------------------------------------------------------------------------- aggregation
def read_metrics(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(env_steps, mean_reward)`` of a metrics.csv, sorted by steps, rows without a reward (nan) dropped."""
    xs, ys = [], []
    with open(path, newline="") as f:
        for row in csv.DictReader(f):
            try:
                x, y = float(row["env_steps"]), float(row["mean_reward"])
            except (KeyError, TypeError, ValueError):
                continue
            if math.isfinite(x) and math.isfinite(y):
                xs.append(x)
                ys.append(y)
    order = np.argsort(xs, kind="stable")
    return np.asarray(xs, dtype=np.float64)[order], np.asarray(ys, dtype=np.float64)[order]


def seed_average(curves: list[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeds aligned on env steps: every curve linearly interpolated onto the union of their steps inside the
    range all of them cover; returns ``(grid, mean, std)`` (population std, ddof=0, over the seeds)."""
    curves = [(x, y) for x, y in curves if len(x)]
    if not curves:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    lo, hi = max(x[0] for x, _ in curves), min(x[-1] for x, _ in curves)
    if lo > hi:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    grid = np.unique(np.concatenate([x[(x >= lo) & (x <= hi)] for x, _ in curves]))
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.std(axis=0)


def first_crossing(x: np.ndarray, y: np.ndarray, threshold: float) -> float | None:
    """The env steps at which ``y`` first reaches ``threshold`` (linear between the two samples around it)."""
    above = np.nonzero(np.asarray(y) >= threshold)[0]
    if not len(above):
        return None
    i = int(above[0])
    if i == 0:
        return float(x[0])
    x0, x1, y0, y1 = float(x[i - 1]), float(x[i]), float(y[i - 1]), float(y[i])
    return x0 + (threshold - y0) / (y1 - y0) * (x1 - x0)


def mean_std(values) -> tuple[float, float] | None:
    """Mean and population std (ddof=0) over seeds; None for no values."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    return (float(v.mean()), float(v.std())) if v.size else None


def _hms(seconds: float) -> str:
    return str(datetime.timedelta(seconds=int(round(max(0.0, seconds)))))


def _steps(x) -> str:
    if x is None:
        return "–"
    return f"{x / 1e6:.1f} M" if x >= 1e5 else f"{x:,.0f}"


def _crossing_cell(c, has_curve: bool) -> str:
    """A seed's threshold crossing: where it was, 'not reached', or 'not trained' (no logged iteration yet)."""
    if c is not None:
        return _steps(c)
    return "not reached" if has_curve else "not trained"


def _pm(ms, digits: int = 0) -> str:
    return "–" if ms is None else f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def _paper_pm(p) -> str:
    return f"{p[0]} ± {p[1]}"


def _run_config(rd: Path) -> dict:
    """A run dir's (or record's) config.yaml as a dict; {} when it has none."""
    import yaml

    path = rd / "config.yaml"
    return (yaml.safe_load(path.read_text()) or {}) if path.is_file() else {}


def collect(out: Path, runs: Path | None = None) -> dict:
    """Everything the tables need, per (mode, seed) member: metrics curve, trained iterations and steps, config,
    the evaluation of the final checkpoint."""
    man = Manifest(out)
    if man.exists:
        members, runs = man.members(), (man.runs if runs is None else Path(runs).resolve())
    elif runs is not None and Path(runs).is_dir():  # no manifest: every <runs>/<mode>/s<seed> with metrics
        runs = Path(runs).resolve()
        members = sorted(((m, int(p.name[1:])) for m in MODES if (runs / m).is_dir() for p in (runs / m).iterdir()
                          if p.name[:1] == "s" and p.name[1:].isdigit() and (p / "metrics.csv").is_file()),
                         key=lambda x: (MODES.index(x[0]), x[1]))
    else:
        raise UsageError(f"no sweep in {out} (no {MANIFEST}) and no runs= folder to scan")
    d = man.data
    opts = None
    if d.get("eval_overrides") is not None and man.exists:
        opts = eval_options(d.get("eval_overrides") or {})
    seeds = []
    for m, s in members:
        st = run_state(runs, m, s, man.target(m, s) or 0, opts, out=Path(out).resolve() if man.exists else None)
        rd = st["source"]
        x, y = read_metrics(rd / "metrics.csv") if (rd / "metrics.csv").is_file() else (np.zeros(0), np.zeros(0))
        cfg = _run_config(rd)
        steps = None
        if st["iteration"] is not None and (rd / "metrics.csv").is_file():
            with open(rd / "metrics.csv", newline="") as f:
                for row in csv.DictReader(f):
                    if row.get("iteration") == str(st["iteration"]):
                        steps = int(float(row["env_steps"]))
            if steps is None and cfg:
                steps = st["iterations"] * int(cfg["num_envs"]) * int(cfg["num_steps_per_env"])
        ev = None
        if st["evaluated"] or (opts is None and st["eval_iteration"] is not None
                               and st["eval_iteration"] == st["iteration"]):
            ev = json.loads((rd / EVAL_DIR / "eval.json").read_text())
        seeds.append({"mode": m, "seed": s, "run_dir": rd, "x": x, "y": y, "config": cfg, "iterations":
                      st["iterations"], "env_steps": steps, "finished": st["finished"], "eval": ev,
                      "eval_iteration": st["eval_iteration"], "target": man.target(m, s),
                      "record_only": st["record_only"], "iteration": st["iteration"]})
    return {"manifest": man, "runs": runs, "seeds": seeds}


def summarize(seeds: list[dict], threshold: float = THRESHOLD) -> dict:
    """Per mode: the seed-averaged curve, its first threshold crossing, per-seed crossings, Table VI mean ± std."""
    modes = {}
    for m in MODES:
        rows = [r for r in seeds if r["mode"] == m]
        if not rows:
            continue
        grid, mean, std = seed_average([(r["x"], r["y"]) for r in rows])
        cross = first_crossing(grid, mean, threshold) if len(grid) else None
        per_seed_cross = {r["seed"]: (first_crossing(r["x"], r["y"], threshold) if len(r["x"]) else None)
                          for r in rows}
        evals = [r["eval"] for r in rows if r["eval"]]

        def over(key, sub):
            return mean_std([(e.get(sub) or {}).get(f"{key}_mean") for e in evals])

        modes[m] = {
            "seeds": [r["seed"] for r in rows], "curve_seeds": [r["seed"] for r in rows if len(r["x"])],
            "grid": grid, "mean": mean, "std": std, "crossing": cross, "seed_crossings": per_seed_cross,
            "max_mean": (float(mean.max()), float(grid[int(mean.argmax())])) if len(mean) else None,
            "evaluated_seeds": [r["seed"] for r in rows if r["eval"]],
            "reward": over("reward", "validation"), "steps": over("steps", "validation"),
            "tolerance": over("tolerance", "tolerance"),
            "iterations": sorted({r["iterations"] for r in rows}),
            "env_steps": sorted({r["env_steps"] for r in rows if r["env_steps"] is not None}),
        }
    return modes


def plot_fig5(modes: dict, path: Path, threshold: float = THRESHOLD, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    colors = dict(zip(MODES, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")))
    xmax = max((float(v["grid"][-1]) for v in modes.values() if len(v["grid"])), default=1.0)
    scale, unit = (1e6, "million env steps per seed") if xmax >= 1e5 else (1.0, "env steps per seed")
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for m, v in modes.items():
        if not len(v["grid"]):
            continue
        x = v["grid"] / scale
        ax.plot(x, v["mean"], color=colors[m], lw=1.6, label=f"{m} ({len(v['curve_seeds'])} seeds)")
        ax.fill_between(x, v["mean"] - v["std"], v["mean"] + v["std"], color=colors[m], alpha=0.2, lw=0)
    ax.axhline(threshold, color="k", ls="--", lw=1, label=f"{threshold:g} (paper: PLS-R ≈140 M, PLS-RP ≈210 M)")
    marked = False
    for m, xc in PAPER_CROSSINGS.items():
        if m in modes and xc <= xmax:
            ax.plot([xc / scale], [threshold], marker="x", color=colors[m], ms=9, mew=2, ls="none")
            marked = True
    if marked:
        ax.plot([], [], marker="x", color="0.3", ms=7, mew=2, ls="none", label="paper's crossing (same colour)")
    ax.set_xlabel(unit)
    ax.set_ylabel("mean episode reward (training, last 100 episodes)")
    ax.set_title(title or "Fig. 5 reproduction: seed mean ± 1 std")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=8)  # the curves rise from the lower left; the upper left stays clear
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def aggregate(out: Path, runs: Path | None = None, threshold: float = THRESHOLD) -> Path:
    """Write the figure, the tables, summary.json and README.md into ``out``; returns ``out/README.md``."""
    out = Path(out).resolve()
    data = collect(out, runs)
    seeds = data["seeds"]
    if data["manifest"].exists:  # keep the records of finished, evaluated runs in step with their run dirs
        for r in seeds:
            if r["finished"] and r["eval"] and not r["record_only"]:
                write_record(out, r["mode"], r["seed"], r["run_dir"], r["iteration"])
    if not seeds:
        raise UsageError(f"nothing to aggregate in {out}: the sweep has no runs yet")
    out.mkdir(parents=True, exist_ok=True)
    modes = summarize(seeds, threshold)
    plot_fig5(modes, out / "fig5.png", threshold)

    # fig5_curves.csv
    def curves(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["mode", "env_steps", "reward_mean", "reward_std", "seeds"])
            for m, v in modes.items():
                for x, a, b in zip(v["grid"], v["mean"], v["std"]):
                    w.writerow([m, int(x), f"{a:.6g}", f"{b:.6g}", len(v["curve_seeds"])])

    atomic_write(out / "fig5_curves.csv", curves)

    # curves_per_seed.csv: every seed's own curve, so that the committed folder holds what Fig. 5 averages
    def seed_curves(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["mode", "seed", "env_steps", "mean_reward"])
            for r in seeds:
                for x, y in zip(r["x"], r["y"]):
                    w.writerow([r["mode"], r["seed"], int(x), f"{y:.6g}"])

    atomic_write(out / "curves_per_seed.csv", seed_curves)

    # per_seed.csv
    cols = ["mode", "seed", "iterations", "env_steps", "finished", "crossing_env_steps", "eval_iteration",
            "reward_mean", "reward_std", "steps_mean", "steps_std", "tolerance_mean", "tolerance_std",
            "validation_episodes", "tolerance_episodes", "run_dir"]

    def per_seed(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in seeds:
                e = r["eval"] or {}
                v, t = e.get("validation") or {}, e.get("tolerance") or {}
                c = modes[r["mode"]]["seed_crossings"].get(r["seed"])
                w.writerow([r["mode"], r["seed"], r["iterations"], r["env_steps"], r["finished"],
                            "" if c is None else int(round(c)), e.get("iteration", ""),
                            v.get("reward_mean", ""), v.get("reward_std", ""), v.get("steps_mean", ""),
                            v.get("steps_std", ""), t.get("tolerance_mean", ""), t.get("tolerance_std", ""),
                            v.get("episodes", ""), t.get("episodes", ""), _rel(r["run_dir"], out)])

    atomic_write(out / "per_seed.csv", per_seed)

    thr_md = threshold_table(modes, threshold)
    tab_md = table_vi(modes)
    _write_text(out / "thresholds.md", thr_md + "\n")
    _write_text(out / "table_vi.md", tab_md + "\n")

    def thr_csv(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["mode", "seeds", "env_steps_trained_min", "crossing_env_steps", "paper_crossing_env_steps"])
            for m, v in modes.items():
                w.writerow([m, len(v["curve_seeds"]), min(v["env_steps"]) if v["env_steps"] else "",
                            "" if v["crossing"] is None else int(round(v["crossing"])),
                            int(PAPER_CROSSINGS[m]) if m in PAPER_CROSSINGS else ""])

    atomic_write(out / "thresholds.csv", thr_csv)

    def tab_csv(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(["mode", "seeds_evaluated", "reward_mean", "reward_std", "steps_mean", "steps_std",
                        "tolerance_mean", "tolerance_std", "paper_reward_mean", "paper_reward_std",
                        "paper_steps_mean", "paper_steps_std", "paper_tolerance_mean", "paper_tolerance_std"])
            for m in MODES:
                v = modes.get(m, {})
                ours = [x for k in ("reward", "steps", "tolerance") for x in (v.get(k) or ("", ""))]
                w.writerow([m, len(v.get("evaluated_seeds", []))] + ours + [x for p in PAPER_TABLE_VI[m] for x in p])

    atomic_write(out / "table_vi.csv", tab_csv)

    summary = {
        "created": _now(), "threshold": threshold, "runs": str(data["runs"]),
        "modes": {m: {k: v[k] for k in ("seeds", "curve_seeds", "crossing", "max_mean", "evaluated_seeds", "reward",
                                         "steps", "tolerance", "iterations", "env_steps")}
                  | {"seed_crossings": {str(s): c for s, c in v["seed_crossings"].items()}}
                  for m, v in modes.items()},
        "paper": {"table_vi": PAPER_TABLE_VI, "crossings": PAPER_CROSSINGS, "seeds": PAPER_SEEDS,
                  "env_steps": PAPER_STEPS, "episodes": PAPER_EPISODES},
    }
    _write_json(out / "summary.json", summary)
    readme = render_readme(out, data, modes, thr_md, tab_md, threshold)
    _write_text(out / "README.md", readme)
    print(f"aggregate: {out} (fig5.png, thresholds.md, table_vi.md, per_seed.csv, README.md)", flush=True)
    print(thr_md, flush=True)
    print(tab_md, flush=True)
    return out / "README.md"


def threshold_table(modes: dict, threshold: float = THRESHOLD) -> str:
    lines = [f"| Control mode | Seeds | Env steps per seed | First crossing of {threshold:g} (seed mean) | Paper | "
             "Per-seed crossings |", "|---|---|---|---|---|---|"]
    for m in MODES:
        paper = f"≈ {PAPER_CROSSINGS[m] / 1e6:.0f} M" if m in PAPER_CROSSINGS else "not stated"
        if m not in modes:
            lines.append(f"| {m} | – | not run | – | {paper} | – |")
            continue
        v = modes[m]
        if v["crossing"] is not None:
            ours = _steps(v["crossing"])
        elif v["max_mean"] is not None:
            ours = f"not reached (max {v['max_mean'][0]:.0f} at {_steps(v['max_mean'][1])})"
        else:
            ours = "no curve yet"
        es = v["env_steps"]
        trained = "–" if not es else (_steps(es[0]) if len(es) == 1 else f"{_steps(es[0])} – {_steps(es[-1])}")
        per = ", ".join(f"s{s}: {_crossing_cell(c, s in v['curve_seeds'])}" for s, c in v["seed_crossings"].items())
        lines.append(f"| {m} | {len(v['curve_seeds'])} | {trained} | {ours} | {paper} | {per} |")
    return "\n".join(lines)


def table_vi(modes: dict) -> str:
    lines = ["| Control mode | Seeds | Reward | Reward (paper) | Steps | Steps (paper) | Tolerance [N] | "
             "Tolerance [N] (paper) |", "|---|---|---|---|---|---|---|---|"]
    for m in MODES:
        p = PAPER_TABLE_VI[m]
        v = modes.get(m)
        if v is None:
            ours = ["not run"] * 3
            n = "–"
        elif not v["evaluated_seeds"]:
            ours = ["not evaluated"] * 3
            n = "0"
        else:
            ours = [_pm(v["reward"]), _pm(v["steps"]), _pm(v["tolerance"])]
            n = str(len(v["evaluated_seeds"]))
        lines.append(f"| {m} | {n} | {ours[0]} | {_paper_pm(p[0])} | {ours[1]} | {_paper_pm(p[1])} | {ours[2]} | "
                     f"{_paper_pm(p[2])} |")
    return "\n".join(lines)


def _shown(path: Path) -> str:
    """A path relative to the working directory when it lies below it, else absolute."""
    p, cwd = Path(path).resolve(), Path.cwd().resolve()
    return str(p.relative_to(cwd)) if p.is_relative_to(cwd) else str(p)


def _command_lines(man: Manifest) -> list[str]:
    """The sweep command(s) that (re)create this sweep's members: one per (target, seed list)."""
    d = man.data
    groups: dict[tuple, list[str]] = {}
    for m in MODES:
        seeds = tuple(s for x, s in man.members() if x == m)
        for t in sorted({man.target(m, s) for s in seeds}, key=lambda v: -1 if v is None else v):
            ss = tuple(s for s in seeds if man.target(m, s) == t)
            groups.setdefault((t, ss), []).append(m)
    lines = []
    for (t, ss), modes in groups.items():
        parts = ["python -m balance.sweep", f"modes=[{','.join(modes)}]", f"seeds=[{','.join(map(str, ss))}]"]
        parts += [f"max_iterations={t}"] if t is not None else []
        parts += list((d.get("train_overrides") or {}).values())
        parts += [f"eval.{v}" for v in (d.get("eval_overrides") or {}).values()]
        parts += [f"out={_shown(man.out)}", f"runs={_shown(man.runs)}"] if man.runs else []
        lines.append(" ".join(parts))
    return lines


def render_readme(out: Path, data: dict, modes: dict, thr_md: str, tab_md: str, threshold: float) -> str:
    man, seeds = data["manifest"], data["seeds"]
    d = man.data
    cfg = next((r["config"] for r in seeds if r["config"]), {})
    first = seeds[0]
    ev = next((r["eval"] for r in seeds if r["eval"]), None)
    L = []
    a = L.append
    a("# Reproduction sweep: Fig. 5, the 800-reward crossings and Table VI\n")
    a(f"Generated by `balance.sweep` on {_now()} from the runs in `{_rel(data['runs'], out)}`"
      + (f" (manifest `{MANIFEST}`)." if man.exists else " (no manifest: run folders scanned)."))
    if man.exists:
        a("Refresh with `python -m balance.sweep aggregate out=<this folder>`; continue or extend with the command "
          "below (finished runs are skipped, unfinished ones resume from their latest checkpoint, a larger "
          "`max_iterations=` continues finished ones).\n")
        a("```\n" + "\n".join(_command_lines(man)) + "\n```\n")
    else:
        a(f"Refresh with `python -m balance.sweep aggregate out=<this folder> runs={_shown(data['runs'])}`.\n")

    # ---------------- protocol
    a("## Protocol actually run\n")
    reward = cfg.get("reward", "?")
    reward_note = ("`reward=reference`: the sum the reference code computed, `(1 − 20θ²) − (1 − proj) − "
                   "‖v_board‖ + D` (board *linear* speed, raw foot distance): the reward behind the paper's Fig. 5 "
                   "and Table VI (reference_implementation.md §7)") if reward == "reference" else \
        (f"`reward={reward}` (**not** the reference reward behind the paper's numbers; rewards are not comparable "
         "with the paper's)")
    a(f"* **Reward variant**: {reward_note}.")
    a("* **Modes × seeds**:\n")
    a("| Control mode | Seeds | Iterations per seed | Env steps per seed | Envs per seed | Evaluated seeds |")
    a("|---|---|---|---|---|---|")
    for m, v in modes.items():
        its = v["iterations"]
        it_s = str(its[0]) if len(its) == 1 else f"{its[0]} – {its[-1]}"
        es = v["env_steps"]
        es_s = "–" if not es else (_steps(es[0]) if len(es) == 1 else f"{_steps(es[0])} – {_steps(es[-1])}")
        envs = sorted({r["config"].get("num_envs") for r in seeds if r["mode"] == m and r["config"]})
        a(f"| {m} | {', '.join(map(str, v['seeds']))} | {it_s} | {es_s} | {', '.join(map(str, envs)) or '–'} | "
          f"{', '.join(map(str, v['evaluated_seeds'])) or 'none'} |")
    a("")
    if cfg:
        keys = ["board_attach", "randomize", "num_steps_per_env", "mini_batch_size", "num_mini_batches",
                "learning_rate", "schedule", "desired_kl", "num_learning_epochs", "max_episode_length"]
        a("* **Training config** (" + _rel(first["run_dir"] / "config.yaml", out) + "): " +
          ", ".join(f"`{k}={cfg.get(k)}`" for k in keys if k in cfg) +
          (f", `scene.substeps={cfg['scene'].get('substeps')}`" if isinstance(cfg.get("scene"), dict) else "") +
          "; the rest as in `configs/` (PPO per Table II)." +
          (" The seeds of a mode trained together in one seed-batched simulation (each seed its own PPO, "
           "`balance/batched.py`)." if d.get("chunks") else ""))
    chunks = d.get("chunks") or []
    if chunks:
        cards = {}
        for c in chunks:
            key = (c.get("card"), c.get("device"))
            x = cards.setdefault(key, {"wall": 0.0, "modes": set(), "commits": set()})
            x["wall"] += float(c.get("wall_time_s") or 0.0)
            x["modes"].add(c["mode"])
            g = c.get("git") or {}
            x["commits"].add(f"{g.get('commit')}{' + uncommitted changes' if g.get('dirty') else ''}")
        a("* **Training hardware**: " + "; ".join(
            f"{card} (`{dev}`), {', '.join(m for m in MODES if m in x['modes'])}, {_hms(x['wall'])} wall in "
            f"total, code {', '.join(sorted(x['commits']))}" for (card, dev), x in cards.items()) + ".")
        unfinished = [c for c in chunks if not c.get("finished")]
        if unfinished:
            a(f"* {len(unfinished)} training chunk(s) were interrupted (resumed later from the latest checkpoint "
              "where the tables say so).")
        now = {(r["mode"], r["seed"]): r["iterations"] for r in seeds}
        lost = [c for c in chunks if any(now.get((c["mode"], int(k[1:])), 0) < int(v)
                                         for k, v in (c.get("reached") or {}).items())]
        if lost:
            a(f"* {len(lost)} training chunk(s) are lost (their checkpoints did not survive; the seeds stand at fewer "
              "iterations than these chunks reached and train again from there): " + "; ".join(
                  f"{c['mode']} s{', s'.join(map(str, c['seeds']))}, iterations {c['from_iteration']}–"
                  f"{min(c['reached'].values()) - 1}, {_hms(float(c.get('wall_time_s') or 0))} on {c.get('card')}"
                  for c in lost) + ". The hardware line counts them.")
    else:
        a("* **Training hardware**: not recorded (the runs were not trained by this sweep).")
    if ev:
        v, t = ev.get("validation") or {}, ev.get("tolerance") or {}
        evs = d.get("evaluations") or []
        ecards = sorted({f"{e.get('card')} (`{e.get('device')}`)" for e in evs}) or [f"`{ev.get('device')}`"]
        a(f"* **Evaluation** (play.py's protocol, `balance/evaluation.py`, of each seed's final checkpoint): "
          f"{v.get('episodes', 0)} validation episodes (≤ {v.get('max_episode_length', '?')} steps) and "
          f"{t.get('episodes', 0)} disturbance episodes per seed, deterministic policy, randomization "
          f"{'on' if ev.get('randomize') else 'off'}, sampling `{ev.get('sampling')}`; pushes at the torso COM every "
          f"{t.get('push_interval_steps', '?')} steps (+{t.get('push_increment_n', '?')} N each), "
          f"`push_dir={t.get('push_dir', '?')}`, lasting {t.get('push_duration_steps', '?')} control step(s); "
          f"tolerance = the last force survived. On {', '.join(ecards)}.")
    a("* **Statistics**: Table VI cells are the mean ± std over seeds of each seed's eval.json means; the curves "
      "are each seed's `metrics.csv` `mean_reward` (rsl-rl's mean over the last 100 finished training episodes) "
      "interpolated onto the union of the seeds' env steps within the range all seeds cover, then mean ± std over "
      "seeds. Every std here is the population std (ddof=0).\n")

    # ---------------- figure and tables
    a("## Fig. 5: training curves\n")
    a("![Fig. 5 reproduction](fig5.png)\n")
    a(f"Paper (Fig. 5, 5 seeds, 300 M steps): PLS-R crosses {threshold:g} at ≈140 M steps, PLS-RP at ≈210 M; the "
      "parallel modes (PLS-R, PLS-RP, PA) end well above the others, with low seed variance; FL and PL are poor and "
      "vary much across seeds. Curve data: `fig5_curves.csv` (seed mean and std), `curves_per_seed.csv` (every "
      "seed).\n")
    a(f"## Threshold crossings ({threshold:g} reward)\n")
    a(thr_md + "\n")
    a("\"not reached\" gives the highest seed-mean reward of the curve and where it was. The paper states only the "
      "crossings of PLS-R and PLS-RP.\n")
    a("## Table VI: evaluation of the final policies\n")
    a(tab_md + "\n")
    a("Paper: 2048 validation episodes (≤ 16 s), tolerance to a push at the root in a random direction growing by "
      "10 N every 2 s, mean ± std over 5 seeds. Per-seed values: `per_seed.csv`.\n")
    a("### Per seed\n")
    a("| Control mode | Seed | Iterations | Env steps | Crossing | Reward | Steps | Tolerance [N] |")
    a("|---|---|---|---|---|---|---|---|")
    for r in seeds:
        e = r["eval"] or {}
        v, t = e.get("validation") or {}, e.get("tolerance") or {}
        c = modes[r["mode"]]["seed_crossings"].get(r["seed"])

        def cell(dct, k):
            return "–" if dct.get(f"{k}_mean") is None else f"{dct[f'{k}_mean']:.0f} ± {dct[f'{k}_std']:.0f}"

        a(f"| {r['mode']} | {r['seed']} | {r['iterations']} | {_steps(r['env_steps'])} | "
          f"{_crossing_cell(c, len(r['x']) > 0)} | {cell(v, 'reward')} | {cell(v, 'steps')} | "
          f"{cell(t, 'tolerance')} |")
    a("")

    # ---------------- not run
    a("## What was not run, and differences from the paper\n")
    notes = []
    missing = [m for m in MODES if m not in modes]
    if missing:
        notes.append(f"Modes not run: {', '.join(missing)} (their rows say \"not run\").")
    for m, v in modes.items():
        n = len(v["seeds"])
        if n < PAPER_SEEDS:
            notes.append(f"{m}: {n} seed(s), the paper averages {PAPER_SEEDS}.")
        es = v["env_steps"]
        if not es:
            notes.append(f"{m}: no checkpoint yet.")
        elif es[0] < 0.98 * PAPER_STEPS:
            notes.append(f"{m}: trained {_steps(es[0])}" + (f" – {_steps(es[-1])}" if len(es) > 1 else "") +
                         f" env steps per seed, the paper {_steps(PAPER_STEPS)}; the final policies and curves are "
                         "those of shorter training.")
        not_eval = [s for s in v["seeds"] if s not in v["evaluated_seeds"]]
        if not_eval:
            notes.append(f"{m}: seed(s) {', '.join(map(str, not_eval))} not evaluated at their final checkpoint "
                         "(unfinished, or the evaluation has not run yet); Table VI uses the evaluated seeds only.")
    unfinished = [f"{r['mode']} s{r['seed']} ({r['iterations']} of {r['target']} iterations)" for r in seeds
                  if r["target"] and r["iterations"] < r["target"]]
    if unfinished:
        notes.append(f"Unfinished runs: {', '.join(unfinished)}; rerun the sweep command to continue them.")
    if ev:
        v, t = ev.get("validation") or {}, ev.get("tolerance") or {}
        if (v.get("episodes") or 0) < PAPER_EPISODES or (t.get("episodes") or 0) < PAPER_EPISODES:
            notes.append(f"Evaluation: {v.get('episodes', 0)} validation and {t.get('episodes', 0)} tolerance "
                         f"episodes per seed, the paper {PAPER_EPISODES}.")
        if t.get("push_dir") == "horizontal":
            notes.append("Tolerance pushes are horizontal (`eval.push_dir=3d` for the reference code's 3-D "
                         "directions; the paper says only \"a random direction\").")
    rec = [f"{r['mode']} s{r['seed']}" for r in seeds if r.get("record_only")]
    if rec:
        notes.append(f"Known from their records only (`{RECORDS}/`: config, curve, evaluation): {', '.join(rec)}; "
                     "their run dirs and checkpoints are not here, so they cannot be trained further (a larger "
                     "`max_iterations=` is refused for them) nor evaluated again.")
    if reward != "reference":
        notes.append(f"Reward `{reward}` instead of `reference`: the numbers cannot be compared with the paper's.")
    if cfg.get("board_attach") not in (None, "right_foot"):
        notes.append(f"`board_attach={cfg.get('board_attach')}`; the paper's numbers come from the reference code, "
                     "which welds the right foot to the board (`right_foot`).")
    notes.append("Physics: Newton (MuJoCo Warp solver) instead of Isaac Gym (PhysX), rsl-rl's PPO instead of "
                 "rl_games', with this port's asset fixes (README.md); the paper's numbers are not expected to match "
                 "to the digit.")
    for n in notes:
        a(f"* {n}")
    a("")
    a("## Files\n")
    a("`fig5.png`, `fig5_curves.csv` (seed mean/std per env step), `curves_per_seed.csv`, `thresholds.md`/`.csv`, "
      "`table_vi.md`/`.csv`, `per_seed.csv`, `summary.json`"
      + (f", `{MANIFEST}` (the sweep's state: settings, members, training chunks, evaluations)"
         if man.exists else "")
      + f"; each run's `metrics.csv`, checkpoints and `{EVAL_DIR}/eval.json` under `{_rel(data['runs'], out)}`"
      + (f" (not kept in git), and the record of every finished, evaluated run (its config, curve and evaluation, "
         f"what these tables need) under `{RECORDS}/<mode>/s<seed>/`" if man.exists else "") + ".\n")
    return "\n".join(L)


# ---------------------------------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    """``python -m balance.sweep``: returns the exit code (2 with one ``error: ...`` line for bad input)."""
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in ("-h", "--help"):
        print(__doc__.strip().replace("::\n\n", ""))
        return 0
    try:
        args = parse_args(argv)
        if args.command == "aggregate":
            aggregate(args.out, args.runs, args.threshold)
        elif args.command == "status":
            status(args)
        else:
            run_sweep(args)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\ninterrupted; rerun the same command to continue (finished runs are kept, unfinished ones resume "
              "from their latest checkpoint)", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
