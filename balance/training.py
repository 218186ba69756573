"""PPO training of the balance task with rsl-rl 5.5.1 (paper Table II, reference config §10): :func:`run` puts a
training run together (config, device, env, runner; a resume or a distillation teacher) and trains it.

``train.py`` is a thin Hydra front end over :func:`run`; tests compose the same config with :func:`compose`.
The pieces: the typed config tree, its composition and checks in :mod:`balance.config`; a run's tree, its saved
dict and the rsl-rl dicts in :mod:`balance.train_config`; run directories and checkpoints in :mod:`balance.runs`;
the runner in :mod:`balance.runner` and its logger (``metrics.csv``) in :mod:`balance.logger`; ``seeds=[...]``
(seed-batched training) in :mod:`balance.batched`. Here besides :func:`run`: the evaluation-time sensor settings
of a deployable policy and the teacher of ``algo=distill``.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from pathlib import Path

from .cli import quiet
from .config import Algo, Obs, TeacherModel, load_run_config
from .logger import StopSignals, StopTraining
from .runner import BalanceRunner, init_weights, load_init_weights
from .runs import (
    CHECKPOINT_RE,
    UsageError,
    branch_dir,
    capacity_message,
    checkpoint_config,
    copy_metrics,
    default_run_dir,
    file_sha256,
    find_checkpoint,
    latest_checkpoint,
    load_checkpoint,
    previous_good_checkpoint,
    remove_stale_temporaries,
    truncate_metrics,
    write_yaml,
)
from .scene import CapacityError
from .train_config import (
    NEEDS_TEACHER,
    apply_overrides,
    compose,
    env_overrides,
    num_mini_batches,
    resolve_device,
    rslrl_config,
    seed_everything,
    typed,
)


# ---------------------------------------------------------------------------------------------------- config
def teacher_model(cfg) -> tuple[Path, TeacherModel]:
    """The teacher of ``algo=distill``: its checkpoint and the network settings of its actor, checked against the
    student's config (same mode; the teacher read the privileged Table III observation)."""
    t = typed(cfg)
    if not t.teacher:
        raise UsageError(NEEDS_TEACHER)
    path = find_checkpoint(t.teacher)
    ckpt = load_checkpoint(path)
    saved = checkpoint_config(ckpt, path)
    if "actor_state_dict" not in ckpt:
        raise UsageError(
            f"teacher {path} is not a PPO checkpoint (it has no actor_state_dict; a distilled student cannot teach)"
        )
    tc = load_run_config(saved)
    if tc.mode != t.mode:
        raise UsageError(f"teacher {path} was trained in mode {tc.mode}, this run is mode={t.mode}")
    if tc.obs != Obs.PAPER:
        raise UsageError(
            f"teacher {path} was trained with obs={tc.obs}; a teacher must read the privileged "
            "Table III state (obs=paper)"
        )
    if tc.rnn_type is not None:
        raise UsageError(
            f"teacher {path} has a recurrent actor (rnn_type={tc.rnn_type}); a distillation's teacher is an MLP actor"
        )
    if tc.env.obs_latency:
        raise UsageError(
            f"teacher {path} was trained with env.obs_latency={tc.env.obs_latency}; the distillation's teacher reads "
            "the current Table III state (a teacher trained without latency, or init_critic= for PPO fine-tuning)"
        )
    return path.resolve(), TeacherModel(
        hidden_dims=list(tc.hidden_dims),
        activation=tc.activation,
        obs_normalization=tc.obs_normalization,
        init_std=tc.init_std,
    )


