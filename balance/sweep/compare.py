"""Sweeps side by side (``python -m balance.sweep compare sweeps=[A,B] out=DIR``): an ablation is a sweep of its
own (a training setting that differs is a protocol change, refused inside one sweep), and this draws their Fig. 5
curves in one figure and puts their crossings and Table VI rows next to each other. It reads each sweep as
``aggregate`` does (run dirs, else records) and writes only into ``out``:

* ``fig5_compare.png``: seed mean ± 1 std per (sweep, mode); a colour per mode, a line style per sweep;
* ``compare.md``: the sweeps (folder, label, the training settings each set), the 800-reward crossings and Table VI
  per mode, one row per sweep, beside the paper's numbers;
* ``compare.csv`` (the same numbers, one row per mode and sweep) and ``compare.json`` (the command's inputs).
"""

from __future__ import annotations

import csv
from pathlib import Path

from ..modes import MODES
from ..runs import UsageError, atomic_write
from .aggregation import MODE_COLORS, collect, steps_axis, summarize
from .common import (
    MANIFEST,
    PAPER_CROSSINGS,
    PAPER_SEEDS,
    PAPER_TABLE_VI,
    REFERENCE_TOLERANCES,
    THRESHOLD,
    _now,
    _rel,
    _shown,
    _write_json,
    _write_text,
)
from .manifest import Manifest
from .report import _paper_pm, crossing_cells, table_vi_cells

#: one line style per sweep, in the order given (at most this many sweeps)
LINE_STYLES = ("-", "--", ":", "-.")


def _settings(out: Path) -> list[str]:
    """The train.py settings a sweep set (its recorded overrides), e.g. ``schedule=fixed``."""
    return list((Manifest(out).data.get("train_overrides") or {}).values())


def load(sweeps: list[Path], labels: list[str] | None, modes: list[str] | None, threshold: float) -> list[dict]:
    """Each sweep as ``{"label", "out", "settings", "modes"}`` (``modes``: :func:`summarize`'s per-mode numbers of
    the modes asked for); one :class:`UsageError` line for a folder that is not a sweep or labels that do not
    match."""
    if len(sweeps) < 2:
        raise UsageError(f"compare needs at least two sweep folders: sweeps=[A,B,...] (got {len(sweeps)})")
    if len(sweeps) > len(LINE_STYLES):
        raise UsageError(f"compare draws at most {len(LINE_STYLES)} sweeps (got {len(sweeps)})")
    resolved = [Path(s).resolve() for s in sweeps]
    if len(set(resolved)) != len(resolved):
        raise UsageError(f"sweeps= names a folder twice: {', '.join(map(str, sweeps))}")
    if labels is not None and len(labels) != len(sweeps):
        raise UsageError(f"labels= has {len(labels)} labels for {len(sweeps)} sweeps; give one per sweep")
    labels = labels or [p.name for p in resolved]
    odd = [x for x in labels if not x.strip() or set(x) & set("'\"[]")]
    if odd:
        raise UsageError(f"label {odd[0]!r} is not allowed; a label is non-empty text without quotes or brackets")
    if len(set(labels)) != len(labels):
        raise UsageError(f"labels {labels} are not distinct; give labels=[...] to tell the sweeps apart")
    entries = []
    for path, label in zip(resolved, labels):
        if not (path / MANIFEST).is_file():
            raise UsageError(f"{path} is not a sweep folder (no {MANIFEST}); sweeps= takes the out= of sweeps")
        seeds = [r for r in collect(path)["seeds"] if modes is None or r["mode"] in modes]
        entries.append({"label": label, "out": path, "settings": _settings(path), "modes": summarize(seeds, threshold)})
    if not any(e["modes"] for e in entries):
        raise UsageError(f"none of the sweeps has runs of {', '.join(modes or MODES)}")
    return entries


