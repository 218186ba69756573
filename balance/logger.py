"""The training logger: rsl-rl's logger (TensorBoard) plus ``metrics.csv`` (:data:`METRIC_COLUMNS`, one row per
iteration) and one console line per iteration, without rsl-rl's two host syncs per env step (:class:`RunLogger`);
:class:`StopTraining`, raised at the end of the iteration that passes a time budget; and :func:`quiet`, the front
ends' silencing of Warp's and Newton's console notices.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import io
import math
import signal
import sys
import threading
import time
from collections import deque
from dataclasses import dataclass
from pathlib import Path

from rsl_rl.utils.logger import Logger

from . import task
from .config import Console


class StopTraining(Exception):
    """Raised by :class:`RunLogger` at the end of the iteration after which the run stops: ``args`` are the
    iteration and the name of the signal that asked for it (``None``: ``stop_after_s`` passed)."""


class StopSignals:
    """SIGINT (Ctrl-C) and SIGTERM (what a job scheduler sends before it kills a job) while training: the first asks
    the run to stop at the end of the iteration in progress, with a checkpoint (:attr:`received` names the signal;
    :class:`RunLogger` raises :class:`StopTraining` there); a second SIGINT stops at once (``KeyboardInterrupt``).
    A context manager; outside the main thread (where Python cannot install handlers) it does nothing. With
    ``announce=False`` (the ranks but 0 of a torchrun launch, which all get the signal) it prints nothing."""

    def __init__(self, *, announce: bool = True):
        self.received: str | None = None
        self.announce = announce
        self._old: dict = {}

    def __enter__(self) -> StopSignals:
        if threading.current_thread() is threading.main_thread():
            for s in (signal.SIGINT, signal.SIGTERM):
                self._old[s] = signal.signal(s, self._handle)
        return self

    def _handle(self, signum, frame) -> None:
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.received = self.received or signal.Signals(signum).name
        if not self.announce:
            return
        print(
            f"\n{signal.Signals(signum).name}: stopping at the end of this iteration with a checkpoint"
            + (" (Ctrl-C again to stop at once)" if signum == signal.SIGINT else ""),
            file=sys.stderr,
            flush=True,
        )

    @property
    def exit_code(self) -> int:
        """The shell's code for a process ended by the signal received (130 for SIGINT, 143 for SIGTERM)."""
        return 128 + int(signal.Signals[self.received]) if self.received else 0

    def __exit__(self, *exc) -> None:
        for s, old in self._old.items():
            signal.signal(s, old)
        self._old = {}


TERM_NAMES = task.REWARD_TERMS  # the env's reward terms, in the order of its log vector
REASON_NAMES = tuple(task.REASONS.values())  # the episode-end reasons, in the order of their bits
#: metrics.csv columns, one row per iteration
METRIC_COLUMNS = (
    [
        "iteration",
        "env_steps",
        "wall_time_s",
        "steps_per_s",
        "collect_time_s",
        "learn_time_s",
        "mean_reward",
        "mean_episode_length",
    ]
    + [f"reward_{t}" for t in TERM_NAMES]
    + ["reward_total"]
    + ["episodes", "failures", "time_outs"]
    + [f"ends_{r}" for r in REASON_NAMES]
    + [
        "learning_rate",
        "loss_value",
        "loss_surrogate",
        "loss_entropy",
        "action_std",
        "loss_behavior",
        "loss_bounds",
    ]  # loss_behavior: algo=distill's regression loss on the teacher's actions; loss_bounds: with bounds_loss_coef
)


@dataclass
class _Pooled:
    """One iteration's statistics over every rank (:meth:`RunLogger._pooled`)."""

    returns: list  # returns [-] and lengths [steps] of each rank's last RunLogger.RING finished episodes
    lengths: list
    episodes: int  # episodes that ended this iteration, and how many of them by time-out
    time_outs: int
    log_sums: dict  # the env log's entries summed over the iteration's steps and the ranks
    log_steps: int  # the steps behind log_sums (steps x ranks)
    losses: dict  # the update's mean losses, averaged over the ranks
    stop: int  # the largest stop request of any rank (RunLogger._stop_request)


