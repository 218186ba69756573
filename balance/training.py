"""PPO training of the balance task with rsl-rl 5.5.1 (paper Table II, reference config §10): :func:`run` puts a
training run together (config, device, env, runner; a resume or a distillation teacher) and trains it.

``train.py`` is a thin Hydra front end over :func:`run`; tests compose the same config with :func:`compose`.
The pieces: the config (composition, validation, the rsl-rl dicts) in :mod:`balance.train_config`; run directories
and checkpoints in :mod:`balance.runs`; the runner in :mod:`balance.runner` and its logger (``metrics.csv``) in
:mod:`balance.logger`; ``seeds=[...]`` (seed-batched training) in :mod:`balance.batched`. Here besides :func:`run`:
the evaluation-time sensor settings of a deployable policy and the teacher of ``algo=distill``.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

from .logger import StopTraining, quiet
from .runner import BalanceRunner
from .runs import (CHECKPOINT_RE, UsageError, _truncate_metrics, _write_yaml, checkpoint_config, default_run_dir,
                   find_checkpoint, load_checkpoint)
from .scene import CapacityError
from .train_config import (NEEDS_TEACHER, _validate, apply_overrides, compose, env_overrides, num_mini_batches,
                           resolve_device, rslrl_config, seed_everything)


# ---------------------------------------------------------------------------------------------------- config
def sensor_overrides(run_cfg: dict, sensor_noise=None, obs_latency=None) -> dict:
    """Evaluation-time sensor settings of a deployable policy (play.py, sim2sim): ``sensor_noise`` / ``obs_latency``
    other than the run's (``None``: as trained). Only an ``obs=deployable`` actor has these sensors."""
    over = {k: v for k, v in (("sensor_noise", sensor_noise), ("obs_latency", obs_latency)) if v is not None}
    if over and str(run_cfg.get("obs", "paper")) != "deployable":
        raise UsageError(f"{' and '.join(over)} apply to obs=deployable policies; this one was trained with "
                         f"obs={run_cfg.get('obs', 'paper')}")
    if "obs_latency" in over and (isinstance(obs_latency, bool) or obs_latency not in (0, 1)):
        raise UsageError(f"obs_latency={obs_latency!r} is not allowed; allowed: 0, 1")
    return over


def teacher_model(cfg) -> tuple[Path, dict]:
    """The teacher of ``algo=distill``: its checkpoint and the network settings of its actor, checked against the
    student's config (same mode; the teacher read the privileged Table III observation)."""
    if not cfg.get("teacher"):
        raise UsageError(NEEDS_TEACHER)
    path = find_checkpoint(cfg.teacher)
    ckpt = load_checkpoint(path)
    tc = checkpoint_config(ckpt, path)
    if "actor_state_dict" not in ckpt:
        raise UsageError(f"teacher {path} is not a PPO checkpoint (it has no actor_state_dict; a distilled student "
                         "cannot teach)")
    if tc.get("mode") != cfg.mode:
        raise UsageError(f"teacher {path} was trained in mode {tc.get('mode')}, this run is mode={cfg.mode}")
    if tc.get("obs", "paper") != "paper":
        raise UsageError(f"teacher {path} was trained with obs={tc.get('obs')}; a teacher must read the privileged "
                         "Table III state (obs=paper)")
    model = {k: tc[k] for k in ("hidden_dims", "activation", "obs_normalization", "init_std")}
    return path.resolve(), {**model, "hidden_dims": list(model["hidden_dims"])}


