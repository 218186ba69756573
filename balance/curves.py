"""Training curves of one or more runs as one PNG: mean episode length and mean reward vs env steps.

    python -m balance.curves runs/PLS-R/<run> [more runs or metrics.csv ...] out=curve.png [labels=[a,b,...]]

Reads each run's ``metrics.csv`` (what ``train.py`` writes, resumes included), draws the episode-length target
(``target=``, default 950 of 1000 steps) and prints, per run, the env steps at which the mean episode length
first reached it (or its best value). The options after the runs are ``key=value``, the fields of
:class:`CurvesConfig` (``--help`` lists them); a label or title with spaces or commas is quoted, e.g.
``'labels=["run 5, seed 42",run6]'``.
"""

from __future__ import annotations

import csv
import math
import sys
from dataclasses import MISSING, dataclass
from pathlib import Path
from typing import List, Optional

import numpy as np

from .config import Number, Settings, parse_options, setting
from .runs import UsageError

USAGE = "usage: python -m balance.curves <run dir | metrics.csv> [...] out=<png> [key=value ...]"


@dataclass
class CurvesConfig(Settings):
    """``python -m balance.curves`` options (``key=value`` after the runs)."""

    out: str = setting(MISSING, "the PNG to write")
    labels: Optional[List[str]] = setting(None, "one legend label per run (null: each run's folder name)")
    target: float = setting(
        950.0,
        "the episode-length line and the first-reach report [control steps]",
        Number(text="a number", finite=True),
    )
    title: str = setting("", "the figure's title")


def read(path: str | Path) -> dict[str, np.ndarray]:
    """The columns of a run's metrics.csv (a run directory or the file itself) as float arrays."""
    p = Path(path)
    if p.is_dir():
        p = p / "metrics.csv"
    if not p.is_file():
        raise FileNotFoundError(f"no metrics.csv at {path}")
    with open(p, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{p} has no rows")
    out = {}
    for k in rows[0]:
        try:
            out[k] = np.array([float(r[k]) if r[k] not in ("", None) else math.nan for r in rows])
        except ValueError:
            continue
    return out


def first_reach(steps: np.ndarray, values: np.ndarray, target: float) -> float | None:
    """Env steps of the first row whose value is >= target (None if never)."""
    hit = np.flatnonzero(np.nan_to_num(values, nan=-np.inf) >= target)
    return float(steps[hit[0]]) if len(hit) else None


def plot(runs: list[dict], labels: list[str], path: str | Path, target: float = 950.0, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4))
    for m, lab in zip(runs, labels):
        x = m["env_steps"] / 1e6
        a1.plot(x, m["mean_episode_length"], label=lab, lw=1)
        a2.plot(x, m["mean_reward"], label=lab, lw=1)
    a1.axhline(target, color="k", ls="--", lw=0.8, label=f"target {target:g}")
    a1.set(xlabel="env steps [M]", ylabel="mean episode length [control steps]", ylim=(0, 1050))
    a2.set(xlabel="env steps [M]", ylabel="mean episode reward")
    for a in (a1, a2):
        a.grid(alpha=0.3)
    a1.legend(fontsize=8, loc="center right")  # the curves rise from the lower left to the upper right
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def main(argv=None) -> int:
    """``python -m balance.curves``: returns the exit code (2 with one ``error: ...`` line for bad input)."""
    from . import cli

    return cli.main(argv, USAGE, CurvesConfig, lambda args: run(*parse_args(args)))


def parse_args(argv: list[str]) -> tuple[list[str], CurvesConfig]:
    """The runs (the arguments before the first ``key=value``) and the options."""
    n = next((i for i, a in enumerate(argv) if "=" in a), len(argv))
    paths, rest = list(argv[:n]), argv[n:]
    if not paths:
        raise UsageError(f"no run given; {USAGE}")
    opts = parse_options(rest, CurvesConfig)
    if opts.labels is not None and len(opts.labels) != len(paths):
        raise UsageError(f"{len(opts.labels)} labels for {len(paths)} runs")
    return paths, opts


def run(paths: list[str], opts: CurvesConfig) -> None:
    """Read the runs, print each one's report line and write the PNG."""
    labels = opts.labels or [Path(r).name if Path(r).is_dir() else Path(r).parent.name for r in paths]
    try:
        runs = [read(r) for r in paths]
    except (OSError, ValueError) as e:
        raise UsageError(str(e)) from None
    for m, lab in zip(runs, labels):
        hit = first_reach(m["env_steps"], m["mean_episode_length"], opts.target)
        best = int(np.nanargmax(m["mean_episode_length"]))
        print(
            f"{lab}: {m['env_steps'][-1] / 1e6:.1f} M steps; episode length "
            + (f"first >= {opts.target:g} at {hit / 1e6:.1f} M" if hit is not None else "never reached the target")
            + f"; best {m['mean_episode_length'][best]:.1f} at {m['env_steps'][best] / 1e6:.1f} M; "
            f"last {m['mean_episode_length'][-1]:.1f}"
        )
    plot(runs, labels, opts.out, opts.target, opts.title)


if __name__ == "__main__":
    sys.exit(main())
