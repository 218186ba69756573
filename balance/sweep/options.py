"""The command line of ``python -m balance.sweep``: the command and its ``key=value`` options, parsed into
:class:`Args`. The sweep's own keys are :class:`balance.config.SweepConfig`'s (parsed and checked there),
``eval.<key>`` names a setting of :class:`balance.config.EvalConfig` (play.py's; the values are checked together
with the sweep's recorded ones, :func:`balance.sweep.plan.eval_options`), and every other key must be a train.py
setting (its value is checked when the training config is composed). An unknown key gets the closest of all three
(``unknown key 'episods'; did you mean eval.episodes?``); every mistake is one :class:`UsageError` line."""

from __future__ import annotations

import dataclasses
import functools
import typing
from dataclasses import dataclass, field, fields
from pathlib import Path

from ..config import (
    GROUPS,
    ConfigError,
    DistillTrainConfig,
    EvalConfig,
    SweepConfig,
    field_like,
    parse_options,
    resolve_key,
    setting,
)
from ..runs import UsageError
from .common import DEFAULT_OUT, EVAL_EXCLUDED, THRESHOLD

USAGE = """usage: python -m balance.sweep [run|aggregate|status] [modes=[PLS-R,PLS-RP]] [seeds=[1,2,3,4,5]]
    [max_iterations=N] [num_envs=N] [out=results/repro] [runs=runs/sweep] [eval.episodes=N] [key=value ...]
       python -m balance.sweep compare sweeps=[A,B] out=DIR [labels=[a,b]] [modes=[...]] [threshold=800]

Commands: run (the default: train and evaluate what is missing, then aggregate), aggregate (only write the figure,
tables and README), status, compare (sweeps side by side: one Fig. 5, their crossings and Table VI rows, into
out=). Besides the sweep's own options below, eval.<key>=<value> is a play.py option for the evaluation of each final
policy (python play.py --help lists them; mode and out_dir are the sweep's), and every
other key=value a train.py override (num_envs=, max_iterations=, device=, ...; reward=reference by default); mode,
seed, run_dir and resume are set by the sweep."""
COMMANDS = ("run", "aggregate", "status", "compare")
SWEEP_KEYS = tuple(f.name for f in fields(SweepConfig))
COMPARE_KEYS = ("sweeps", "labels", "modes", "threshold", "out")
RESERVED_KEYS = {
    "mode": "modes=[...]",
    "seed": "seeds=[...]",
    "run_dir": "runs=<folder>",
    "resume": "rerunning the sweep command",
}


@dataclass
class Args:
    """A sweep command: the command, :class:`balance.config.SweepConfig`'s options (the folders as paths), and the
    train.py overrides and play.py options it passes on."""

    command: str = "run"
    modes: list | None = None
    seeds: list | None = None
    out: Path = Path(DEFAULT_OUT)
    runs: Path | None = None
    evaluate: bool = SweepConfig.evaluate
    threshold: float = THRESHOLD
    stop_after_s: float | None = None  # this command's time budget [s] (not part of the sweep's settings)
    sweeps: list | None = None  # compare: the sweep folders
    labels: list | None = None  # compare: their labels
    train: dict = field(default_factory=dict)  # train.py key -> "key=value"
    eval: dict = field(default_factory=dict)  # PlayConfig key -> "key=value"


@functools.cache
def command_keys() -> type:
    """A dataclass of every key a sweep command line takes (the sweep's own, train.py's but those the sweep sets, and
    ``eval.<key>``): what an unknown key is matched against."""

    def like(cls, skip=()):
        hints = typing.get_type_hints(cls)
        return [(f.name, hints[f.name], field_like(cls, f.name)) for f in fields(cls) if f.name not in skip]

    train = like(DistillTrainConfig, skip=(*RESERVED_KEYS, *SWEEP_KEYS))
    return dataclasses.make_dataclass(
        "SweepCommandKeys",
        like(SweepConfig)
        + train
        + [("eval", EvalConfig, setting(EvalConfig, "play.py's options for each evaluation"))],
    )


def parse_args(argv: list[str]) -> Args:
    """Command and options; every mistake is a :class:`UsageError` with one line."""
    args = Args()
    argv = list(argv)
    if argv and "=" not in argv[0]:
        if argv[0] not in COMMANDS:
            raise UsageError(
                f"unknown command {argv[0]!r}; commands: {', '.join(COMMANDS)} (default run); {USAGE.splitlines()[0]}"
            )
        args.command = argv.pop(0)
    seen, own = set(), []
    for a in argv:
        if "=" not in a or a.startswith(("-", "+", "~")):
            raise UsageError(f"unknown argument {a!r}: options are key=value; {USAGE.splitlines()[0]}")
        key, raw = a.split("=", 1)
        if key in seen:
            raise UsageError(f"{key}= is given twice")
        seen.add(key)
        if key in RESERVED_KEYS:
            raise UsageError(f"{key}= is set by the sweep; use {RESERVED_KEYS[key]}")
        if key.startswith("hydra.") or key == "hydra":
            raise UsageError(f"{key}= is not a sweep option")
        if key in SWEEP_KEYS:
            own.append(a)
            continue
        if key == "eval":
            raise UsageError("eval= takes a key: eval.<key>=<value> (python play.py --help lists them)")
        if key.split(".")[0] not in GROUPS:
            try:
                resolve_key(command_keys(), key)
            except ConfigError as e:
                raise UsageError(str(e)) from None
        if key.startswith("eval."):
            sub = key[len("eval.") :]
            if sub.split(".")[0] in EVAL_EXCLUDED:
                raise UsageError(f"{key}= is set by the sweep")
            args.eval[sub] = f"{sub}={raw}"  # checked with the sweep's recorded ones (plan.eval_options)
        else:
            args.train[key] = a  # checked when composed with configs/
    try:
        cfg = parse_options(own, SweepConfig)
    except ConfigError as e:
        raise UsageError(str(e)) from None
    args.modes, args.seeds, args.evaluate, args.stop_after_s = cfg.modes, cfg.seeds, cfg.evaluate, cfg.stop_after_s
    args.out, args.runs = Path(cfg.out).expanduser(), Path(cfg.runs).expanduser() if cfg.runs else None
    args.threshold = cfg.threshold
    args.sweeps = [Path(s).expanduser() for s in cfg.sweeps] if cfg.sweeps else None
    args.labels = cfg.labels
    if args.command == "compare":
        extra = [k for k in seen if k not in COMPARE_KEYS]
        if extra:
            raise UsageError(
                f"compare takes only {', '.join(f'{k}=' for k in COMPARE_KEYS)}, not {', '.join(sorted(extra))}="
            )
        if not args.sweeps or "out" not in seen:
            raise UsageError("compare needs sweeps=[A,B,...] (the sweeps' out= folders) and out=DIR (its own folder)")
    elif args.command != "run":
        extra = [k for k in seen if k not in ("out", "runs", "threshold")]
        if extra:
            raise UsageError(f"{args.command} takes only out=, runs= and threshold=, not {', '.join(sorted(extra))}=")
    elif args.sweeps or args.labels:
        raise UsageError(
            "sweeps= and labels= are options of compare (python -m balance.sweep compare sweeps=[A,B] out=DIR)"
        )
    return args
