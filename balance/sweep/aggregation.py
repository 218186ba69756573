"""Aggregation of a sweep from its run dirs and records: seed-averaged curves (Fig. 5), the first crossings of the
reward threshold, Table VI's mean ± std over seeds, and the files of the out folder (:func:`aggregate`)."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from ..modes import MODES
from ..runs import UsageError, atomic_write
from .common import (
    MANIFEST,
    PAPER_CROSSINGS,
    PAPER_EPISODES,
    PAPER_SEEDS,
    PAPER_STEPS,
    PAPER_TABLE_VI,
    REFERENCE_TOLERANCES,
    THRESHOLD,
    _now,
    _rel,
    _write_json,
    _write_text,
)
from .manifest import Manifest, _run_config, run_state, write_record
from .plan import eval_options
from .report import render_readme, table_vi, threshold_table


# ---------------------------------------------------------------------------------------------------- curves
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


# ---------------------------------------------------------------------------------------------------- collection
def collect(out: Path, runs: Path | None = None) -> dict:
    """Everything the tables need, per (mode, seed) member: metrics curve, trained iterations and steps, config,
    the evaluation of the final checkpoint."""
    man = Manifest(out)
    if man.exists:
        members, runs = man.members(), (man.runs if runs is None else Path(runs).resolve())
    elif runs is not None and Path(runs).is_dir():  # no manifest: every <runs>/<mode>/s<seed> with metrics
        runs = Path(runs).resolve()
        members = sorted(
            (
                (m, int(p.name[1:]))
                for m in MODES
                if (runs / m).is_dir()
                for p in (runs / m).iterdir()
                if p.name[:1] == "s" and p.name[1:].isdigit() and (p / "metrics.csv").is_file()
            ),
            key=lambda x: (MODES.index(x[0]), x[1]),
        )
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
        if st["evaluated"] or (
            opts is None and st["eval_iteration"] is not None and st["eval_iteration"] == st["iteration"]
        ):
            ev = json.loads((st["eval_dir"] / "eval.json").read_text())
        seeds.append(
            {
                "mode": m,
                "seed": s,
                "run_dir": rd,
                "x": x,
                "y": y,
                "config": cfg,
                "iterations": st["iterations"],
                "env_steps": steps,
                "finished": st["finished"],
                "eval": ev,
                "eval_iteration": st["eval_iteration"],
                "target": man.target(m, s),
                "record_only": st["record_only"],
                "kept_only": st["kept_only"],
                "iteration": st["iteration"],
            }
        )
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
        per_seed_cross = {r["seed"]: (first_crossing(r["x"], r["y"], threshold) if len(r["x"]) else None) for r in rows}
        evals = [r["eval"] for r in rows if r["eval"]]

        def over(key, sub, evals=evals):
            return mean_std([(e.get(sub) or {}).get(f"{key}_mean") for e in evals])

        def over_protocol(label, evals=evals):  # seeds evaluated with that protocol; None when any lacks it
            vals = [((e.get("tolerances") or {}).get(label) or {}).get("tolerance_mean") for e in evals]
            return mean_std(vals) if vals and None not in vals else None

        modes[m] = {
            "seeds": [r["seed"] for r in rows],
            "curve_seeds": [r["seed"] for r in rows if len(r["x"])],
            "grid": grid,
            "mean": mean,
            "std": std,
            "crossing": cross,
            "seed_crossings": per_seed_cross,
            "max_mean": (float(mean.max()), float(grid[int(mean.argmax())])) if len(mean) else None,
            "evaluated_seeds": [r["seed"] for r in rows if r["eval"]],
            "reward": over("reward", "validation"),
            "steps": over("steps", "validation"),
            "tolerance": over("tolerance", "tolerance"),
            **{key: over_protocol(label) for key, label in REFERENCE_TOLERANCES},
            "iterations": sorted({r["iterations"] for r in rows}),
            "env_steps": sorted({r["env_steps"] for r in rows if r["env_steps"] is not None}),
        }
    return modes


# ---------------------------------------------------------------------------------------------------- outputs
#: one colour per control mode, in every figure of a sweep (``fig5.png``, ``fig5_compare.png``)
MODE_COLORS = dict(zip(MODES, ("tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown")))


def steps_axis(xmax: float) -> tuple[float, str]:
    """The env-steps axis of a sweep's figures: (divisor, label) for curves that reach ``xmax`` steps."""
    return (1e6, "million env steps per seed") if xmax >= 1e5 else (1.0, "env steps per seed")


