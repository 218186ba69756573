"""Running a sweep: every seed of a mode brought to its target in training chunks (fresh seeds in one seed-batched
simulation, resumed seeds in batches of one starting checkpoint) within the command's time budget, each recorded in
the manifest with its card and code version; then play.py's evaluation of every final policy (:func:`run_sweep`);
and the ``status`` command."""

from __future__ import annotations

import gc
import os
import platform
import subprocess
import time
from dataclasses import asdict
from pathlib import Path

from ..runs import REPO_ROOT, UsageError
from .aggregation import aggregate
from .common import EVAL_DIR, EVAL_EXCLUDED, FREE_KEYS, MANIFEST, _now, _rel, _write_json
from .manifest import (
    Manifest,
    keep_checkpoint,
    kept_dir_of,
    latest_iteration,
    restore_kept,
    run_dir_of,
    run_state,
    write_record,
)
from .options import Args
from .plan import Settings, eval_options, resolve_settings
from .report import _steps


# ---------------------------------------------------------------------------------------------------- provenance
def git_version(exclude: Path | None = None, root: Path = REPO_ROOT) -> dict:
    """The code's commit, whether tracked files differ from it and which (``changed``: their paths, at most
    :data:`CHANGED_LISTED`). Neither ``exclude`` (the sweep's ``out`` folder, which the sweep itself rewrites before
    each chunk) nor ``results/`` (the experiments' outputs, not code) counts as a change to the code."""

    def git(*a):
        try:
            return subprocess.run(
                ["git", "-C", str(root), *a], capture_output=True, text=True, timeout=20
            ).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "--short=12", "HEAD")
    paths = ["--", ".", ":(exclude)results"]
    if exclude is not None:
        try:
            rel = Path(exclude).resolve().relative_to(Path(root).resolve())
            paths.append(f":(exclude){rel.as_posix()}")
        except ValueError:  # outside the repository: it cannot make it dirty
            pass
    changed = sorted(git("diff", "--name-only", "HEAD", *paths).splitlines())  # staged or not, against the commit
    return {"commit": commit or None, "dirty": bool(changed), "changed": changed[:CHANGED_LISTED]}


CHANGED_LISTED = 20  # at most this many changed files are named in a chunk's provenance (the first, sorted)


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


# ---------------------------------------------------------------------------------------------------- running
def _describe(st: dict, evaluate: bool) -> str:
    if st["iteration"] is None:
        return f"new (target {st['target']} it)"
    if st["kept_only"]:
        return f"at model_{st['iteration']}.pt of {st['target']} it, kept in {st['source']} (the next run resumes it)"
    if st["record_only"]:
        if not st["checkpoint"].is_file():
            s = f"trained ({st['iterations']} it)" + (", evaluated" if st["evaluated"] or not evaluate else "")
            return s + " (its record only: no checkpoint)"
        s = f"trained ({st['iterations']} it)"
        if evaluate:
            s += ", evaluated" if st["evaluated"] else ", to evaluate"
        return s + " (its record and final weights only)"
    if not st["finished"]:
        return f"at model_{st['iteration']}.pt of {st['target']} it, to resume"
    s = f"trained ({st['iterations']} it)"
    if evaluate:
        s += ", evaluated" if st["evaluated"] else ", to evaluate"
    return s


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
    from .. import batched, train_config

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
        chunk = {
            "mode": mode,
            "seeds": seeds,
            "from_iteration": start,
            "to_iteration": target - 1,
            "kind": "fresh" if start == 0 else "resume",
            "device": device,
            "card": card,
            "num_envs_per_seed": int(st.configs[mode]["num_envs"]),
            "started": _now(),
            "finished": False,
            "git": git_version(exclude=st.out),
        }
        man.data["chunks"].append(chunk)
        man.save()
        t0 = time.time()
        try:
            if start == 0:
                over = list(st.train_overrides.values()) + [
                    f"max_iterations={target}",
                    f"device={device}",
                    f"mode={mode}",
                    f"seeds=[{','.join(map(str, seeds))}]",
                    f"run_dir={st.runs / mode}",
                ]
                batched.run_batched(train_config.compose(over), over, stop_at=budget.stop_at)
            else:
                over = free + [f"max_iterations={target}", f"device={device}"]
                batched.resume_batched(
                    [run_dir_of(st.runs, mode, s) for s in seeds],
                    over,
                    stop_at=budget.stop_at,
                    on_resume=lambda why, chunk=chunk: _worlds_restored(chunk, why, man),
                )
        finally:
            chunk["wall_time_s"] = round(time.time() - t0, 1)
            reached = {s: latest_iteration(run_dir_of(st.runs, mode, s)) for s in seeds}
            chunk["reached"] = {f"s{s}": 0 if it is None else it + 1 for s, it in reached.items()}
            chunk["finished"] = all(v >= target for v in chunk["reached"].values())
            man.save()
            for s in seeds:  # the sweep folder alone can continue each run (until its record holds the weights)
                keep_checkpoint(st.out, mode, s, run_dir_of(st.runs, mode, s))
            _release(device)
    return all(run_state(st.runs, mode, s, st.targets[(mode, s)], out=st.out)["finished"] for s in st.plan[mode])


