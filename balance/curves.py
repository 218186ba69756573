"""Training curves of one or more runs as one PNG: mean episode length and mean reward vs env steps.

    python -m balance.curves runs/PLS-R/<run> [more runs or metrics.csv ...] [--labels a b ...] --out curve.png

Reads each run's ``metrics.csv`` (what ``train.py`` writes, resumes included), draws the episode-length target
(``--target``, default 950 of 1000 steps) and prints, per run, the env steps at which the mean episode length
first reached it (or its best value).
"""

from __future__ import annotations

import argparse
import csv
import math
import sys
from pathlib import Path

import numpy as np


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
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("runs", nargs="+", help="run directories or metrics.csv files")
    ap.add_argument("--labels", nargs="+", default=None)
    ap.add_argument("--out", required=True, help="PNG to write")
    ap.add_argument("--target", type=float, default=950.0, help="episode-length line and first-reach report")
    ap.add_argument("--title", default="")
    args = ap.parse_args(argv)
    labels = args.labels or [Path(r).name if Path(r).is_dir() else Path(r).parent.name for r in args.runs]
    if len(labels) != len(args.runs):
        print(f"error: {len(labels)} labels for {len(args.runs)} runs", file=sys.stderr)
        return 2
    try:
        runs = [read(r) for r in args.runs]
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for m, lab in zip(runs, labels):
        hit = first_reach(m["env_steps"], m["mean_episode_length"], args.target)
        best = int(np.nanargmax(m["mean_episode_length"]))
        print(f"{lab}: {m['env_steps'][-1] / 1e6:.1f} M steps; episode length "
              + (f"first >= {args.target:g} at {hit / 1e6:.1f} M" if hit is not None else "never reached the target")
              + f"; best {m['mean_episode_length'][best]:.1f} at {m['env_steps'][best] / 1e6:.1f} M; "
              f"last {m['mean_episode_length'][-1]:.1f}")
    plot(runs, labels, args.out, args.target, args.title)
    return 0


if __name__ == "__main__":
    sys.exit(main())
