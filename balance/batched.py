"""Seed-batched training: K independent PPO policies, one per seed, on ONE simulation of K x ``num_envs`` worlds.

``python train.py mode=PLS-RP num_envs=4096 seeds=[1,2,3]`` trains three policies in one process: one
:class:`~balance.env.BalanceEnv` of 3 x 4096 worlds (``EnvConfig.seeds``: block k holds the worlds of seed k), and
per seed its own rsl-rl PPO (actor, critic, optimizer, observation normalizers, rollout storage), its own run
directory, checkpoints and ``metrics.csv``, exactly as :mod:`balance.training` writes them. ``num_envs`` is the
number of worlds *per seed*.

The seeds are genuinely independent: seed s inside a batch gives the same result as ``seed=s`` trained alone.

* Physics worlds never interact, and block k's worlds get the per-world RNG streams (mass and gain
  randomization, action noise, reset noise) of a standalone env with ``seed=seeds[k]`` and ``num_envs`` worlds.
* rsl-rl draws from the global torch RNG (network initialization, action sampling, mini-batch permutations,
  ``init_at_random_ep_len``). Each policy keeps its own copy of the global RNG states (python, numpy, torch CPU and
  the CUDA device), seeded as :func:`balance.training.run` seeds a standalone run, and swapped in around every call
  into that policy (:class:`~balance.train_config.RngState`).

Each seed's ``config.yaml`` is the config of the equivalent standalone run (``seed=<s>``, ``seeds: null``), so
``python train.py resume=<that run dir>`` continues one seed on its own. Run directories: ``run_dir=D`` gives
``D/s<seed>``; the default is ``runs/<mode>/<stamp>_s<seed>`` with one stamp for the batch.

In ``metrics.csv`` and TensorBoard, ``collect_time_s`` is the batch's shared collection time (one env step for all
seeds) and ``learn_time_s`` that policy's own update; ``steps_per_s`` counts that policy's steps only.

``stop_after_s=N`` stops all seeds together after the iteration that passes N seconds, each with a checkpoint.
``train.py`` does not resume a whole batch (``resume=`` takes one seed's run directory); :func:`resume_batched`
continues several seeds' runs together on one env (each as its standalone resume would), which
:mod:`balance.sweep` uses. Not supported: multi-GPU.
"""

from __future__ import annotations

import dataclasses
import datetime
import os
import sys
import time
from pathlib import Path

import torch
from rsl_rl.env import VecEnv

from .cli import quiet
from .config import Algo, EnvConfig, Seeds
from .logger import StopSignals
from .runner import BalanceRunner, init_weights, load_init_weights
from .runs import (
    CHECKPOINT_RE,
    UsageError,
    capacity_message,
    checkpoint_config,
    default_run_dir,
    find_checkpoint,
    load_checkpoint,
    remove_stale_temporaries,
    truncate_metrics,
    write_yaml,
)
from .scene import CapacityError
from .train_config import (
    RngState,
    apply_overrides,
    compose,
    env_overrides,
    num_mini_batches,
    record,
    resolve_device,
    rslrl_config,
    seed_everything,
    typed,
)


class EnvSlice(VecEnv):
    """A VecEnv view of block ``k`` (rows ``k*n .. (k+1)*n``) of a batched :class:`~balance.env.BalanceEnv`, as
    one policy's runner sees it. ``cfg`` is the EnvConfig of the equivalent standalone env. It is never stepped on
    its own: :class:`BatchedTrainer` steps the whole env once for all blocks."""

    def __init__(self, env, k: int, n: int, cfg):
        self.env = env
        self.rows = slice(k * n, (k + 1) * n)
        self.num_envs = n
        self.num_actions = env.num_actions
        self.num_obs = env.num_obs
        self.max_episode_length = env.max_episode_length
        self.step_dt = env.step_dt
        self.device = env.device
        self.cfg = cfg

    @property
    def episode_length_buf(self) -> torch.Tensor:
        return self.env.episode_length_buf[self.rows]

    @episode_length_buf.setter
    def episode_length_buf(self, value: torch.Tensor) -> None:  # rsl-rl's init_at_random_ep_len rebinds it
        self.env.episode_length_buf[self.rows] = value

    def get_observations(self):
        return self.env.get_observations()[self.rows].clone()

    def world_state(self):
        return self.env.world_state(self.rows)

    def load_world_state(self, state) -> None:
        self.env.load_world_state(state, self.rows)

    def step(self, actions):
        raise RuntimeError("an EnvSlice is not stepped on its own; BatchedTrainer steps the whole env")

    @property
    def unwrapped(self):
        return self