def _worlds_restored(chunk: dict, why: dict, man: Manifest) -> None:
    """Record in a resume's ``chunk`` whether every seed went on with its worlds' state (an exact continuation) and,
    where not, why its worlds started from a reset (:meth:`balance.runner.BalanceRunner.load_continuation`)."""
    chunk["worlds_restored"] = not any(why.values())
    reset = {f"s{s}": w for s, w in sorted(why.items()) if w}
    if reset:
        chunk["worlds_reset"] = reset
    man.save()


def evaluate_mode(st: Settings, man: Manifest, mode: str, device: str, card: str) -> None:
    """play.py's evaluation of the final policy of every finished, not yet evaluated seed of ``mode``."""
    from .. import player

    opts = eval_options(st.eval_overrides, st.device)
    for s in st.plan[mode]:
        state = run_state(st.runs, mode, s, st.targets[(mode, s)], opts, out=st.out)
        if not state["finished"] or state["evaluated"] or not state["checkpoint"].is_file():
            continue  # (a record without the final weights cannot be evaluated again)
        out = state["source"] / EVAL_DIR  # the run dir's, or the record's (a run known from its record)
        out.mkdir(parents=True, exist_ok=True)
        o = player.PlayConfig(**dict(asdict(opts), out_dir=str(out)))
        t0 = time.time()
        res = player.run(state["checkpoint"], o, replace=True)  # the run's latest evaluation
        _write_json(out / "options.json", {k: v for k, v in asdict(opts).items() if k not in EVAL_EXCLUDED})
        if not state["record_only"]:
            write_record(st.out, mode, s, state["run_dir"], state["iteration"])
        man.data["evaluations"].append(
            {
                "mode": mode,
                "seed": s,
                "iteration": state["iteration"],
                "device": res["device"],
                "card": card_name(res["device"]),
                "wall_time_s": round(time.time() - t0, 1),
                "created": _now(),
            }
        )
        man.save()
        _release(res["device"])


def run_sweep(args: Args) -> Path:
    from .. import cli, train_config

    t_start = time.time()
    man = Manifest(args.out)
    st = resolve_settings(args, man)
    restored = [(m, s, it) for m, s in man.members() if (it := restore_kept(st.out, st.runs, m, s)) is not None]
    for m, s, it in restored:
        print(f"  {m} s{s}: model_{it}.pt restored from {kept_dir_of(st.out, m, s)} into {run_dir_of(st.runs, m, s)}")
    cli.quiet()
    device = train_config.resolve_device(st.device)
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
    print(
        f"sweep {st.out}: modes {', '.join(st.modes)}; seeds "
        f"{' / '.join(', '.join(map(str, x)) for x in seed_lists)}; "
        f"{' / '.join(map(str, its))} iterations per seed ({' / '.join(_steps(i * per_it) for i in its)} env steps "
        f"at {c0['num_envs']} envs x {c0['num_steps_per_env']} steps); reward={c0['reward']}; runs {st.runs}; "
        f"{device} ({card})",
        flush=True,
    )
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
            print(
                f"time budget reached (stop_after_s={args.stop_after_s:g}): every run has its checkpoint; rerun "
                "the same command to continue",
                flush=True,
            )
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
    print(
        f"sweep {args.out.resolve()}: runs {man.runs}, settings {' '.join((d.get('train_overrides') or {}).values())}"
    )
    for m, s in man.members():
        x = run_state(man.runs, m, s, man.target(m, s) or 0, opts, out=man.out.resolve())
        print(f"  {m:<7} s{s:<3} {_describe(x, True)}")
    return 0
