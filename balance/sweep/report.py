"""The markdown of a sweep: the threshold-crossing table, Table VI beside the paper's numbers, and the README of the
out folder (protocol actually run, figure, tables, per-seed values, what was not run); pure rendering of what
:mod:`balance.sweep.aggregation` computed."""

from __future__ import annotations

import datetime
from pathlib import Path

from ..modes import MODES
from .common import (
    EVAL_DIR,
    KEPT,
    MANIFEST,
    PAPER_CROSSINGS,
    PAPER_EPISODES,
    PAPER_SEEDS,
    PAPER_STEPS,
    PAPER_TABLE_VI,
    RECORDS,
    REFERENCE_TOLERANCES,
    THRESHOLD,
    _now,
    _rel,
    _shown,
)
from .manifest import Manifest


# ---------------------------------------------------------------------------------------------------- cells
def _hms(seconds: float) -> str:
    return str(datetime.timedelta(seconds=int(round(max(0.0, seconds)))))


def _uncommitted(git: dict) -> str:
    """`` + uncommitted changes to <files>`` for a chunk's dirty provenance (``git_version``), else ``""``."""
    if not git.get("dirty"):
        return ""
    changed = git.get("changed") or []  # an older manifest names none
    return " + uncommitted changes" + (f" to {', '.join(f'`{c}`' for c in changed)}" if changed else "")


def _steps(x) -> str:
    if x is None:
        return "–"
    return f"{x / 1e6:.1f} M" if x >= 1e5 else f"{x:,.0f}"


def _unrecorded(chunks: list[dict], now: dict) -> list[tuple[tuple[str, int, int], list[int]]]:
    """The iterations ``[lo, hi)`` of each seed (``now``: (mode, seed) -> its iterations) that no training chunk
    covers (a chunk covers ``from_iteration`` up to what it ``reached``, or to its ``to_iteration`` where it did not
    record that), the seeds with the same gap together: ``[((mode, lo, hi), [seeds])]``."""
    gaps: dict[tuple[str, int, int], list[int]] = {}
    for (mode, seed), its in sorted(now.items()):
        spans = sorted(
            (int(c["from_iteration"]), int((c.get("reached") or {}).get(f"s{seed}", int(c["to_iteration"]) + 1)))
            for c in chunks
            if c["mode"] == mode and seed in c["seeds"]
        )
        at = 0
        for lo, hi in [*spans, (its, its)]:
            if min(lo, its) > at:
                gaps.setdefault((mode, at, min(lo, its)), []).append(seed)
            at = max(at, hi)
            if at >= its:
                break
    return list(gaps.items())


def _crossing_cell(c, has_curve: bool) -> str:
    """A seed's threshold crossing: where it was, 'not reached', or 'not trained' (no logged iteration yet)."""
    if c is not None:
        return _steps(c)
    return "not reached" if has_curve else "not trained"


def _pm(ms, digits: int = 0) -> str:
    return "–" if ms is None else f"{ms[0]:.{digits}f} ± {ms[1]:.{digits}f}"


def _paper_pm(p) -> str:
    return f"{p[0]} ± {p[1]}"


def crossing_cells(v: dict) -> tuple[str, str, str]:
    """A mode's cells in a crossing table (``v``: :func:`balance.sweep.summarize`'s entry): the env steps trained per
    seed, the seed mean's first crossing (or its best), and each seed's crossing."""
    if v["crossing"] is not None:
        cross = _steps(v["crossing"])
    elif v["max_mean"] is not None:
        cross = f"not reached (max {v['max_mean'][0]:.0f} at {_steps(v['max_mean'][1])})"
    else:
        cross = "no curve yet"
    es = v["env_steps"]
    trained = "–" if not es else (_steps(es[0]) if len(es) == 1 else f"{_steps(es[0])} – {_steps(es[-1])}")
    per = ", ".join(f"s{s}: {_crossing_cell(c, s in v['curve_seeds'])}" for s, c in v["seed_crossings"].items())
    return trained, cross, per


