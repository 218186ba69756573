"""The command line of ``python -m balance.sweep``: the command and its ``key=value`` options, parsed into
:class:`Args`; every mistake is one :class:`UsageError` line."""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from ..modes import MODES
from ..runs import UsageError
from .common import DEFAULT_OUT, EVAL_EXCLUDED, THRESHOLD

USAGE = ("usage: python -m balance.sweep [run|aggregate|status] [modes=[PLS-R,PLS-RP]] [seeds=[1,2,3,4,5]] "
         "[max_iterations=N] [num_envs=N] [out=results/repro] [runs=runs/sweep] [eval.episodes=N] [key=value ...]")
COMMANDS = ("run", "aggregate", "status")
SWEEP_KEYS = ("modes", "seeds", "out", "runs", "evaluate", "threshold", "stop_after_s")
RESERVED_KEYS = {"mode": "modes=[...]", "seed": "seeds=[...]", "run_dir": "runs=<folder>",
                 "resume": "rerunning the sweep command"}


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
    from ..player import PlayConfig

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
            from ..batched import _seed_list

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