def plot(entries: list[dict], path: Path, threshold: float = THRESHOLD) -> None:
    """Fig. 5 of several sweeps in one axes: a colour per mode (as in ``fig5.png``), a line style per sweep."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    grids = [float(v["grid"][-1]) for e in entries for v in e["modes"].values() if len(v["grid"])]
    xmax = max(grids, default=1.0)
    scale, unit = steps_axis(xmax)
    fig, ax = plt.subplots(figsize=(8, 5), dpi=120)
    for e, ls in zip(entries, LINE_STYLES):
        for m, v in e["modes"].items():
            if not len(v["grid"]):
                continue
            x = v["grid"] / scale
            label = f"{m}, {e['label']} ({len(v['curve_seeds'])} seeds)"
            ax.plot(x, v["mean"], color=MODE_COLORS[m], ls=ls, lw=1.6, label=label)
            ax.fill_between(x, v["mean"] - v["std"], v["mean"] + v["std"], color=MODE_COLORS[m], alpha=0.12, lw=0)
    ax.axhline(threshold, color="k", ls="--", lw=1, label=f"{threshold:g}")
    shown = {m for e in entries for m in e["modes"]}
    for m, xc in PAPER_CROSSINGS.items():
        if m in shown and xc <= xmax:
            ax.plot([xc / scale], [threshold], marker="x", color=MODE_COLORS[m], ms=9, mew=2, ls="none")
    ax.set_xlabel(unit)
    ax.set_ylabel("mean episode reward (training, last 100 episodes)")
    ax.set_title(" vs ".join(e["label"] for e in entries) + ": seed mean ± 1 std (x: the paper's crossing)")
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", fontsize=7)
    fig.tight_layout()
    atomic_write(path, lambda tmp: fig.savefig(tmp, format="png"))
    plt.close(fig)


def _row_modes(entries: list[dict]) -> list[str]:
    return [m for m in MODES if any(m in e["modes"] for e in entries)]


def render(entries: list[dict], out: Path, threshold: float, command: str) -> str:
    """``compare.md``: the sweeps, then per mode a row per sweep of the crossings and of Table VI."""
    L = [f"# Sweeps compared: {' vs '.join(e['label'] for e in entries)}\n"]
    a = L.append
    a(f"Generated by `balance.sweep compare` on {_now()}; refresh with\n\n```\n{command}\n```\n")
    a("| Sweep | Folder | Training settings it set |")
    a("|---|---|---|")
    for e in entries:
        a(f"| {e['label']} | `{_rel(e['out'], out)}` | {', '.join(f'`{s}`' for s in e['settings']) or 'none'} |")
    a("\n![Fig. 5, the sweeps in one figure](fig5_compare.png)\n")
    a(f"## First crossing of {threshold:g} (seed-mean training reward)\n")
    a("| Control mode | Sweep | Seeds | Env steps per seed | First crossing | Paper | Per-seed crossings |")
    a("|---|---|---|---|---|---|---|")
    for m in _row_modes(entries):
        paper = f"≈ {PAPER_CROSSINGS[m] / 1e6:.0f} M" if m in PAPER_CROSSINGS else "not stated"
        for e in entries:
            v = e["modes"].get(m)
            if v is None:
                a(f"| {m} | {e['label']} | – | not run | – | {paper} | – |")
                continue
            trained, cross, per = crossing_cells(v)
            a(f"| {m} | {e['label']} | {len(v['curve_seeds'])} | {trained} | {cross} | {paper} | {per} |")
    refs = " | ".join(f"Tolerance [N], {label}" for _, label in REFERENCE_TOLERANCES)
    a("\n## Table VI (evaluated seeds' mean ± std)\n")
    a(
        f"| Control mode | Sweep | Seeds evaluated | Reward | Steps | Tolerance [N], ours | {refs} | Tolerance [N] (paper) |"
    )
    a("|---|---|---|---|---|---|" + "---|" * len(REFERENCE_TOLERANCES) + "---|")
    for m in _row_modes(entries):
        for e in entries:
            n, cells = table_vi_cells(e["modes"].get(m))
            a(f"| {m} | {e['label']} | {n} | " + " | ".join(cells) + " | – |")
        p = PAPER_TABLE_VI[m]
        a(
            f"| {m} | paper | {PAPER_SEEDS} | {_paper_pm(p[0])} | {_paper_pm(p[1])} | "
            + "– | " * (1 + len(REFERENCE_TOLERANCES))
            + f"{_paper_pm(p[2])} |"
        )
    a(
        "\nEach sweep's own `README.md` says how it was trained and evaluated (cards, episodes, protocols); the "
        "numbers here are those of its `table_vi.md` and `thresholds.md`, restricted to the modes compared."
    )
    return "\n".join(L) + "\n"


def _csv(entries: list[dict], path: Path) -> None:
    keys = ["reward", "steps", "tolerance", *(k for k, _ in REFERENCE_TOLERANCES)]

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(
                ["mode", "sweep", "seeds", "env_steps_trained_max", "crossing_env_steps", "max_mean_reward"]
                + [f"{k}_{x}" for k in keys for x in ("mean", "std")]
            )
            for m in _row_modes(entries):
                for e in entries:
                    v = e["modes"].get(m)
                    if v is None:
                        continue
                    w.writerow(
                        [
                            m,
                            e["label"],
                            len(v["curve_seeds"]),
                            max(v["env_steps"]) if v["env_steps"] else "",
                            "" if v["crossing"] is None else int(round(v["crossing"])),
                            "" if v["max_mean"] is None else f"{v['max_mean'][0]:.6g}",
                        ]
                        + [x for k in keys for x in (v.get(k) or ("", ""))]
                    )

    atomic_write(path, write)


def _list_arg(key: str, items: list[str]) -> str:
    """``key=[a,b]`` as one shell word: an item with a space or a comma in double quotes, the word then in single
    quotes (labels cannot hold quotes or brackets: :func:`load`)."""
    if not any(set(i) & set(" ,") for i in items):
        return f"{key}=[{','.join(items)}]"
    return f"'{key}=[" + ",".join(f'"{i}"' if set(i) & set(" ,") else i for i in items) + "]'"


def compare(
    sweeps: list[Path], out: Path, labels: list[str] | None = None, modes: list[str] | None = None, threshold=THRESHOLD
) -> Path:
    """Write ``fig5_compare.png``, ``compare.md``, ``compare.csv`` and ``compare.json`` into ``out``; returns
    ``out/compare.md``. ``out`` may not be one of the sweeps or hold a sweep of its own."""
    out = Path(out).resolve()
    if (out / MANIFEST).exists():
        raise UsageError(f"out={out} is a sweep folder; give compare a folder of its own (e.g. results/<ablation>)")
    entries = load(sweeps, labels, modes, threshold)
    parts = ["python -m balance.sweep compare", _list_arg("sweeps", [_shown(e["out"]) for e in entries])]
    parts += [_list_arg("labels", [e["label"] for e in entries])] if labels else []
    parts += [_list_arg("modes", modes)] if modes else []
    parts += [f"threshold={threshold:g}"] if threshold != THRESHOLD else []
    command = " ".join(parts + [f"out={_shown(out)}"])
    out.mkdir(parents=True, exist_ok=True)
    plot(entries, out / "fig5_compare.png", threshold)
    md = render(entries, out, threshold, command)
    _write_text(out / "compare.md", md)
    _csv(entries, out / "compare.csv")
    _write_json(
        out / "compare.json",
        {
            "created": _now(),
            "command": command,
            "threshold": threshold,
            "sweeps": [
                {"label": e["label"], "folder": _rel(e["out"], out), "settings": e["settings"]} for e in entries
            ],
        },
    )
    print(f"compare: {out} (fig5_compare.png, compare.md, compare.csv)", flush=True)
    print(md, flush=True)
    return out / "compare.md"