def table_vi_cells(v: dict | None) -> tuple[str, list[str]]:
    """A mode's cells in a Table VI (``v``: :func:`balance.sweep.summarize`'s entry, None: not run): the number of
    seeds evaluated, then reward, steps, our tolerance and the reference protocol's (:data:`REFERENCE_TOLERANCES`)."""
    k = 3 + len(REFERENCE_TOLERANCES)
    if v is None:
        return "–", ["not run"] * k
    if not v["evaluated_seeds"]:
        return "0", ["not evaluated"] * k
    cells = [_pm(v["reward"]), _pm(v["steps"]), _pm(v["tolerance"])] + [
        _pm(v.get(key)) for key, _ in REFERENCE_TOLERANCES
    ]
    return str(len(v["evaluated_seeds"])), cells


# ---------------------------------------------------------------------------------------------------- tables
def threshold_table(modes: dict, threshold: float = THRESHOLD) -> str:
    lines = [
        f"| Control mode | Seeds | Env steps per seed | First crossing of {threshold:g} (seed mean) | Paper | "
        "Per-seed crossings |",
        "|---|---|---|---|---|---|",
    ]
    for m in MODES:
        paper = f"≈ {PAPER_CROSSINGS[m] / 1e6:.0f} M" if m in PAPER_CROSSINGS else "not stated"
        if m not in modes:
            lines.append(f"| {m} | – | not run | – | {paper} | – |")
            continue
        v = modes[m]
        trained, ours, per = crossing_cells(v)
        lines.append(f"| {m} | {len(v['curve_seeds'])} | {trained} | {ours} | {paper} | {per} |")
    return "\n".join(lines)


def table_vi(modes: dict) -> str:
    """Table VI beside the paper's: reward, steps, and the tolerance by our protocol and by the reference code's
    (``reference 1/120 s`` and ``1/60 s``: balance.evaluation), next to the paper's tolerance column; ``–`` where a
    seed's evaluation did not run that protocol."""
    refs = " | ".join(f"Tolerance [N], {label}" for _, label in REFERENCE_TOLERANCES)
    lines = [
        "| Control mode | Seeds | Reward | Reward (paper) | Steps | Steps (paper) | Tolerance [N], ours | "
        f"{refs} | Tolerance [N] (paper) |",
        "|---|---|---|---|---|---|---|" + "---|" * len(REFERENCE_TOLERANCES) + "---|",
    ]
    for m in MODES:
        p = PAPER_TABLE_VI[m]
        n, ours = table_vi_cells(modes.get(m))
        lines.append(
            f"| {m} | {n} | {ours[0]} | {_paper_pm(p[0])} | {ours[1]} | {_paper_pm(p[1])} | "
            + " | ".join(ours[2:])
            + f" | {_paper_pm(p[2])} |"
        )
    return "\n".join(lines)