# ---------------------------------------------------------------------------------------------------- run
def run(cfg, overrides=()) -> Path:
    """Train (or resume) per ``cfg`` (a composed config or its typed tree); returns the run directory.
    ``overrides`` are the user's ``key=value`` strings, re-applied to a resumed run's saved config. With
    ``seeds=[...]`` it hands over to :func:`balance.batched.run_batched` and returns that list of run directories,
    one per seed."""
    from . import distributed

    tree = typed(cfg)
    try:
        dist = distributed.dist_info()
    except ValueError as e:
        raise UsageError(str(e)) from None
    if tree.seeds is not None:
        if dist.distributed:
            raise UsageError(
                "seeds=[...] trains its seeds in one process and cannot be combined with torchrun; "
                "launch one torchrun per seed (seed=<s>)"
            )
        from .batched import run_batched

        return run_batched(tree, overrides)
    quiet()
    t_start = time.time()
    resume_ckpt = parent_run = None
    start_it, env_steps, wall_time = 0, 0, 0.0
    if tree.resume:
        if tree.run_dir:
            raise UsageError("run_dir cannot be combined with resume: a resumed run continues in its own directory")
        if tree.init_actor or tree.init_critic:
            raise UsageError(
                "init_actor and init_critic cannot be combined with resume: a resumed run continues from its own weights"
            )
        resume_ckpt = find_checkpoint(tree.resume)
        try:
            ckpt = load_checkpoint(resume_ckpt, resume=True)
        except UsageError as e:
            if not Path(tree.resume).expanduser().is_dir():
                raise
            raise UsageError(f"{e}; {previous_good_checkpoint(resume_ckpt)}") from None
        tree = apply_overrides(checkpoint_config(ckpt, resume_ckpt), overrides)
        tree.resume = str(resume_ckpt)
        run_dir = resume_ckpt.parent
        if dist.is_main:
            remove_stale_temporaries(run_dir)  # what a kill during a checkpoint write left behind
        start_it = int(ckpt["iter"]) + 1
        latest = latest_checkpoint(run_dir)
        if not CHECKPOINT_RE.match(resume_ckpt.name) or (  # model_best.pt, say: a new run from it
            latest is not None and int(CHECKPOINT_RE.match(latest.name).group(1)) >= start_it
        ):
            parent_run = run_dir  # an earlier checkpoint: a new run, the parent's later work stays as it is
            run_dir = branch_dir(parent_run, start_it - 1)
            tree.parent = os.path.relpath(resume_ckpt.resolve(), run_dir.resolve())
            tree.parent_sha256 = file_sha256(resume_ckpt)
        infos = ckpt.get("infos") or {}
        env_steps = int(infos.get("env_steps", start_it * tree.num_envs * tree.num_steps_per_env))
        wall_time = float(infos.get("wall_time_s", 0.0))
    else:
        run_dir = Path(tree.run_dir).expanduser() if tree.run_dir else default_run_dir(tree)
    teacher = None
    if tree.algo == Algo.DISTILL and resume_ckpt is None:  # a resumed run has its teacher's weights
        teacher, tree.teacher_model = teacher_model(tree)
        tree.teacher = str(teacher)
    init = init_weights(tree) if resume_ckpt is None else {}  # a resumed run has its own weights
    import torch

    try:
        device = resolve_device(distributed.rank_device(dist, tree.device, torch.cuda.device_count()))
        distributed.setup(dist, device)  # torchrun: the process group, over NCCL or gloo
    except ValueError as e:
        raise UsageError(str(e)) from None
    # under torchrun a rank's GPU is its LOCAL_RANK: the config records the kind (a resume may use other GPUs),
    # and every rank takes rank 0's run directory (a timestamp, a branch), where rank 0 alone writes
    tree.device = torch.device(device).type if dist.distributed else device
    run_dir, parent_run, tree.parent = distributed.from_rank0((run_dir, parent_run, tree.parent))
    tree.run_dir = str(Path(run_dir).resolve())
    tree.num_mini_batches = num_mini_batches(tree, tree.num_envs)

    from . import make_env

    seed = distributed.rank_seed(tree.seed, dist)
    seed_everything(seed)
    try:
        env = make_env(mode=tree.mode, num_envs=tree.num_envs, device=device, **{**env_overrides(tree), "seed": seed})
    except ValueError as e:
        raise UsageError(str(e)) from None

    run_dir = Path(tree.run_dir)
    log_dir = str(run_dir) if dist.is_main else None  # rank 0 alone writes logs, metrics and checkpoints
    runner = BalanceRunner(
        env,
        rslrl_config(tree, env.num_envs),
        log_dir=log_dir,
        device=device,
        config=tree,
        env_steps=env_steps,
        wall_time=wall_time,
    )
    load_init_weights(runner, init, tree)
    if dist.is_main:  # made once the networks are built and fit what they start from: a bad init leaves nothing
        run_dir.mkdir(parents=True, exist_ok=True)
    inexact = None  # why a resume cannot continue exactly (no state_<it>.pt of its checkpoint, another config)
    if resume_ckpt is not None:
        runner.resume_from(resume_ckpt, device, saved=ckpt)
        del ckpt
        runner.current_learning_iteration = start_it
        inexact = runner.load_continuation(resume_ckpt)
        if dist.is_main and parent_run is not None:
            copy_metrics(parent_run / "metrics.csv", run_dir / "metrics.csv", start_it)
        elif dist.is_main:
            truncate_metrics(run_dir / "metrics.csv", start_it)
    elif teacher is not None:
        try:
            runner.load(str(teacher), load_cfg={"teacher": True, "iteration": False}, map_location=device)
        except (RuntimeError, KeyError, ValueError) as e:
            raise UsageError(
                f"teacher {teacher} does not fit this env's privileged observation: {str(e).splitlines()[0]}"
            ) from None
    runner.set_learning_rate(start_it)  # after load: a checkpoint's optimizer state carries the rate it stopped at
    if dist.is_main:
        write_yaml(run_dir / "config.yaml", runner.config)

    remaining = tree.max_iterations - start_it
    say = print if dist.is_main else (lambda *a, **k: None)
    say(
        f"run {run_dir}: mode {tree.mode}, {env.num_envs} envs on {device}, obs {env.num_obs}, "
        f"actions {env.num_actions}, "
        + (
            f"{runner.cfg['algorithm']['num_mini_batches']} mini-batches, "
            if tree.algo == Algo.PPO
            else f"distilling {tree.teacher}, "
        )
        + f"iterations {start_it}..{tree.max_iterations - 1}"
        + (f" (resumed from {resume_ckpt.name})" if resume_ckpt and parent_run is None else "")
        + (f" (not an exact continuation: {inexact}; the worlds start from a reset)" if inexact else "")
        + (
            f" (a new run from {resume_ckpt.name} of {parent_run}, not its latest checkpoint; the parent is kept)"
            if parent_run is not None
            else ""
        )
        + (
            f"; torchrun: {dist.world_size} processes of {env.num_envs} envs over {distributed.backend(device)}, "
            f"seeds {seed}..{seed + dist.world_size - 1}"
            if dist.distributed
            else ""
        )
        + f"; set up in {time.time() - t_start:.0f} s",
        flush=True,
    )
    if remaining <= 0:
        say(f"nothing to do: the run has {start_it} iterations and max_iterations={tree.max_iterations}")
        distributed.finish(dist)
        return run_dir
    if tree.stop_after_s is not None:  # under torchrun the first rank past it stops them all (RunLogger)
        runner.logger.stop_at = t_start + float(tree.stop_after_s)
    signals = StopSignals(announce=dist.is_main)
    runner.logger.stop_signals = signals
    try:
        with signals:
            runner.learn(remaining, init_at_random_ep_len=tree.init_at_random_ep_len and resume_ckpt is None)
    except StopTraining as e:
        it, sig = int(e.args[0]), e.args[1]  # the same on every rank
        if dist.is_main:
            runner.save(str(run_dir / f"model_{it}.pt"))
        else:  # one write (torchrun's python -u would write print's newline apart), before rank 0's line
            sys.stdout.write(f"rank {dist.rank}: stopped after iteration {it}\n")
            sys.stdout.flush()
        distributed.finish(dist)  # the other ranks wait for that checkpoint
        say(
            f"stopped after iteration {it} ({sig or f'stop_after_s={tree.stop_after_s}'}); checkpoint "
            f"{run_dir / f'model_{it}.pt'}; continue with: {distributed.resume_command(dist, run_dir)}",
            flush=True,
        )
        if sig:  # the shell's code of a process the signal ended: not finished
            raise SystemExit(128 + signal.Signals[sig]) from None
        return run_dir
    except KeyboardInterrupt:
        if dist.is_main:
            print(
                f"\ninterrupted; latest checkpoint: {_latest(run_dir)}; continue with: "
                f"{distributed.resume_command(dist, run_dir)}",
                file=sys.stderr,
                flush=True,
            )
        raise
    except CapacityError as e:  # lost contacts would corrupt the physics: stop, say what to raise
        raise UsageError(capacity_message(str(e), run_dir)) from None
    distributed.finish(dist)
    say(
        f"done: {runner.current_learning_iteration + 1} iterations, checkpoint "
        f"{run_dir / f'model_{runner.current_learning_iteration}.pt'}",
        flush=True,
    )
    return run_dir


def _latest(run_dir: Path) -> str:
    p = latest_checkpoint(run_dir)
    return p.name if p else "none yet"


def main(overrides=()) -> Path:
    """In-process entry point (tests): compose ``configs/`` with ``overrides`` and :func:`run`."""
    return run(compose(overrides), overrides)