class RunLogger(Logger):
    """rsl-rl's logger (TensorBoard) plus ``metrics.csv`` and, with ``console="line"``, one console line per iteration
    instead of rsl-rl's block (``console="full"``: both; :class:`balance.config.RunConfig`).

    Under torchrun every rank keeps one (``csv_path=None`` and no writer on the ranks but 0): each iteration's
    statistics are pooled over the ranks (:meth:`_pooled`) before rank 0 writes them, so ``metrics.csv``, the console
    line and TensorBoard describe every rank's worlds: the episodes, failures, time-outs and ``ends_<reason>`` are
    totals over the ranks, ``mean_reward`` and ``mean_episode_length`` the means over each rank's last :attr:`RING`
    finished episodes, the ``reward_<term>`` columns means over every rank's steps, the losses means over the ranks
    (those of one update on all ranks' data). The stop request is pooled in the same all-reduce, so every rank
    raises :class:`StopTraining` after the same iteration."""

    def __init__(
        self, *args, csv_path: Path | None, console: str, env_steps: int = 0, wall_time: float = 0.0, **kwargs
    ):
        super().__init__(*args, **kwargs)
        self.csv_path = None if csv_path is None else Path(csv_path)
        self.is_distributed = bool(kwargs["is_distributed"])
        self.rank = int(kwargs["gpu_global_rank"])
        self.console = console
        self.env_steps = int(env_steps)  # cumulative over the run, resumes included
        self.wall_time_offset = float(wall_time)
        self.tot_timesteps = self.env_steps
        self._t0 = time.time()
        self._iter_times = []
        self.label = ""  # console-line prefix (seed-batched training: "s<seed> ")
        self.stop_at = None  # time.time() after which the run stops at the end of an iteration (stop_after_s)
        self.stop_signals = None  # a StopSignals: SIGINT / SIGTERM stop the run at the end of the iteration
        self._columns = None  # metrics.csv's header, read once
        import torch

        # The per-step bookkeeping (process_env_step) writes into these tensors in place, never rebinding them, so
        # a CUDA graph that captures a rollout's steps keeps updating what log() reads.
        dev = self.cur_reward_sum.device  # the device ring of finished episodes (process_env_step)
        self._ring = torch.zeros(2, self.RING + 1, device=dev)  # last column: the discard slot
        self._ring_head = torch.zeros((), dtype=torch.long, device=dev)
        self._ring_count = torch.zeros((), dtype=torch.long, device=dev)
        self._dones = torch.zeros((), dtype=torch.float64, device=dev)  # episodes ended this iteration
        self._time_outs = torch.zeros((), dtype=torch.float64, device=dev)  # ... of them by time-out
        self._log_keys = None  # the env's extras["log"] keys (0-d tensors), summed on the device per iteration
        self._log_sum = None  # allocated at the first PackedLog, then summed into
        self._log_steps = 0
        self.after_iteration = None  # called with the iteration just logged (the runner's learning-rate schedule)
        self.last_means = (math.nan, math.nan)  # the last iteration's mean reward and episode length (rank 0)
        if self.is_distributed:  # the episodes behind the means: each rank's last RING
            self.rewbuffer = deque(maxlen=self.RING * self.gpu_world_size)
            self.lenbuffer = deque(maxlen=self.RING * self.gpu_world_size)

    def _accumulate_log(self, log: dict) -> None:
        """Add one step's ``extras["log"]`` to the iteration's device sums: the env's
        :class:`~balance.env.PackedLog` brings one vector, so a step costs one add instead of rsl-rl's list of dicts
        that :meth:`log` would concatenate key by key. Any other log goes to rsl-rl's list."""
        import torch

        from .env import PackedLog

        if not isinstance(log, PackedLog) or (self._log_keys is not None and log.names != self._log_keys):
            self.ep_extras.append(log)
            return
        self._log_keys = log.names
        vec = log.vector
        if self._log_sum is None:  # the names are fixed from here on, and with them the vector
            with torch.inference_mode(False):  # rsl-rl's rollout runs in inference mode; log() resets it outside
                self._log_sum = torch.zeros_like(vec)
        self._log_sum += vec
        self._log_steps += 1

    @property
    def wall_time(self) -> float:
        return self.wall_time_offset + (time.time() - self._t0)

    RING = 100  # finished episodes behind "mean reward" / "mean episode length" (rsl-rl's deque length)
    sync_free = True  # False: rsl-rl's own per-step bookkeeping (two host syncs per step; the bench compares)

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None):
        """rsl-rl's bookkeeping without its two host syncs per step (``nonzero()`` and ``.cpu()``): the returns and
        lengths of finished episodes go into a device ring of the last :attr:`RING` episodes, read once per
        iteration in :meth:`log`. That lets the CPU queue a whole rollout ahead of the GPU. Under torchrun every
        rank keeps its ring (rank 0 pools them), whatever :attr:`sync_free` says."""
        ring = self.is_distributed or (self.writer is not None and self.sync_free)
        if intrinsic_rewards is not None or not ring:
            super().process_env_step(rewards, dones, extras, intrinsic_rewards)
            d = dones.sum()
        else:
            import torch

            if "episode" in extras:
                self._accumulate_log(extras["episode"])
            elif "log" in extras:
                self._accumulate_log(extras["log"])
            self.cur_reward_sum += rewards
            self.cur_episode_length += 1
            done = dones > 0
            n = done.to(torch.long)
            slot = torch.where(done, (self._ring_head + torch.cumsum(n, 0) - 1) % self.RING, self.RING)
            self._ring.scatter_(1, slot.expand(2, -1), torch.stack([self.cur_reward_sum, self.cur_episode_length]))
            d = n.sum()  # episodes ended this step (dones are 0/1)
            self._ring_head.add_(d).remainder_(self.RING)
            self._ring_count.add_(d).clamp_(max=self.RING)
            self.cur_reward_sum.masked_fill_(done, 0.0)
            self.cur_episode_length.masked_fill_(done, 0.0)
        t = extras["time_outs"].sum() if "time_outs" in extras else d * 0
        self._dones += d  # stays on the device: no sync per step
        self._time_outs += t

    def log(
        self,
        it,
        start_it,
        total_it,
        collect_time,
        learn_time,
        loss_dict,
        learning_rate,
        action_std,
        rnd_weight,
        **kwargs,
    ):
        """The end of an iteration, on every rank: pool its statistics (:meth:`_pooled`), write them (rank 0: rsl-rl's
        TensorBoard scalars, ``metrics.csv``, the console), call :attr:`after_iteration`, and raise
        :class:`StopTraining` if a signal or ``stop_after_s`` (on any rank) asks the run to stop."""
        stats = self._pooled(loss_dict)
        if self.writer is not None:
            self._write(
                it, start_it, total_it, collect_time, learn_time, stats, learning_rate, action_std, rnd_weight, **kwargs
            )
        else:
            self.ep_extras.clear()  # no writer reads them here
        if self.after_iteration is not None:
            self.after_iteration(it)
        if stats.stop:
            raise StopTraining(it, signal.Signals(stats.stop).name if stats.stop > 1 else None)

    def _stop_request(self) -> int:
        """This rank's wish: the number of the signal received, 1 once ``stop_after_s`` has passed, 0 to go on."""
        if self.stop_signals is not None and self.stop_signals.received:
            return int(signal.Signals[self.stop_signals.received])
        return int(self.stop_at is not None and time.time() >= self.stop_at)

    def _pooled(self, loss_dict: dict) -> _Pooled:
        """The iteration's statistics over every rank (this rank's alone in a single process), read from the device
        once: one float64 vector holds a slot per rank (its finished-episode ring, how full it is, its stop request)
        and the sums (episodes, time-outs, the env log's steps and per-entry sums, the losses); under torchrun it is
        summed over the ranks (:func:`balance.distributed.sum_over_ranks`), a rank's slot being zero elsewhere.
        Logs other than the env's :class:`~balance.env.PackedLog` stay in rsl-rl's list: rank 0's alone."""
        import torch

        from .distributed import sum_over_ranks

        ranks, slot, ring = self.gpu_world_size, 2 * self.RING + 2, self.RING
        dev = self.cur_reward_sum.device
        own = torch.zeros(ranks, slot, dtype=torch.float64, device=dev)
        own[self.rank, : 2 * ring] = self._ring[:, :ring].reshape(-1)
        own[self.rank, -2] = self._ring_count
        own[self.rank, -1] = self._stop_request()
        keys = self._log_keys if self._log_steps else ()
        host = [float(self._log_steps), *(float(v) for v in loss_dict.values())]
        vec = torch.cat(
            [
                own.reshape(-1),
                torch.stack([self._dones, self._time_outs]),
                self._log_sum.double() if keys else torch.zeros(0, dtype=torch.float64, device=dev),
                torch.tensor(host, dtype=torch.float64).to(dev),
            ]
        )
        vec = sum_over_ranks(vec).cpu()
        own, rest = vec[: ranks * slot].reshape(ranks, slot), vec[ranks * slot :].tolist()
        episodes, time_outs = rest[:2]
        sums = dict(zip(keys, rest[2 : 2 + len(keys)]))
        steps, losses = rest[2 + len(keys)], rest[3 + len(keys) :]
        self._dones.zero_()
        self._time_outs.zero_()
        if self._log_sum is not None:
            self._log_sum.zero_()
        self._log_steps = 0
        returns, lengths = [], []
        for row in own:
            n = int(row[-2])
            returns += row[:n].tolist()
            lengths += row[ring : ring + n].tolist()
        return _Pooled(
            returns=returns,
            lengths=lengths,
            episodes=int(round(episodes)),
            time_outs=int(round(time_outs)),
            log_sums=sums,
            log_steps=int(round(steps)),
            losses={k: v / ranks for k, v in zip(loss_dict, losses)},
            stop=int(own[:, -1].max()),
        )

    def _write(
        self, it, start_it, total_it, collect_time, learn_time, stats, learning_rate, action_std, rnd_weight, **kwargs
    ):
        """Rank 0 (or the one process): rsl-rl's log (TensorBoard, and its console block with ``console="full"``),
        a ``metrics.csv`` row and the console line of the pooled statistics."""
        import statistics

        import torch

        if self.is_distributed or self.sync_free:  # the finished episodes of the rings (rsl-rl's deques otherwise)
            self.rewbuffer.clear()
            self.rewbuffer.extend(stats.returns)
            self.lenbuffer.clear()
            self.lenbuffer.extend(stats.lengths)
        # per-iteration sums and means of the env's log entries (before rsl-rl's log consumes them)
        sums, listed = {}, list(self.ep_extras)
        if stats.log_steps:  # the device sums of the sync-free path
            sums = {k: [v, stats.log_steps] for k, v in stats.log_sums.items()}
            # rsl-rl's log then writes each key's mean over the iteration's steps: hand it those means
            self.ep_extras.insert(0, {k: torch.tensor(v / stats.log_steps) for k, v in stats.log_sums.items()})
        for ep in listed:
            for k, v in ep.items():
                v = torch.as_tensor(v, dtype=torch.float32).reshape(-1).double()
                s = sums.setdefault(k, [0.0, 0])
                s[0] = s[0] + v.sum()
                s[1] += v.numel()
        vals = {k: float(s[0]) for k, s in sums.items()}
        means = {k: float(s[0]) / max(s[1], 1) for k, s in sums.items()}
        loss_dict = stats.losses
        with contextlib.redirect_stdout(io.StringIO()) if self.console == Console.LINE else contextlib.nullcontext():
            super().log(
                it,
                start_it,
                total_it,
                collect_time,
                learn_time,
                loss_dict,
                learning_rate,
                action_std,
                rnd_weight,
                **kwargs,
            )
        size = self.cfg["num_steps_per_env"] * self.num_envs * self.gpu_world_size
        self.env_steps += size
        it_time = collect_time + learn_time
        self._iter_times.append(it_time)
        sps = size / max(it_time, 1e-9)
        mean_rew = statistics.mean(self.rewbuffer) if self.rewbuffer else math.nan
        mean_len = statistics.mean(self.lenbuffer) if self.lenbuffer else math.nan
        self.last_means = (mean_rew, mean_len)  # what the runner's best checkpoint is chosen by
        episodes, time_outs = stats.episodes, stats.time_outs
        row = {
            "iteration": it,
            "env_steps": self.env_steps,
            "wall_time_s": round(self.wall_time, 3),
            "steps_per_s": round(sps, 1),
            "collect_time_s": round(collect_time, 4),
            "learn_time_s": round(learn_time, 4),
            "mean_reward": mean_rew,
            "mean_episode_length": mean_len,
            "reward_total": means.get("Episode_Reward/total", math.nan),
            "episodes": episodes,
            "failures": episodes - time_outs,
            "time_outs": time_outs,
            "learning_rate": learning_rate,
            "loss_value": loss_dict.get("value", math.nan),
            "loss_surrogate": loss_dict.get("surrogate", math.nan),
            "loss_entropy": loss_dict.get("entropy", math.nan),
            "action_std": float(action_std.detach().mean()),
            "loss_behavior": loss_dict.get("behavior", math.nan),
            "loss_bounds": loss_dict.get("bounds", math.nan),
        }
        for t in TERM_NAMES:
            row[f"reward_{t}"] = means.get(f"Episode_Reward/{t}", math.nan)
        for r in REASON_NAMES:
            row[f"ends_{r}"] = int(round(vals.get(f"Episode_Termination/{r}", 0.0)))
        self._append_row(row)
        if self.console == Console.LINE:
            done = it + 1 - start_it
            eta = statistics.mean(self._iter_times) * (total_it - start_it - done)
            print(
                f"{self.label}it {it:>5}/{total_it - 1}  {sps:>9,.0f} steps/s  reward {mean_rew:8.2f}  "
                f"len {mean_len:7.1f}  fail {episodes - time_outs:>4} t/o {time_outs:>4}  lr {learning_rate:.2e}  "
                + (
                    f"value {row['loss_value']:.3g}"
                    if math.isnan(row["loss_behavior"])
                    else f"behavior {row['loss_behavior']:.3g}"
                )
                + f"  {_hms(self.wall_time)} elapsed  ETA {_hms(eta)}",
                flush=True,
            )

    def window_state(self) -> dict:
        """What the next iterations' statistics read from earlier ones: each world's unfinished episode (return and
        length so far) and the last :attr:`RING` finished episodes; :meth:`load_window_state` puts them back."""
        return {
            "cur_reward_sum": self.cur_reward_sum.cpu(),
            "cur_episode_length": self.cur_episode_length.cpu(),
            "ring": self._ring.cpu(),
            "ring_head": int(self._ring_head),
            "ring_count": int(self._ring_count),
            "rewbuffer": list(self.rewbuffer),
            "lenbuffer": list(self.lenbuffer),
        }

    def load_window_state(self, state: dict) -> None:
        if tuple(state["cur_reward_sum"].shape) != tuple(self.cur_reward_sum.shape):
            raise ValueError(
                f"the saved episode windows are of {state['cur_reward_sum'].shape[0]} worlds, "
                f"this run has {self.cur_reward_sum.shape[0]}"
            )
        self.cur_reward_sum.copy_(state["cur_reward_sum"])
        self.cur_episode_length.copy_(state["cur_episode_length"])
        self._ring.copy_(state["ring"])
        self._ring_head.fill_(state["ring_head"])
        self._ring_count.fill_(state["ring_count"])
        self.rewbuffer.clear()
        self.rewbuffer.extend(state["rewbuffer"])
        self.lenbuffer.clear()
        self.lenbuffer.extend(state["lenbuffer"])

    def _append_row(self, row: dict) -> None:
        if self.csv_path is None:
            return
        new = not self.csv_path.exists() or self.csv_path.stat().st_size == 0
        if new or self._columns is None:  # a resumed run keeps its file's columns (an older file may have fewer)
            self._columns = METRIC_COLUMNS
            if not new:
                with open(self.csv_path, newline="") as f:
                    self._columns = next(csv.reader(f), None) or METRIC_COLUMNS
        columns = self._columns
        with open(self.csv_path, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow({k: _fmt(v) for k, v in row.items()})


def _fmt(v):
    if isinstance(v, float):
        return "nan" if math.isnan(v) else f"{v:.6g}"
    return v


def _hms(seconds: float) -> str:
    return str(datetime.timedelta(seconds=int(max(0.0, seconds))))