# ---------------------------------------------------------------------------------------------------- README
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
    a(
        f"Generated by `balance.sweep` on {_now()} from the runs in `{_rel(data['runs'], out)}`"
        + (f" (manifest `{MANIFEST}`)." if man.exists else " (no manifest: run folders scanned).")
    )
    if man.exists:
        a(
            "Refresh with `python -m balance.sweep aggregate out=<this folder>`; continue or extend with the command "
            "below (finished runs are skipped, unfinished ones resume from their latest checkpoint, a larger "
            "`max_iterations=` continues finished ones).\n"
        )
        a("```\n" + "\n".join(_command_lines(man)) + "\n```\n")
    else:
        a(f"Refresh with `python -m balance.sweep aggregate out=<this folder> runs={_shown(data['runs'])}`.\n")

    # ---------------- protocol
    a("## Protocol actually run\n")
    reward = cfg.get("reward", "?")
    reward_note = (
        (
            "`reward=reference`: the sum the reference code computed, `(1 − 20θ²) − (1 − proj) − "
            "‖v_board‖ + D` (board *linear* speed, raw foot distance): the reward behind the paper's Fig. 5 "
            "and Table VI (reference_implementation.md §7)"
        )
        if reward == "reference"
        else (
            f"`reward={reward}` (**not** the reference reward behind the paper's numbers; rewards are not comparable "
            "with the paper's)"
        )
    )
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
        a(
            f"| {m} | {', '.join(map(str, v['seeds']))} | {it_s} | {es_s} | {', '.join(map(str, envs)) or '–'} | "
            f"{', '.join(map(str, v['evaluated_seeds'])) or 'none'} |"
        )
    a("")
    if cfg:
        keys = [
            "board_attach",
            "randomize",
            "num_steps_per_env",
            "mini_batch_size",
            "num_mini_batches",
            "learning_rate",
            "schedule",
            "desired_kl",
            "num_learning_epochs",
            "max_episode_length",
        ]
        a(
            "* **Training config** ("
            + _rel(first["run_dir"] / "config.yaml", out)
            + "): "
            + ", ".join(f"`{k}={cfg.get(k)}`" for k in keys if k in cfg)
            + (f", `scene.substeps={cfg['scene'].get('substeps')}`" if isinstance(cfg.get("scene"), dict) else "")
            + "; the rest as in `configs/` (PPO per Table II)."
            + (
                " The seeds of a mode trained together in one seed-batched simulation (each seed its own PPO, "
                "`balance/batched.py`)."
                if d.get("chunks")
                else ""
            )
        )
    chunks = d.get("chunks") or []
    if chunks:
        cards = {}
        for c in chunks:
            key = (c.get("card"), c.get("device"))
            x = cards.setdefault(key, {"wall": 0.0, "modes": set(), "commits": set()})
            x["wall"] += float(c.get("wall_time_s") or 0.0)
            x["modes"].add(c["mode"])
            g = c.get("git") or {}
            x["commits"].add(f"{g.get('commit')}{_uncommitted(g)}")
        a(
            "* **Training hardware**: "
            + "; ".join(
                f"{card} (`{dev}`), {', '.join(m for m in MODES if m in x['modes'])}, {_hms(x['wall'])} wall in "
                f"total, code {', '.join(sorted(x['commits']))}"
                for (card, dev), x in cards.items()
            )
            + "."
        )
        unfinished = [c for c in chunks if not c.get("finished")]
        if unfinished:
            a(
                f"* {len(unfinished)} training chunk(s) were interrupted (resumed later from the latest checkpoint "
                "where the tables say so)."
            )
        restarted = [c for c in chunks if c.get("worlds_restored") is False]
        if restarted:
            per_it = {(c["mode"], c["from_iteration"]) for c in restarted}
            a(
                "* Resumed without the worlds' state beside the checkpoint (every world started a new episode, so the "
                "curves dip there and the survivors' synchronized time-outs can read as a mean of 1000 for a moment): "
                + "; ".join(f"{m} at iteration {it}" for m, it in sorted(per_it))
                + "."
            )
        now = {(r["mode"], r["seed"]): r["iterations"] for r in seeds}
        lost = [
            c
            for c in chunks
            if any(now.get((c["mode"], int(k[1:])), 0) < int(v) for k, v in (c.get("reached") or {}).items())
        ]
        if lost:
            a(
                f"* {len(lost)} training chunk(s) are lost (their checkpoints did not survive; the seeds stand at fewer "
                "iterations than these chunks reached and train again from there): "
                + "; ".join(
                    f"{c['mode']} s{', s'.join(map(str, c['seeds']))}, iterations {c['from_iteration']}–"
                    f"{min(c['reached'].values()) - 1}, {_hms(float(c.get('wall_time_s') or 0))} on {c.get('card')}"
                    for c in lost
                )
                + ". The hardware line counts them."
            )
        gaps = _unrecorded(chunks, now)
        if gaps:
            a(
                "* Training that no chunk of this manifest records (trained before it or by another sweep folder; "
                "its wall time and card are not in the hardware line): "
                + "; ".join(f"{m} s{', s'.join(map(str, ss))}, iterations {lo}–{hi - 1}" for (m, lo, hi), ss in gaps)
                + "."
            )
    else:
        a("* **Training hardware**: not recorded (the runs were not trained by this sweep).")
    if ev:
        v, t = ev.get("validation") or {}, ev.get("tolerance") or {}
        evs = d.get("evaluations") or []
        ecards = sorted({f"{e.get('card')} (`{e.get('device')}`)" for e in evs}) or [f"`{ev.get('device')}`"]
        a(
            f"* **Evaluation** (play.py's protocol, `balance/evaluation.py`, of each seed's final checkpoint): "
            f"{v.get('episodes', 0)} validation episodes (≤ {v.get('max_episode_length', '?')} steps) and "
            f"{t.get('episodes', 0)} disturbance episodes per seed, deterministic policy, randomization "
            f"{'on' if ev.get('randomize') else 'off'}, sampling `{ev.get('sampling')}`; pushes at the torso COM every "
            f"{t.get('push_interval_steps', '?')} steps (+{t.get('push_increment_n', '?')} N each), "
            f"`push_dir={t.get('push_dir', '?')}`, lasting {t.get('push_duration_steps', '?')} control step(s); "
            f'tolerance = the last force survived ("ours"); the "reference" columns are the reference code\'s test on '
            f"the same policy (– where an evaluation did not run it): 3-D pushes of 1/120 s or 1/60 s, counted as the "
            f"next force after the last one applied (`push_protocol=reference`). On {', '.join(ecards)}."
        )
    a(
        "* **Statistics**: Table VI cells are the mean ± std over seeds of each seed's eval.json means; the curves "
        "are each seed's `metrics.csv` `mean_reward` (rsl-rl's mean over the last 100 finished training episodes) "
        "interpolated onto the union of the seeds' env steps within the range all seeds cover, then mean ± std over "
        "seeds. Every std here is the population std (ddof=0).\n"
    )

    # ---------------- figure and tables
    a("## Fig. 5: training curves\n")
    a("![Fig. 5 reproduction](fig5.png)\n")
    a(
        f"Paper (Fig. 5, 5 seeds, 300 M steps): PLS-R crosses {threshold:g} at ≈140 M steps, PLS-RP at ≈210 M; the "
        "parallel modes (PLS-R, PLS-RP, PA) end well above the others, with low seed variance; FL and PL are poor and "
        "vary much across seeds. Curve data: `fig5_curves.csv` (seed mean and std), `curves_per_seed.csv` (every "
        "seed).\n"
    )
    a(f"## Threshold crossings ({threshold:g} reward)\n")
    a(thr_md + "\n")
    a(
        '"not reached" gives the highest seed-mean reward of the curve and where it was. The paper states only the '
        "crossings of PLS-R and PLS-RP.\n"
    )
    a("## Table VI: evaluation of the final policies\n")
    a(tab_md + "\n")
    a(
        "Paper: 2048 validation episodes (≤ 16 s), tolerance to a push at the root in a random direction growing by "
        "10 N every 2 s, mean ± std over 5 seeds. Per-seed values: `per_seed.csv`.\n"
    )
    a("### Per seed\n")
    a("| Control mode | Seed | Iterations | Env steps | Crossing | Reward | Steps | Tolerance [N] |")
    a("|---|---|---|---|---|---|---|---|")
    for r in seeds:
        e = r["eval"] or {}
        v, t = e.get("validation") or {}, e.get("tolerance") or {}
        c = modes[r["mode"]]["seed_crossings"].get(r["seed"])

        def cell(dct, k):
            return "–" if dct.get(f"{k}_mean") is None else f"{dct[f'{k}_mean']:.0f} ± {dct[f'{k}_std']:.0f}"

        a(
            f"| {r['mode']} | {r['seed']} | {r['iterations']} | {_steps(r['env_steps'])} | "
            f"{_crossing_cell(c, len(r['x']) > 0)} | {cell(v, 'reward')} | {cell(v, 'steps')} | "
            f"{cell(t, 'tolerance')} |"
        )
    a("")

    # ---------------- not run
    a("## What was not run, and differences from the paper\n")
    notes = []
    missing = [m for m in MODES if m not in modes]
    if missing:
        notes.append(f'Modes not run: {", ".join(missing)} (their rows say "not run").')
    for m, v in modes.items():
        n = len(v["seeds"])
        if n < PAPER_SEEDS:
            notes.append(f"{m}: {n} seed(s), the paper averages {PAPER_SEEDS}.")
        es = v["env_steps"]
        if not es:
            notes.append(f"{m}: no checkpoint yet.")
        elif es[0] < 0.98 * PAPER_STEPS:
            notes.append(
                f"{m}: trained {_steps(es[0])}"
                + (f" – {_steps(es[-1])}" if len(es) > 1 else "")
                + f" env steps per seed, the paper {_steps(PAPER_STEPS)}; the final policies and curves are "
                "those of shorter training."
            )
        not_eval = [s for s in v["seeds"] if s not in v["evaluated_seeds"]]
        if not_eval:
            notes.append(
                f"{m}: seed(s) {', '.join(map(str, not_eval))} not evaluated at their final checkpoint "
                "(unfinished, or the evaluation has not run yet); Table VI uses the evaluated seeds only."
            )
    unfinished = [
        f"{r['mode']} s{r['seed']} ({r['iterations']} of {r['target']} iterations)"
        for r in seeds
        if r["target"] and r["iterations"] < r["target"]
    ]
    if unfinished:
        notes.append(f"Unfinished runs: {', '.join(unfinished)}; rerun the sweep command to continue them.")
    if ev:
        v, t = ev.get("validation") or {}, ev.get("tolerance") or {}
        if (v.get("episodes") or 0) < PAPER_EPISODES or (t.get("episodes") or 0) < PAPER_EPISODES:
            notes.append(
                f"Evaluation: {v.get('episodes', 0)} validation and {t.get('episodes', 0)} tolerance "
                f"episodes per seed, the paper {PAPER_EPISODES}."
            )
        if t.get("push_dir") == "horizontal":
            notes.append(
                "Tolerance pushes of our protocol are horizontal (the reference protocol's are 3-D; the paper says "
                'only "a random direction").'
            )
    rec = [f"{r['mode']} s{r['seed']}" for r in seeds if r.get("record_only")]
    if rec:
        notes.append(
            f"Known from their records only (`{RECORDS}/`: config, curve, evaluation): {', '.join(rec)}; "
            "their run dirs and checkpoints are not here, so they cannot be trained further (a larger "
            "`max_iterations=` is refused for them) nor evaluated again."
        )
    kept = [f"{r['mode']} s{r['seed']}" for r in seeds if r.get("kept_only")]
    if kept:
        notes.append(
            f"Known from their kept checkpoints only (`{KEPT}/`: the latest checkpoint, config, curve): "
            f"{', '.join(kept)}; the sweep command puts them back into the runs folder and resumes them."
        )
    if reward != "reference":
        notes.append(f"Reward `{reward}` instead of `reference`: the numbers cannot be compared with the paper's.")
    if cfg.get("board_attach") not in (None, "right_foot"):
        notes.append(
            f"`board_attach={cfg.get('board_attach')}`; the paper's numbers come from the reference code, "
            "which welds the right foot to the board (`right_foot`)."
        )
    notes.append(
        "Physics: Newton (MuJoCo Warp solver) instead of Isaac Gym (PhysX), rsl-rl's PPO instead of "
        "rl_games', with this port's asset fixes (docs/scene.md); the paper's numbers are not expected to match "
        "to the digit."
    )
    for n in notes:
        a(f"* {n}")
    a("")
    a("## Files\n")
    a(
        "`fig5.png`, `fig5_curves.csv` (seed mean/std per env step), `curves_per_seed.csv`, `thresholds.md`/`.csv`, "
        "`table_vi.md`/`.csv`, `per_seed.csv`, `summary.json`"
        + (f", `{MANIFEST}` (the sweep's state: settings, members, training chunks, evaluations)" if man.exists else "")
        + f"; each run's `metrics.csv`, checkpoints and `{EVAL_DIR}/eval.json` under `{_rel(data['runs'], out)}`"
        + (
            f" (not kept in git), the record of every finished, evaluated run (its config, curve and evaluation, "
            f"what these tables need) under `{RECORDS}/<mode>/s<seed>/`, and the latest checkpoint of every run not "
            f"yet recorded (with the optimizer state, what resuming needs), its config and curve under "
            f"`{KEPT}/<mode>/s<seed>/`"
            if man.exists
            else ""
        )
        + ".\n"
    )
    return "\n".join(L)