class BatchedTrainer:
    """K :class:`~balance.runner.BalanceRunner` s, one per block of ``env``, trained in lock step: per step each
    policy acts on its block, the env steps once, and each PPO records its block; per iteration each policy
    computes returns and updates on its own. Mirrors ``OnPolicyRunner.learn`` of rsl-rl 5.5.1."""

    def __init__(self, env, runners: list[BalanceRunner], rngs: list[RngState], stop_at: float | None = None):
        self.env, self.runners, self.rngs = env, runners, rngs
        self.stop_at = stop_at  # time.time() after which training stops at the end of an iteration (all seeds)
        self.stopped_after = None  # the iteration it stopped after, when stop_at or a signal cut it short
        self.signals = StopSignals()  # SIGINT / SIGTERM: every seed stops at the end of the iteration

    def learn(self, num_learning_iterations: int, *, init_at_random_ep_len: bool) -> None:
        env, runners, rngs = self.env, self.runners, self.rngs
        for r, g in zip(runners, rngs):
            if init_at_random_ep_len:
                with g.active():
                    r.env.episode_length_buf = torch.randint_like(
                        r.env.episode_length_buf, high=int(r.env.max_episode_length)
                    )
        full = env.get_observations()
        obs = [full[r.env.rows].clone().to(r.device) for r in runners]
        for r in runners:
            r.alg.train_mode()
            r.logger.init_logging_writer()
        cfg = runners[0].cfg
        start_it = runners[0].current_learning_iteration
        total_it = start_it + num_learning_iterations
        for it in range(start_it, total_it):
            start = time.time()
            with torch.inference_mode():
                for _ in range(cfg["num_steps_per_env"]):
                    actions = []
                    for r, g, o in zip(runners, rngs, obs):
                        with g.active():
                            actions.append(r.alg.act(o).to(env.device))
                    full, rewards, dones, extras = env.step(torch.cat(actions))
                    obs = []
                    for r, g in zip(runners, rngs):
                        rows = r.env.rows
                        o = full[rows].clone().to(r.device)
                        rew, done = rewards[rows].to(r.device), dones[rows].to(r.device)
                        ex = {"time_outs": extras["time_outs"][rows], "log": env.episode_log(rows)}
                        with g.active():
                            r.alg.process_env_step(o, rew, done, ex)
                        r.logger.process_env_step(rew, done, ex, None)
                        obs.append(o)
                collect_time = time.time() - start
                env.check_capacity()  # before any update or checkpoint of this iteration
                for r, g, o in zip(runners, rngs, obs):
                    with g.active():
                        r.alg.compute_returns(o)
            for r, g in zip(runners, rngs):
                t0 = time.time()
                with g.active():
                    loss_dict = r.alg.update()
                learn_time = time.time() - t0
                r.current_learning_iteration = it
                r.logger.log(
                    it=it,
                    start_it=start_it,
                    total_it=total_it,
                    collect_time=collect_time,
                    learn_time=learn_time,
                    loss_dict=loss_dict,
                    learning_rate=r.alg.learning_rate,
                    action_std=r.alg.get_policy().output_std,
                    rnd_weight=None,
                )
                if r.logger.writer is not None and it % r.cfg["save_interval"] == 0:
                    r.save(os.path.join(r.logger.log_dir, f"model_{it}.pt"))
            stop = (self.stop_at is not None and time.time() >= self.stop_at) or self.signals.received is not None
            if stop and it + 1 < total_it:
                self.stopped_after = it  # every seed has finished this iteration; the loop below saves it
                break
        for r in runners:
            if r.logger.writer is not None:
                r.save(os.path.join(r.logger.log_dir, f"model_{r.current_learning_iteration}.pt"))
                r.logger.stop_logging_writer()


def run_batched(cfg, overrides=(), stop_at: float | None = None) -> list[Path]:
    """Train one policy per seed of ``cfg.seeds`` (a composed config or its typed tree) on one env; returns their
    run directories (in seed order). ``overrides`` is accepted for symmetry with :func:`balance.training.run` (a
    batch cannot be resumed through ``resume=``; :func:`resume_batched` continues the seeds of a batch together).
    The seeds stop together, each with a checkpoint, after the iteration that passes ``stop_at`` (a
    ``time.time()``) or, without it, the config's ``stop_after_s`` counted from this call."""
    t_start = time.time()
    quiet()
    base = typed(cfg)
    if base.resume:
        raise UsageError(
            "a seed-batched run cannot be resumed as a batch; resume each seed's run directory on its "
            "own (python train.py resume=<run dir>)"
        )
    if base.algo != Algo.PPO:
        raise UsageError(
            f"seeds=[...] (seed-batched training) trains PPO only, not algo={base.algo}; train "
            "one seed at a time (seed=<s>)"
        )
    if base.seeds is None:
        raise UsageError("seed-batched training needs seeds=[...]")
    seeds = base.seeds  # a non-empty list of different integers (checked by the tree)
    device = resolve_device(base.device)
    stamp = datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    init = init_weights(base)  # read once; records the checkpoints in base, so in every seed's config
    cfgs = []
    for s in seeds:
        c = dataclasses.replace(base, seed=s, seeds=None)  # the equivalent standalone run's config
        run_dir = Path(base.run_dir).expanduser() / f"s{s}" if base.run_dir else default_run_dir(c, stamp)
        c.device = device
        c.run_dir = str(Path(run_dir).resolve())
        c.num_mini_batches = num_mini_batches(c, c.num_envs)
        cfgs.append(c)
    if stop_at is None and base.stop_after_s is not None:
        stop_at = t_start + float(base.stop_after_s)
    return _train_batch(cfgs, device, stop_at=stop_at, init=init, t_start=t_start)


