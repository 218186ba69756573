"""The training runner: rsl-rl's ``OnPolicyRunner`` with atomic checkpoints that carry the run's config, the
:class:`~balance.logger.RunLogger`, the distillation's learning-rate schedule, and the algorithm handed to rsl-rl as
a class (:data:`ALGORITHMS`: rsl-rl's PPO and Distillation, the sync-free and CUDA-graph updates of
:mod:`balance.fast_ppo`).
"""

from __future__ import annotations

import contextlib
import io
import math
from pathlib import Path

from rsl_rl.algorithms import PPO, Distillation
from rsl_rl.runners import OnPolicyRunner

from . import distributed
from .config import PpoUpdate, RunConfig, TrainConfig, load_run_config
from .fast_ppo import GraphPPO, SyncFreePPO
from .logger import RunLogger
from .outputs import write_json
from .runs import (
    BEST_CHECKPOINT,
    BEST_INFO,
    CHECKPOINT_RE,
    REPO_ROOT,
    STATE_RE,
    UsageError,
    atomic_write,
    checkpoint_config,
    checkpoints,
    file_sha256,
    find_checkpoint,
    load_checkpoint,
    policy_state_dict,
    read_best,
    state_mismatch,
    state_path,
)
from .train_config import PPO_UPDATES, RngState, learning_rate_at, record

#: ppo_update -> the algorithm class rsl-rl trains with
PPO_CLASSES = {PpoUpdate.RSL_RL: PPO, PpoUpdate.SYNC_FREE: SyncFreePPO, PpoUpdate.GRAPH: GraphPPO}
#: a train config's ``algorithm.class_name`` (:data:`~balance.train_config.PPO_UPDATES`, ``Distillation``) -> the
#: class itself, which rsl-rl takes as it takes a name
ALGORITHMS = {**{PPO_UPDATES[k]: c for k, c in PPO_CLASSES.items()}, "Distillation": Distillation}