# ---------------------------------------------------------------------------------------------------- run
def run(cfg, overrides=()) -> Path:
    """Train (or resume) per ``cfg``; returns the run directory. ``overrides`` are the user's ``key=value``
    strings, re-applied to a resumed run's saved config. With ``seeds=[...]`` it hands over to
    :func:`balance.batched.run_batched` and returns that list of run directories, one per seed."""
    from omegaconf import OmegaConf

    if cfg.get("seeds") is not None:
        from .batched import run_batched

        return run_batched(cfg, overrides)
    quiet()
    t_start = time.time()
    resume_ckpt = None
    start_it, env_steps, wall_time = 0, 0, 0.0
    if cfg.get("resume"):
        if cfg.get("run_dir"):
            raise UsageError("run_dir cannot be combined with resume: a resumed run continues in its own directory")
        resume_ckpt = find_checkpoint(cfg.resume)
        ckpt = load_checkpoint(resume_ckpt)
        saved = checkpoint_config(ckpt, resume_ckpt)
        cfg = apply_overrides(saved, overrides)
        cfg.resume = str(resume_ckpt)
        run_dir = resume_ckpt.parent
        start_it = int(ckpt["iter"]) + 1
        infos = ckpt.get("infos") or {}
        env_steps = int(infos.get("env_steps", start_it * cfg.num_envs * cfg.num_steps_per_env))
        wall_time = float(infos.get("wall_time_s", 0.0))
        del ckpt
    else:
        cfg = OmegaConf.create(OmegaConf.to_container(cfg, resolve=True))  # detach from Hydra
        run_dir = Path(cfg.run_dir).expanduser() if cfg.get("run_dir") else default_run_dir(cfg)
    _validate(cfg)
    teacher = None
    if cfg.get("algo", "ppo") == "distill" and resume_ckpt is None:  # a resumed run has its teacher's weights
        teacher, cfg.teacher_model = teacher_model(cfg)
        cfg.teacher = str(teacher)
    from . import distributed

    import torch

    try:
        dist = distributed.dist_info()
        device = resolve_device(distributed.rank_device(dist, cfg.device, torch.cuda.device_count()))
    except ValueError as e:
        raise UsageError(str(e)) from None
    distributed.prepare(dist)
    if dist.distributed:
        cfg.world_size = dist.world_size
        if not cfg.get("run_dir"):  # every rank must agree; rank 0 alone writes into it
            run_dir = run_dir.parent / f"{os.environ.get('TORCHELASTIC_RUN_ID', 'ddp')}_s{cfg.seed}"
    cfg.device = device
    cfg.run_dir = str(Path(run_dir).resolve())
    cfg.num_mini_batches = num_mini_batches(cfg, cfg.num_envs)
    config = OmegaConf.to_container(cfg, resolve=True)

    from . import make_env

    seed = distributed.rank_seed(int(cfg.seed), dist)
    seed_everything(seed)
    try:
        env = make_env(mode=cfg.mode, num_envs=int(cfg.num_envs), device=device,
                       **{**env_overrides(cfg), "seed": seed})
    except ValueError as e:
        raise UsageError(str(e)) from None

    run_dir = Path(cfg.run_dir)
    log_dir = str(run_dir) if dist.is_main else None  # rank 0 alone writes logs, metrics and checkpoints
    if dist.is_main:
        run_dir.mkdir(parents=True, exist_ok=True)
    runner = BalanceRunner(env, rslrl_config(cfg, env.num_envs), log_dir=log_dir, device=device, config=config,
                           console=cfg.console, env_steps=env_steps, wall_time=wall_time)
    if resume_ckpt is not None:
        try:
            runner.load(str(resume_ckpt), map_location=device)
        except (RuntimeError, KeyError, ValueError) as e:
            raise UsageError(f"checkpoint {resume_ckpt} does not fit this config: {str(e).splitlines()[0]}") from None
        runner.current_learning_iteration = start_it
        if dist.is_main:
            _truncate_metrics(run_dir / "metrics.csv", start_it)
    elif teacher is not None:
        try:
            runner.load(str(teacher), load_cfg={"teacher": True, "iteration": False}, map_location=device)
        except (RuntimeError, KeyError, ValueError) as e:
            raise UsageError(f"teacher {teacher} does not fit this env's privileged observation: "
                             f"{str(e).splitlines()[0]}") from None
    runner.set_learning_rate(start_it)  # after load: a checkpoint's optimizer state carries the rate it stopped at
    if dist.is_main:
        _write_yaml(run_dir / "config.yaml", config)

    remaining = int(cfg.max_iterations) - start_it
    say = print if dist.is_main else (lambda *a, **k: None)
    say(f"run {run_dir}: mode {cfg.mode}, {env.num_envs} envs on {device}, obs {env.num_obs}, "
          f"actions {env.num_actions}, "
          + (f"{runner.cfg['algorithm']['num_mini_batches']} mini-batches, " if cfg.get("algo", "ppo") == "ppo" else
             f"distilling {cfg.teacher}, ")
          + f"iterations {start_it}..{int(cfg.max_iterations) - 1}"
          + (f" (resumed from {resume_ckpt.name})" if resume_ckpt else "")
          + (f"; rank {dist.rank} of {dist.world_size}, seed {seed}" if dist.distributed else "")
          + f"; set up in {time.time() - t_start:.0f} s", flush=True)
    if remaining <= 0:
        say(f"nothing to do: the run has {start_it} iterations and max_iterations={cfg.max_iterations}")
        return run_dir
    if cfg.get("stop_after_s") is not None:
        if dist.distributed:
            raise UsageError("stop_after_s is not supported with torchrun (the ranks would stop at different "
                             "iterations); use max_iterations")
        runner.logger.stop_at = t_start + float(cfg.stop_after_s)
    try:
        runner.learn(remaining, init_at_random_ep_len=bool(cfg.init_at_random_ep_len) and resume_ckpt is None)
    except StopTraining as e:
        it = int(e.args[0])
        runner.save(str(run_dir / f"model_{it}.pt"))
        say(f"stopped after iteration {it} (stop_after_s={cfg.stop_after_s}); checkpoint "
            f"{run_dir / f'model_{it}.pt'}; continue with: python train.py resume={run_dir}", flush=True)
        return run_dir
    except KeyboardInterrupt:
        print(f"\ninterrupted; latest checkpoint: {_latest(run_dir)}; continue with: python train.py "
              f"resume={run_dir}", file=sys.stderr, flush=True)
        raise
    except CapacityError as e:  # lost contacts would corrupt the physics: stop, say what to raise
        raise UsageError(f"{e}; latest checkpoint: {_latest(run_dir)}; continue with: python train.py "
                         f"resume={run_dir} scene.nconmax=<larger> scene.njmax=<larger>") from None
    distributed.finish(dist)
    say(f"done: {runner.current_learning_iteration + 1} iterations, checkpoint "
        f"{run_dir / f'model_{runner.current_learning_iteration}.pt'}", flush=True)
    return run_dir


def _latest(run_dir: Path) -> str:
    done = sorted(int(m.group(1)) for f in run_dir.iterdir() if (m := CHECKPOINT_RE.match(f.name))) \
        if run_dir.is_dir() else []
    return f"model_{done[-1]}.pt" if done else "none yet"


def main(overrides=()) -> Path:
    """In-process entry point (tests): compose ``configs/`` with ``overrides`` and :func:`run`."""
    return run(compose(overrides), overrides)