def plot_fig5(modes: dict, path: Path, threshold: float = THRESHOLD, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xmax = max((float(v["grid"][-1]) for v in modes.values() if len(v["grid"])), default=1.0)
    scale, unit = steps_axis(xmax)
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for m, v in modes.items():
        if not len(v["grid"]):
            continue
        x = v["grid"] / scale
        ax.plot(x, v["mean"], color=MODE_COLORS[m], lw=1.6, label=f"{m} ({len(v['curve_seeds'])} seeds)")
        ax.fill_between(x, v["mean"] - v["std"], v["mean"] + v["std"], color=MODE_COLORS[m], alpha=0.2, lw=0)
    ax.axhline(threshold, color="k", ls="--", lw=1, label=f"{threshold:g} (paper: PLS-R ≈140 M, PLS-RP ≈210 M)")
    marked = False
    for m, xc in PAPER_CROSSINGS.items():
        if m in modes and xc <= xmax:
            ax.plot([xc / scale], [threshold], marker="x", color=MODE_COLORS[m], ms=9, mew=2, ls="none")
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
    cols = [
        "mode",
        "seed",
        "iterations",
        "env_steps",
        "finished",
        "crossing_env_steps",
        "eval_iteration",
        "reward_mean",
        "reward_std",
        "steps_mean",
        "steps_std",
        "tolerance_mean",
        "tolerance_std",
        "validation_episodes",
        "tolerance_episodes",
        "run_dir",
    ] + [f"{key}_{x}" for key, _ in REFERENCE_TOLERANCES for x in ("mean", "std")]

    def per_seed(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(cols)
            for r in seeds:
                e = r["eval"] or {}
                v, t = e.get("validation") or {}, e.get("tolerance") or {}
                c = modes[r["mode"]]["seed_crossings"].get(r["seed"])
                w.writerow(
                    [
                        r["mode"],
                        r["seed"],
                        r["iterations"],
                        r["env_steps"],
                        r["finished"],
                        "" if c is None else int(round(c)),
                        e.get("iteration", ""),
                        v.get("reward_mean", ""),
                        v.get("reward_std", ""),
                        v.get("steps_mean", ""),
                        v.get("steps_std", ""),
                        t.get("tolerance_mean", ""),
                        t.get("tolerance_std", ""),
                        v.get("episodes", ""),
                        t.get("episodes", ""),
                        _rel(r["run_dir"], out),
                    ]
                    + [
                        ((e.get("tolerances") or {}).get(label) or {}).get(f"tolerance_{x}", "")
                        for _, label in REFERENCE_TOLERANCES
                        for x in ("mean", "std")
                    ]
                )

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
                w.writerow(
                    [
                        m,
                        len(v["curve_seeds"]),
                        min(v["env_steps"]) if v["env_steps"] else "",
                        "" if v["crossing"] is None else int(round(v["crossing"])),
                        int(PAPER_CROSSINGS[m]) if m in PAPER_CROSSINGS else "",
                    ]
                )

    atomic_write(out / "thresholds.csv", thr_csv)

    def tab_csv(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                [
                    "mode",
                    "seeds_evaluated",
                    "reward_mean",
                    "reward_std",
                    "steps_mean",
                    "steps_std",
                    "tolerance_mean",
                    "tolerance_std",
                    "paper_reward_mean",
                    "paper_reward_std",
                    "paper_steps_mean",
                    "paper_steps_std",
                    "paper_tolerance_mean",
                    "paper_tolerance_std",
                ]
                + [f"{key}_{x}" for key, _ in REFERENCE_TOLERANCES for x in ("mean", "std")]
            )
            for m in MODES:
                v = modes.get(m, {})
                ours = [x for k in ("reward", "steps", "tolerance") for x in (v.get(k) or ("", ""))]
                ref = [x for key, _ in REFERENCE_TOLERANCES for x in (v.get(key) or ("", ""))]
                w.writerow(
                    [m, len(v.get("evaluated_seeds", []))] + ours + [x for p in PAPER_TABLE_VI[m] for x in p] + ref
                )

    atomic_write(out / "table_vi.csv", tab_csv)

    summary = {
        "created": _now(),
        "threshold": threshold,
        "runs": _rel(data["runs"], out),  # as sweep.json has it: the folder travels with its results
        "modes": {
            m: {
                k: v[k]
                for k in (
                    "seeds",
                    "curve_seeds",
                    "crossing",
                    "max_mean",
                    "evaluated_seeds",
                    "reward",
                    "steps",
                    "tolerance",
                    *(k for k, _ in REFERENCE_TOLERANCES),
                    "iterations",
                    "env_steps",
                )
            }
            | {"seed_crossings": {str(s): c for s, c in v["seed_crossings"].items()}}
            for m, v in modes.items()
        },
        "paper": {
            "table_vi": PAPER_TABLE_VI,
            "crossings": PAPER_CROSSINGS,
            "seeds": PAPER_SEEDS,
            "env_steps": PAPER_STEPS,
            "episodes": PAPER_EPISODES,
        },
    }
    _write_json(out / "summary.json", summary)
    readme = render_readme(out, data, modes, thr_md, tab_md, threshold)
    _write_text(out / "README.md", readme)
    print(f"aggregate: {out} (fig5.png, thresholds.md, table_vi.md, per_seed.csv, README.md)", flush=True)
    print(thr_md, flush=True)
    print(tab_md, flush=True)
    return out / "README.md"
