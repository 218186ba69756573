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
from pathlib import Path

from rsl_rl.utils.logger import Logger

from . import task
from .config import Console


class StopTraining(Exception):
    """Raised by :class:`RunLogger` after the iteration that passes ``stop_after_s``."""


class StopSignals:
    """SIGINT (Ctrl-C) and SIGTERM (what a job scheduler sends before it kills a job) while training: the first asks
    the run to stop at the end of the iteration in progress, with a checkpoint (:attr:`received` names the signal;
    :class:`RunLogger` raises :class:`StopTraining` there); a second SIGINT stops at once (``KeyboardInterrupt``).
    A context manager; outside the main thread (where Python cannot install handlers) it does nothing."""

    def __init__(self):
        self.received: str | None = None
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
    ]  # algo=distill: the student's regression loss on the teacher's actions
)


class RunLogger(Logger):
    """rsl-rl's logger (TensorBoard) plus ``metrics.csv`` and, with ``console="line"``, one console line per iteration
    instead of rsl-rl's block (``console="full"``: both; :class:`balance.config.RunConfig`)."""

    def __init__(self, *args, csv_path: Path, console: str, env_steps: int = 0, wall_time: float = 0.0, **kwargs):
        super().__init__(*args, **kwargs)
        self.csv_path = Path(csv_path)
        self.console = console
        self.env_steps = int(env_steps)  # cumulative over the run, resumes included
        self.wall_time_offset = float(wall_time)
        self.tot_timesteps = self.env_steps
        self._t0 = time.time()
        self._iter_times = []
        self._dones = None
        self._time_outs = None
        self.label = ""  # console-line prefix (seed-batched training: "s<seed> ")
        self.stop_at = None  # time.time() after which the run stops at the end of an iteration (stop_after_s)
        self.stop_signals = None  # a StopSignals: SIGINT / SIGTERM stop the run at the end of the iteration
        self._columns = None  # metrics.csv's header, read once
        import torch

        dev = self.cur_reward_sum.device  # the device ring of finished episodes (process_env_step)
        self._ring = torch.zeros(2, self.RING + 1, device=dev)  # last column: the discard slot
        self._ring_head = torch.zeros((), dtype=torch.long, device=dev)
        self._ring_count = torch.zeros((), dtype=torch.long, device=dev)
        self._log_keys = None  # the env's extras["log"] keys (0-d tensors), summed on the device per iteration
        self._log_sum = None
        self._log_steps = 0
        self.after_iteration = None  # called with the iteration just logged (the runner's learning-rate schedule)

    def _accumulate_log(self, log: dict) -> None:
        """Add one step's ``extras["log"]`` to the iteration's device sums: the env's
        :class:`~balance.env.PackedLog` brings one vector, so a step costs one add instead of rsl-rl's list of dicts
        that :meth:`log` would concatenate key by key. Any other log goes to rsl-rl's list."""
        from .env import PackedLog

        if not isinstance(log, PackedLog) or (self._log_keys is not None and log.names != self._log_keys):
            self.ep_extras.append(log)
            return
        self._log_keys = log.names
        vec = log.vector
        self._log_sum = vec if self._log_sum is None else self._log_sum + vec
        self._log_steps += 1

    @property
    def wall_time(self) -> float:
        return self.wall_time_offset + (time.time() - self._t0)

    RING = 100  # finished episodes behind "mean reward" / "mean episode length" (rsl-rl's deque length)
    sync_free = True  # False: rsl-rl's own per-step bookkeeping (two host syncs per step; the bench compares)

    def process_env_step(self, rewards, dones, extras, intrinsic_rewards=None):
        """rsl-rl's bookkeeping without its two host syncs per step (``nonzero()`` and ``.cpu()``): the returns and
        lengths of finished episodes go into a device ring of the last :attr:`RING` episodes, read once per
        iteration in :meth:`log`. That lets the CPU queue a whole rollout ahead of the GPU."""
        if self.writer is None or intrinsic_rewards is not None or not self.sync_free:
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
            self._ring_head = (self._ring_head + d) % self.RING
            self._ring_count = torch.clamp(self._ring_count + d, max=self.RING)
            self.cur_reward_sum.masked_fill_(done, 0.0)
            self.cur_episode_length.masked_fill_(done, 0.0)
        t = extras["time_outs"].sum() if "time_outs" in extras else d * 0
        self._dones = d if self._dones is None else self._dones + d  # stays on device: no sync per step
        self._time_outs = t if self._time_outs is None else self._time_outs + t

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
        import statistics

        import torch

        if self.writer is None:
            return
        if self.sync_free:  # one host sync per iteration: the finished-episode ring
            count = int(self._ring_count)
            if count:
                ring = self._ring[:, :count].cpu().numpy()
                self.rewbuffer.clear()
                self.rewbuffer.extend(ring[0].tolist())
                self.lenbuffer.clear()
                self.lenbuffer.extend(ring[1].tolist())
        # per-iteration sums and means of the env's log entries (before rsl-rl's log consumes them)
        sums, listed = {}, list(self.ep_extras)
        if self._log_steps:  # the device sums of the sync-free path: one read
            total = self._log_sum.double().cpu().tolist()
            sums = {k: [v, self._log_steps] for k, v in zip(self._log_keys, total)}
            # rsl-rl's log then writes each key's mean over the iteration's steps: hand it those means
            self.ep_extras.insert(0, {k: torch.tensor(v / self._log_steps) for k, v in zip(self._log_keys, total)})
            self._log_sum, self._log_steps = None, 0
        for ep in listed:
            for k, v in ep.items():
                v = torch.as_tensor(v, dtype=torch.float32).reshape(-1).double()
                s = sums.setdefault(k, [0.0, 0])
                s[0] = s[0] + v.sum()
                s[1] += v.numel()
        vals = {k: float(s[0]) for k, s in sums.items()}
        means = {k: float(s[0]) / max(s[1], 1) for k, s in sums.items()}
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
        episodes = int(self._dones) if self._dones is not None else 0
        time_outs = int(self._time_outs) if self._time_outs is not None else 0
        self._dones = self._time_outs = None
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
        }
        for t in TERM_NAMES:
            row[f"reward_{t}"] = means.get(f"Episode_Reward/{t}", math.nan)
        for r in REASON_NAMES:
            row[f"ends_{r}"] = int(round(vals.get(f"Episode_Termination/{r}", 0.0)))
        self._append_row(row)
        if self.after_iteration is not None:
            self.after_iteration(it)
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
        if (self.stop_at is not None and time.time() >= self.stop_at) or (
            self.stop_signals is not None and self.stop_signals.received
        ):
            raise StopTraining(it)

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