class BalanceRunner(OnPolicyRunner):
    """``OnPolicyRunner`` with atomic checkpoints that carry the run's config, and :class:`RunLogger`. An env with
    ``check_capacity`` (:class:`~balance.env.BalanceEnv`) is checked for buffer overflows at the end of every rollout,
    before the update, so no checkpoint holds a policy trained on overflowing physics. The algorithm
    that ``train_cfg`` names is handed to rsl-rl as its class (:data:`ALGORITHMS`). ``config`` is the run's typed
    tree (its console output, the distillation's learning-rate schedule, and :attr:`config`, the dict checkpoints
    carry); without it (benchmarks, tests) the console is the schema's default and checkpoints carry no config.

    Beside each checkpoint ``model_<it>.pt`` it writes ``state_<it>.pt`` (:meth:`continuation_state`: the worlds,
    the RNG states, the episode windows), keeping it for the newest checkpoint only; :meth:`load_continuation` puts
    it back, so that a run stopped and resumed from its latest checkpoint goes on exactly as it would have without
    the stop (bit for bit on the CPU; on CUDA the same state, but kernels that sum with atomics in varying order and
    the re-recorded CUDA-graph update make it a statistically equivalent continuation, not an identical one).

    Under torchrun (:mod:`balance.distributed`) it joins the process group over the backend of its device
    (:meth:`_configure_multi_gpu`), and every rank keeps a :class:`RunLogger`, which pools the ranks' statistics and
    stop requests each iteration; rank 0's (the one with ``log_dir``) alone writes."""

    #: the policy's RNG states when they are not the process's global ones (a seed of a seed-batched run)
    rng: RngState | None = None

    def __init__(
        self,
        env,
        train_cfg: dict,
        log_dir: str | None,
        device: str,
        *,
        config: TrainConfig | None = None,
        env_steps: int = 0,
        wall_time: float = 0.0,
    ):
        alg = train_cfg["algorithm"]
        train_cfg = {
            **train_cfg,
            "algorithm": {**alg, "class_name": ALGORITHMS.get(alg["class_name"], alg["class_name"])},
        }
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both networks
            super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.run_config = config
        if hasattr(env, "check_capacity"):  # the rollout's physics checked before the update (and any checkpoint)
            compute_returns = self.alg.compute_returns

            def checked_compute_returns(obs):
                env.check_capacity()
                compute_returns(obs)

            self.alg.compute_returns = checked_compute_returns
        #: the run's config as saved (``config.yaml``, ``infos["config"]``); torchrun adds its number of processes
        self.config = (
            {}
            if config is None
            else record(config, **({"world_size": self.gpu_world_size} if self.is_distributed else {}))
        )
        if log_dir is not None or self.is_distributed:  # under torchrun every rank pools its statistics
            self.logger = RunLogger(
                log_dir=log_dir,
                cfg=self.cfg,
                env_cfg=env.cfg,
                num_envs=env.num_envs,
                is_distributed=self.is_distributed,
                gpu_world_size=self.gpu_world_size,
                gpu_global_rank=self.gpu_global_rank,
                device=self.device,
                csv_path=None if log_dir is None else Path(log_dir) / "metrics.csv",
                console=RunConfig.console if config is None else config.console,  # the schema's default, or the run's
                env_steps=env_steps,
                wall_time=wall_time,
            )
            self.logger.git_status_repos = [str(REPO_ROOT)]  # not rsl_rl's install (a pip package)
            self.logger.after_iteration = self._after_iteration
        #: ``best.json`` of the run so far (a resume in the same directory goes on from it), or None
        self.best = read_best(log_dir)
        #: the iteration from which every world last started a new episode: 0, or a resume's first iteration where
        #: the worlds' state was not there (:meth:`load_continuation`); :meth:`save_best` waits as long after it
        self.worlds_reset_at = 0

    def _after_iteration(self, it: int) -> None:
        self.set_learning_rate(it + 1)
        self.save_best(it)

    def save_best(self, it: int) -> bool:
        """After iteration ``it`` (``save_best_after`` or later, rank 0): if the mean training reward over the last
        100 finished episodes is higher than at any earlier iteration of the run, write ``model_best.pt`` (the
        checkpoint, without the worlds' state) and ``best.json`` (its iteration, env steps, mean reward and episode
        length) into the run directory; returns whether it did. The reference's rl_games keeps the same file
        (``save_best_after``: 50), so a policy from before a collapse is kept. A resume without the worlds' state
        restarts every world at once, and the first episodes to end then fill the window alone (a PL run read its
        best 3 iterations after such a resume), so the rule waits ``save_best_after`` iterations after it too
        (:attr:`worlds_reset_at`)."""
        after = getattr(self.run_config, "save_best_after", None)
        lg = self.logger
        if after is None or it < self.worlds_reset_at + after or lg.writer is None or lg.log_dir is None:
            return False
        reward, length = lg.last_means
        if not math.isfinite(reward) or (self.best is not None and reward <= self.best["mean_reward"]):
            return False
        path = Path(lg.log_dir) / BEST_CHECKPOINT
        self._write_checkpoint(path)  # the iteration just logged (current_learning_iteration == it)
        self.best = {
            "iteration": it,
            "env_steps": lg.env_steps,
            "mean_reward": float(reward),
            "mean_episode_length": float(length),
            "checkpoint": BEST_CHECKPOINT,
            "rule": f"the highest mean training reward (last {lg.RING} episodes) from iteration {after} on",
        }
        write_json(path.with_name(BEST_INFO), self.best)
        return True

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU set-up (ranks from torchrun's environment, ``cfg["multi_gpu"]`` for the algorithm)
        with the process group joined over the backend of this runner's device: NCCL on ``cuda:<LOCAL_RANK>``, gloo
        on the CPU (:func:`balance.distributed.setup`; rsl-rl would take NCCL and CUDA for granted)."""
        info = distributed.dist_info()
        self.gpu_world_size, self.is_distributed = info.world_size, info.distributed
        self.gpu_local_rank, self.gpu_global_rank = info.local_rank, info.rank
        if not info.distributed:
            self.cfg["multi_gpu"] = None
            return
        self.cfg["multi_gpu"] = {"global_rank": info.rank, "local_rank": info.local_rank, "world_size": info.world_size}
        distributed.setup(info, self.device)

    def set_learning_rate(self, it: int) -> None:
        """Apply :func:`learning_rate_at` for iteration ``it`` to the optimizer (nothing for a constant rate)."""
        lr = learning_rate_at(self.run_config, it) if self.run_config is not None else None
        if lr is None:
            return
        for group in self.alg.optimizer.param_groups:
            group["lr"] = lr
        self.alg.learning_rate = lr  # what the logger reports

    def infos(self) -> dict:
        lg = self.logger
        return {
            "config": self.config,
            "env_cfg": self.env.cfg.to_dict(),
            "env_steps": getattr(lg, "env_steps", 0),
            "wall_time_s": getattr(lg, "wall_time", 0.0),
            "num_obs": self.env.num_obs,
            "num_actions": self.env.num_actions,
        }

    def resume_from(self, path: Path, device: str, saved: dict | None = None) -> None:
        """Load checkpoint ``path`` (``saved``: its contents, already read) to continue training; one that does not
        fit this config is a :class:`UsageError` naming the first tensor and both shapes."""
        if saved is None:
            saved = load_checkpoint(path, map_location=device, resume=True)
        mismatch = state_mismatch(saved, self.alg.save())
        if mismatch is None:
            try:  # OnPolicyRunner.load without reading the file again
                if self.alg.load(saved, None, True):
                    self.current_learning_iteration = saved["iter"]
                return
            except (RuntimeError, KeyError, ValueError) as e:
                mismatch = str(e).splitlines()[0]
        raise UsageError(f"checkpoint {path} does not fit this config: {mismatch}")

    def continuation_state(self) -> dict | None:
        """What a resume needs, besides the checkpoint, to go on exactly as this run would: the env's world state
        (physics, solver warm start, per-world RNG streams, randomized gains, sensor buffers, observations, episode
        counters), the RNG states that rsl-rl draws from, the logger's episode windows and :attr:`worlds_reset_at`.
        ``None`` for an env without :meth:`~balance.env.BalanceEnv.world_state`, and under torchrun (each rank's
        worlds are its own)."""
        if not hasattr(self.env, "world_state") or self.is_distributed:
            return None
        return {
            "iter": self.current_learning_iteration,
            "worlds_reset_at": self.worlds_reset_at,
            "env": self.env.world_state(),
            "rng": self.rng.state if self.rng is not None else RngState.capture(self.device),
            "logger": self.logger.window_state(),
        }

    def load_continuation(self, checkpoint: Path) -> str | None:
        """Load the ``state_<it>.pt`` of ``checkpoint`` (:meth:`continuation_state`) after :meth:`resume_from` and
        ``current_learning_iteration``; returns why it could not (then the worlds start from a reset and the RNGs
        from the seed, and :attr:`worlds_reset_at` is this iteration; under torchrun, which keeps no worlds' state,
        always), or ``None``."""
        why = "torchrun saves no world state" if self.is_distributed else self._load_continuation(checkpoint)
        if why is not None:
            self.worlds_reset_at = self.current_learning_iteration
        return why

    def _load_continuation(self, checkpoint: Path) -> str | None:
        import torch

        m = CHECKPOINT_RE.match(Path(checkpoint).name)
        if m is None:  # model_best.pt: kept without the worlds' state
            return f"{Path(checkpoint).name} keeps no worlds' state"
        path, iteration = state_path(checkpoint), int(m.group(1))
        if not path.is_file():
            return f"{path.name} is not there"
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)
            if not isinstance(state, dict) or state.get("iter") != iteration:
                return f"{path.name} is not the state of {Path(checkpoint).name}"
            self.env.load_world_state(state["env"])
            self.logger.load_window_state(state["logger"])
        except ValueError as e:
            return f"{path.name} does not fit this config ({e})"
        except Exception as e:  # truncated or foreign file
            return f"{path.name} is unreadable ({type(e).__name__})"
        if self.rng is not None:
            self.rng.state = state["rng"]
        else:
            RngState.apply(state["rng"], self.device)
        self.worlds_reset_at = int(state.get("worlds_reset_at", 0))  # the worlds go on: so does their last restart
        return None

    def _write_checkpoint(self, path: Path, infos: dict | None = None) -> None:
        """rsl-rl's checkpoint dict of the current iteration, written atomically to ``path``."""
        import torch

        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = self.infos() if infos is None else infos
        atomic_write(path, lambda tmp: torch.save(saved, tmp))

    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's checkpoint dict, written to a temp file in the same folder and renamed (atomic), after its
        ``state_<it>.pt`` (:meth:`continuation_state`; the older ones are removed once the checkpoint is there)."""
        import torch

        path = Path(path)
        state = self.continuation_state()
        if state is not None:
            atomic_write(state_path(path), lambda tmp: torch.save(state, tmp))
        self._write_checkpoint(path, infos)
        self.logger.save_model(str(path), self.current_learning_iteration)
        if state is not None:
            for old in path.parent.iterdir():
                if STATE_RE.match(old.name) and old.name != state_path(path).name:
                    old.unlink(missing_ok=True)
        keep = getattr(self.run_config, "keep_checkpoints", None)
        if keep:  # keep_checkpoints=N: only the newest N of the run's checkpoints stay
            for old in checkpoints(path.parent)[:-keep]:
                old.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------------- init
#: state-dict entries a starting network does not take from ``init_actor``: the action std is this run's ``init_std``
_NOT_INITIALIZED = ("distribution.std_param", "distribution.log_std_param")


def init_weights(tree) -> dict:
    """The networks a new run starts from (``init_actor``, ``init_critic``): ``{"actor" | "critic": state dict}``
    read from their checkpoints, which must be of this run's mode; records their resolved paths and sha256 in
    ``tree``. Their shapes are checked by :func:`load_init_weights` against the networks this config builds."""
    out = {}
    for part in ("actor", "critic"):
        src = getattr(tree, f"init_{part}")
        if not src:
            continue
        path = find_checkpoint(src)
        ckpt = load_checkpoint(path)
        saved = load_run_config(checkpoint_config(ckpt, path))
        if saved.mode != tree.mode:
            raise UsageError(f"init_{part} {path} was trained in mode {saved.mode}, this run is mode={tree.mode}")
        if part == "actor":
            weights = policy_state_dict(ckpt)
        elif "critic_state_dict" in ckpt:
            weights = ckpt["critic_state_dict"]
        else:
            raise UsageError(f"init_critic {path} has no critic (a distilled student); give a PPO checkpoint")
        out[part] = {k: v for k, v in weights.items() if k not in _NOT_INITIALIZED}
        setattr(tree, f"init_{part}", str(path.resolve()))
        setattr(tree, f"init_{part}_sha256", file_sha256(path))
    return out


def load_init_weights(runner, weights: dict, tree) -> None:
    """Load :func:`init_weights`' networks into a new run's runner (all entries but the action std); one that does
    not fit this config's network is a one-line :class:`UsageError` naming the first tensor that differs."""
    alg = runner.alg
    for part, w in weights.items():
        net = alg.student if part == "actor" and hasattr(alg, "student") else getattr(alg, part)  # distill: student
        own = {k: v for k, v in net.state_dict().items() if k not in _NOT_INITIALIZED}
        mismatch = state_mismatch({f"{part}_state_dict": w}, {f"{part}_state_dict": own})
        if mismatch is not None:
            raise UsageError(f"init_{part} {getattr(tree, f'init_{part}')} does not fit this run's {part}: {mismatch}")
        net.load_state_dict(w, strict=False)