#: config keys in which the seeds of one batch may differ (everything else builds the one shared env and loop)
PER_SEED_KEYS = ("seed", "run_dir", "resume")


def resume_batched(run_dirs, overrides=(), stop_at: float | None = None, on_resume=None) -> list[Path]:
    """Continue the runs in ``run_dirs`` (one seed each, e.g. the seeds of one batch) together on one env, each from
    its latest checkpoint, with ``overrides`` (``key=value``, e.g. ``max_iterations=N``) applied to every saved
    config as ``train.py resume=`` applies them. Each seed continues exactly as ``python train.py resume=<its run
    dir>`` would on its own: the same RNG seeding, network, optimizer and normalizer state, ``env_steps`` and
    ``metrics.csv`` (rows after the checkpoint are dropped). The runs must share every config value but
    :data:`PER_SEED_KEYS` and must stand at the same iteration. ``stop_at``: a ``time.time()`` after which the
    seeds stop together at the end of an iteration, with a checkpoint each (a rerun continues). ``on_resume``: called
    once every checkpoint is loaded, before the first iteration, with ``{seed: why its worlds start from a reset, or
    None where the continuation is exact}``. Returns the run directories."""
    t_start = time.time()
    quiet()
    if not run_dirs:
        raise UsageError("resume_batched needs at least one run directory")
    cfgs, resumes = [], []
    for d in run_dirs:
        remove_stale_temporaries(d)  # what a kill during a checkpoint write left behind
        ckpt_path = find_checkpoint(d)
        ckpt = load_checkpoint(ckpt_path, resume=True)
        c = apply_overrides(checkpoint_config(ckpt, ckpt_path), overrides)
        if c.seeds is not None:
            raise UsageError(f"{ckpt_path}: its config is a batch's (seeds={list(c.seeds)}), not one seed's")
        c.resume = str(ckpt_path)
        c.run_dir = str(ckpt_path.parent.resolve())
        start_it = int(ckpt["iter"]) + 1
        infos = ckpt.get("infos") or {}
        env_steps = int(infos.get("env_steps", start_it * c.num_envs * c.num_steps_per_env))
        resumes.append((ckpt_path, start_it, env_steps, float(infos.get("wall_time_s", 0.0)), ckpt))
        cfgs.append(c)
    Seeds()("seeds", [c.seed for c in cfgs])  # distinct seeds
    shared = [{k: v for k, v in record(c).items() if k not in PER_SEED_KEYS} for c in cfgs]
    for c, sh in zip(cfgs[1:], shared[1:]):
        diff = sorted(k for k in set(sh) | set(shared[0]) if sh.get(k) != shared[0].get(k))
        if diff:
            k = diff[0]
            raise UsageError(
                f"{c.run_dir} and {cfgs[0].run_dir} differ in {k} ({sh.get(k)!r} vs "
                f"{shared[0].get(k)!r}); only runs of one config resume together"
            )
    starts = sorted({r[1] for r in resumes})
    if len(starts) > 1:
        at = ", ".join(f"{c.run_dir}: {r[0].name}" for c, r in zip(cfgs, resumes))
        raise UsageError(f"the runs stand at different iterations ({at}); resume runs of one iteration together")
    device = resolve_device(cfgs[0].device)
    for c in cfgs:
        c.device = device
        c.num_mini_batches = num_mini_batches(c, c.num_envs)
    return _train_batch(cfgs, device, resumes, stop_at=stop_at, on_resume=on_resume, t_start=t_start)


def _train_batch(
    cfgs, device: str, resumes=None, stop_at: float | None = None, init=None, on_resume=None, t_start=None
) -> list[Path]:
    """Build one env for the seeds of ``cfgs`` (one standalone typed config per seed), a runner per seed (loading
    ``resumes[k] = (checkpoint, start_it, env_steps, wall_time, its contents)`` when given, else the networks
    ``init`` of :func:`balance.runner.init_weights`) and train them together (``on_resume``: see
    :func:`resume_batched`)."""
    seeds = [c.seed for c in cfgs]
    n, k_count = cfgs[0].num_envs, len(seeds)

    from . import make_env

    seed_everything(seeds[0])  # building the env draws from none of the global RNGs; RngState seeds each policy
    try:
        env = make_env(
            mode=cfgs[0].mode, num_envs=n * k_count, device=device, **dict(env_overrides(cfgs[0]), seeds=seeds)
        )
    except ValueError as e:
        raise UsageError(str(e)) from None

    runners, rngs, inexact = [], [], []
    start_it = 0
    for k, (s, c) in enumerate(zip(seeds, cfgs)):
        run_dir = Path(c.run_dir)
        slice_cfg = EnvConfig.from_dict(dict(env.cfg.to_dict(), num_envs=n, seed=s, seeds=None))
        ckpt_path, start_it, env_steps, wall_time, saved = resumes[k] if resumes else (None, 0, 0, 0.0, None)
        rng = RngState(s, device)
        with rng.active():  # the network initialization of a standalone run with this seed
            runner = BalanceRunner(
                EnvSlice(env, k, n, slice_cfg),
                rslrl_config(c, n),
                log_dir=str(run_dir),
                device=device,
                config=c,
                env_steps=env_steps,
                wall_time=wall_time,
            )
        runner.rng = rng
        if ckpt_path is not None:
            runner.resume_from(ckpt_path, device, saved=saved)  # the file read once, above
            runner.current_learning_iteration = start_it
            truncate_metrics(run_dir / "metrics.csv", start_it)
            inexact.append((s, runner.load_continuation(ckpt_path)))
        load_init_weights(runner, init or {}, c)
        runner.logger.label = f"s{s} "
        run_dir.mkdir(parents=True, exist_ok=True)
        write_yaml(run_dir / "config.yaml", runner.config)
        runners.append(runner)
        rngs.append(rng)
    run_dirs = [Path(c.run_dir) for c in cfgs]

    iters = cfgs[0].max_iterations
    print(
        f"batch of {k_count} seeds {seeds}: mode {cfgs[0].mode}, {env.num_envs} envs on {device} ({n} per seed), "
        f"obs {env.num_obs}, actions {env.num_actions}, {runners[0].cfg['algorithm']['num_mini_batches']} "
        f"mini-batches, iterations {start_it}..{iters - 1}"
        + (f" (resumed from model_{start_it - 1}.pt)" if resumes else "")
        + (f"; set up in {time.time() - t_start:.0f} s" if t_start is not None else ""),
        flush=True,
    )
    why = dict(inexact)
    if resumes and on_resume is not None:
        on_resume(why)
    for s, d in zip(seeds, run_dirs):
        note = f" (not an exact continuation: {why[s]}; its worlds start from a reset)" if why.get(s) else ""
        print(f"  s{s}: {d}{note}", flush=True)
    if iters - start_it <= 0:
        print(
            f"nothing to do: the runs have {start_it} iterations and max_iterations={iters}"
            if resumes
            else "nothing to do: max_iterations=0"
        )
        return run_dirs
    trainer = BatchedTrainer(env, runners, rngs, stop_at=stop_at)
    try:
        with trainer.signals:
            trainer.learn(iters - start_it, init_at_random_ep_len=cfgs[0].init_at_random_ep_len and not resumes)
    except CapacityError as e:  # lost contacts would corrupt the physics: stop, say what to raise
        raise UsageError(capacity_message(str(e), run_dirs)) from None
    except KeyboardInterrupt:
        print("\ninterrupted; continue a seed on its own with python train.py resume=<its run dir>:", file=sys.stderr)
        for s, d in zip(seeds, run_dirs):
            done = sorted(int(m.group(1)) for f in d.iterdir() if (m := CHECKPOINT_RE.match(f.name)))
            print(
                f"  s{s}: {d} (latest checkpoint: {f'model_{done[-1]}.pt' if done else 'none yet'})",
                file=sys.stderr,
                flush=True,
            )
        raise
    for s, r, d in zip(seeds, runners, run_dirs):
        it = r.current_learning_iteration
        if trainer.stopped_after is not None:
            print(
                f"stopped s{s} after iteration {it} ({trainer.signals.received or 'time budget'}); checkpoint "
                f"{d / f'model_{it}.pt'}; continue with: python train.py resume={d}",
                flush=True,
            )
        else:
            print(f"done s{s}: {it + 1} iterations, checkpoint {d / f'model_{it}.pt'}", flush=True)
    if trainer.signals.received:  # the shell's code of a process the signal ended: not finished
        raise SystemExit(trainer.signals.exit_code)
    return run_dirs


def main(overrides=()) -> list[Path]:
    """In-process entry point (tests): compose ``configs/`` with ``overrides`` (which include ``seeds=[...]``)."""
    return run_batched(compose(overrides), overrides)
