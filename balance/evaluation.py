"""Evaluation of a trained policy as in the paper (§III-A, Table VI), without the reference's quirks (§11).

Two metrics, each over exactly ``N`` episodes, with the policy's mean action (deterministic) and training-time
randomization off unless asked:

* **Validation** (:func:`validation_episodes`): episodes of at most ``max_episode_length`` = 1000 control steps
  (16.7 s at 60 Hz); per episode the undiscounted reward sum and the steps alive (its length).
* **Disturbance tolerance** (:func:`tolerance_episodes`): episodes without a time limit (``time_out=False``). In
  each episode, at control steps ``k * interval`` (k = 0, 1, 2, ...; interval 120 = 2 s, counted from the
  episode's own start) a push of ``k * increment`` newtons (0, 10, 20, ... N) acts on the robot's root (the torso
  COM, world frame) for ``duration`` control steps (default 1 = 1/60 s) in a fresh random direction (``horizontal``:
  uniform in the ground plane; ``3d``: uniform on the sphere). Push k is *survived* if the robot is still up
  when push k + 1 is due. The tolerance of an episode is the last force survived: an episode that fails during
  step ``t`` (0-based) was last pushed with ``(t // interval) * increment`` and survived
  ``(t // interval - 1) * increment`` (0 N if it fell before the first non-zero push). Forces are set from each
  env's own episode step before every step, so a freshly reset env starts at 0 N and is never hit by a stale
  force.

**Two push protocols** (:data:`PUSH_PROTOCOLS`, ``PushSchedule.protocol``). ``ours`` is the test above. ``reference``
is the disturbance test as the reference code runs and counts it (``shared/docs`` "Disturbance tolerance"): the
same schedule of ``k * increment`` N every ``interval`` steps, but in a normalised 3-D Gaussian direction, for
``duration_s`` seconds from the start of the push step (default 1/120 s: the reference's force acts for one of its
two PhysX substeps of 1/120 s; 1/60 s if it acts for both -- undocumented, so both are reported), applied over our
physics substeps with the exact impulse ``F * duration_s`` (:attr:`balance.scene.Scene.push_coverage`), and the
value recorded per episode is the reference's: the force it would have been pushed with next, i.e. the last push
applied + ``increment`` (the fatal push + 10 N, or the last survived + 20 N).

Exactly N episodes per metric (:func:`collect_episodes`): env slot ``i`` of ``E`` owns a fixed quota of
``N // E (+1 for i < N % E)`` episodes and counts only its first ones; slots keep stepping until every quota is
met. Unlike "the first N episodes to finish" this does not favour short episodes (a slot whose robot fell early
would otherwise get a second, again short, episode counted in place of a long one). ``sampling="first"`` gives
that literal first-N-finished count (ties broken by env index) for comparison.

The protocol's rules are plain python and numpy (torch is imported only by the batched Newton evaluation):
:class:`PushSchedule` (which push, when, its direction, the force survived), :func:`run_episode` (one episode of a
one-world env, e.g. MuJoCo C in :mod:`balance.sim2sim`) and the reported numbers (:func:`validation_summary`,
:func:`tolerance_summary`), shared by the Newton evaluation and the second simulator.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from .task import FAILURES, NON_FINITE, TIME_OUT

PUSH_DIRS = ("horizontal", "3d")
PUSH_PROTOCOLS = ("ours", "reference")
SAMPLINGS = ("quota", "first")
#: the reference protocol's push lengths [s]: its force for one PhysX substep (the default), or for both
REFERENCE_DURATIONS = (1 / 120, 1 / 60)


@dataclass
class PushSchedule:
    """The disturbance-test push (see the module docstring). ``t`` is a 0-based episode step index: an int, or a
    numpy or torch integer array where noted."""

    interval: int = 120  # control steps between pushes (2 s at 60 Hz)
    increment: float = 10.0  # [N] added per push; push k is k * increment
    duration: int = 1  # ours: control steps each push lasts
    direction: str = "horizontal"  # ours: horizontal | 3d (the reference protocol's is always 3d)
    protocol: str = "ours"  # ours | reference (see the module docstring)
    duration_s: float = REFERENCE_DURATIONS[0]  # reference: the push's length [s] from the start of its step
    step_dt: float = 1 / 60  # [s] one control step (reference: converts duration_s into steps)

    def __post_init__(self):
        if self.protocol not in PUSH_PROTOCOLS:
            raise ValueError(f"push_protocol={self.protocol!r} is not allowed; allowed: {', '.join(PUSH_PROTOCOLS)}")
        if self.direction not in PUSH_DIRS:
            raise ValueError(f"push_dir={self.direction!r} is not allowed; allowed: {', '.join(PUSH_DIRS)}")
        if not 1 <= int(self.duration) <= int(self.interval):
            raise ValueError(f"push_duration={self.duration!r} is not allowed; it must be in 1..{self.interval}")
        if int(self.interval) < 1 or not self.increment > 0:
            raise ValueError("push_interval must be >= 1 and push_increment > 0")
        if not (self.step_dt > 0 and 0 < self.duration_s <= self.interval * self.step_dt):
            raise ValueError(
                f"push_duration_s={self.duration_s!r} is not allowed; it must be in (0, "
                f"{self.interval * self.step_dt:g}] (push_interval x the control step)"
            )
        if self.protocol == "reference":
            self.direction = "3d"

    @property
    def label(self) -> str:
        """``ours``, or ``reference`` and the push length (``reference 1/120 s``): the name of the protocol in
        eval.json and the Table VI header."""
        if self.protocol == "ours":
            return "ours"
        n = 1 / self.duration_s
        return f"reference 1/{round(n)} s" if abs(n - round(n)) < 1e-6 else f"reference {self.duration_s:g} s"

    @property
    def push_seconds(self) -> float:
        """How long each push lasts [s]."""
        return float(self.duration * self.step_dt if self.protocol == "ours" else self.duration_s)

    def level(self, t):
        """Index k of the push window step ``t`` lies in (push k is ``k * increment`` newtons); int or array."""
        return t // self.interval

    def active(self, t):
        """Whether push ``level(t)`` acts during step ``t``; int or array."""
        if self.protocol == "ours":
            return (t % self.interval) < self.duration
        return (t % self.interval) < self.duration_s / self.step_dt - 1e-9

    def coverage(self, t):
        """The part of step ``t``, from its start, that the push acts: 1 for every push step of ``ours``; for
        ``reference`` ``clamp(duration_s / step_dt - t % interval, 0, 1)`` (1/120 s is half of a 1/60 s step).
        An int gives a float, a numpy or torch array an array of floats."""
        if self.protocol == "ours":
            a = self.active(t)
            return float(a) if isinstance(a, (bool, np.bool_)) else a * 1.0
        c = self.duration_s / self.step_dt - (t % self.interval)
        if isinstance(c, (int, float, np.integer, np.floating)):
            return float(min(max(c, 0.0), 1.0))
        return c.clamp(0.0, 1.0) if hasattr(c, "clamp") else np.clip(c, 0.0, 1.0)

    def new_direction(self, t):
        """Whether a push window starts at step ``t`` (a fresh direction is drawn); int or array."""
        return (t % self.interval) == 0

    def draw(self, rng: np.random.Generator) -> np.ndarray:
        """One direction (3,) from numpy's ``rng``: uniform in the ground plane or on the sphere."""
        if self.direction == "horizontal":
            a = rng.random() * 2 * math.pi
            return np.array([math.cos(a), math.sin(a), 0.0])
        v = rng.standard_normal(3)
        return v / max(np.linalg.norm(v), 1e-9)

    def force_at(self, t: int, direction: np.ndarray) -> np.ndarray:
        """(3,) force [N] during step ``t`` of one episode pushed along ``direction``."""
        return direction * (self.level(t) * self.increment * self.active(t))

    def survived(self, t):
        """The force recorded [N] for an episode whose final step is ``t`` (it failed during step ``t``, or was
        censored there). ``ours``: the last force survived, ``(t // interval - 1) * increment``, 0 before the second
        push. ``reference``: the reference code's count, the next force after the last one applied,
        ``(t // interval + 1) * increment``. An int gives a float, a torch tensor a float32 tensor."""
        level = self.level(t)
        shift = -1 if self.protocol == "ours" else 1
        if isinstance(level, (int, np.integer)):
            return max(level + shift, 0) * self.increment
        import torch

        return (level + shift).clamp_min(0).to(torch.float32) * self.increment

    def directions(self, n: int, generator, device):
        """(n, 3) unit vectors, torch (``generator``: a ``torch.Generator``)."""
        import torch

        if self.direction == "horizontal":
            a = torch.rand(n, generator=generator, device=device) * (2 * math.pi)
            return torch.stack([torch.cos(a), torch.sin(a), torch.zeros_like(a)], 1)
        v = torch.randn(n, 3, generator=generator, device=device)
        return v / v.norm(dim=1, keepdim=True).clamp_min(1e-9)

    def force(self, t, dirs):
        """(n, 3) force [N], torch, during the step with 0-based episode step index ``t`` (n,) of each env."""
        return dirs * (self.level(t).to(dirs.dtype) * self.increment * self.active(t).to(dirs.dtype)).unsqueeze(1)


class Progress:
    """A line ``<label>: <k> of <n> episodes, <m:ss> elapsed`` at most every ``every_s`` seconds while an evaluation
    runs (``every_s=0``: silent), so that a long one (2048 episodes on a 2-core CPU: half an hour or more) shows it
    is moving. ``progress(k)`` is called with the episodes counted so far; :meth:`due` tells a caller whether
    counting them now is worth its cost (the batched evaluation reads them off the device)."""

    def __init__(self, label: str, n: int, every_s: float, out=print, clock=time.monotonic):
        self.label, self.n, self.every_s, self.out, self.clock = label, int(n), float(every_s), out, clock
        self.start = self.last = clock()

    def due(self) -> bool:
        return self.every_s > 0 and self.clock() - self.last >= self.every_s

    def __call__(self, counted: int) -> None:
        if not self.due():
            return
        self.last = now = self.clock()
        m, s = divmod(int(now - self.start), 60)
        self.out(f"{self.label}: {int(counted)} of {self.n} episodes, {m}:{s:02d} elapsed", flush=True)


def reset_memory(policy, dones=None) -> None:
    """Clear a recurrent policy's memory (``is_recurrent``: rsl-rl's ``RNNModel``, an exported recurrent
    :class:`balance.deploy.Policy`): all of it (``dones`` None: a test or an episode starts) or that of the worlds
    whose episode has just ended (``dones``: the env's done flags; their next observation is a new episode's
    first). Nothing for a feed-forward policy."""
    if not getattr(policy, "is_recurrent", False):
        return
    if dones is None:
        policy.reset()
    else:
        policy.reset(dones)


def run_episode(
    env,
    policy,
    rng: np.random.Generator,
    push: PushSchedule | None = None,
    max_steps: int | None = None,
    after_step=None,
) -> dict:
    """One episode of a one-world env (``env.reset(rng) -> obs``; ``env.step(action, force, coverage=1) -> (obs,
    reward, reason bits)`` with ``force`` [N] at the torso COM, world frame, or None, acting for the part
    ``coverage`` of the step, from its start) until a failure, a time-out, a
    non-finite state or ``max_steps`` steps (censored). With ``push``, a fresh direction from ``rng`` at the start
    of each push window and the force of the episode's own step. ``after_step(t)`` is called with the 0-based index
    of every step once the env has taken it (to read its state). Returns length, last_t (0-based index of the final
    step), reward (sum), reason (bits of the final step), failed, censored."""
    obs = env.reset(rng)
    reset_memory(policy)
    total, t, direction = 0.0, 0, np.zeros(3)
    reason = 0
    while max_steps is None or t < max_steps:
        if push is None:
            obs, r, reason = env.step(policy(obs), None)
        else:
            if push.new_direction(t):
                direction = push.draw(rng)
            obs, r, reason = env.step(policy(obs), push.force_at(t, direction), push.coverage(t))
        if after_step is not None:
            after_step(t)
        total += r
        if reason & (FAILURES | TIME_OUT | NON_FINITE):
            return dict(
                length=t + 1, last_t=t, reward=total, reason=reason, failed=bool(reason & FAILURES), censored=False
            )
        t += 1
    return dict(length=t, last_t=t, reward=total, reason=reason, failed=False, censored=True)


def _quotas(n: int, slots: int, device):
    import torch

    q = torch.full((slots,), n // slots, dtype=torch.long, device=device)
    q[: n % slots] += 1
    return q


def collect_episodes(
    env,
    policy,
    n: int,
    *,
    before_step=None,
    sampling: str = "quota",
    max_steps: int | None = None,
    check_every: int = 16,
    progress: Progress | None = None,
) -> dict[str, np.ndarray]:
    """Run ``policy`` on ``env`` until exactly ``n`` episodes are counted (see the module docstring).

    ``before_step(t)`` is called with the 0-based episode step index of every env (``env.episode_length_buf``)
    before each step (the tolerance test sets its push there). Returns per-episode arrays: ``reward`` (sum),
    ``length`` (steps), ``failed`` (ended by a failure condition), ``truncated`` (time-out or the env's NaN guard),
    ``last_t`` (0-based index of the final step), ``slot`` and ``censored`` (still running at ``max_steps``).
    ``progress`` (:class:`Progress`) is told the episodes counted every ``check_every`` steps when it is due.
    """
    import torch

    if sampling not in SAMPLINGS:
        raise ValueError(f"sampling={sampling!r} is not allowed; allowed: {', '.join(SAMPLINGS)}")
    dev, E = env.device, env.num_envs
    if n <= 0:
        return {k: np.zeros(0) for k in ("reward", "length", "failed", "truncated", "last_t", "slot", "censored")}
    env.reset_all()
    env.push_force.zero_()
    obs = env.get_observations()
    reset_memory(policy)
    ret = torch.zeros(E, dtype=torch.float64, device=dev)
    length = torch.zeros(E, dtype=torch.long, device=dev)
    quota = _quotas(n, E, dev) if sampling == "quota" else None
    width = int(quota.max()) if quota is not None else 0
    count = torch.zeros(E, dtype=torch.long, device=dev)
    rows = torch.arange(E, device=dev)
    buf = {
        k: torch.zeros(E, max(width, 1), dtype=dt, device=dev)
        for k, dt in (
            ("reward", torch.float64),
            ("length", torch.long),
            ("failed", torch.bool),
            ("truncated", torch.bool),
            ("last_t", torch.long),
        )
    }
    first: list[dict] = []  # sampling="first": host-side records in finishing order
    steps = 0
    with torch.inference_mode():
        while True:
            t = env.episode_length_buf.clone()
            if before_step is not None:
                before_step(t)
            obs, rew, dones, extras = env.step(policy(obs))
            reset_memory(policy, dones)
            steps += 1
            ret += rew.double()
            length += 1
            d = dones.bool()
            to = extras["time_outs"].bool() & d
            if quota is not None:
                rec = d & (count < quota)
                col = count.clamp(max=width - 1)
                for k, v in (
                    ("reward", ret),
                    ("length", length),
                    ("failed", d & ~to),
                    ("truncated", to),
                    ("last_t", t),
                ):
                    buf[k][rows, col] = torch.where(rec, v, buf[k][rows, col])
                count += rec.long()
            elif bool(d.any()):
                for i in d.nonzero().flatten().tolist():
                    if len(first) < n:
                        first.append(
                            dict(
                                reward=float(ret[i]),
                                length=int(length[i]),
                                failed=bool(d[i] & ~to[i]),
                                truncated=bool(to[i]),
                                last_t=int(t[i]),
                                slot=i,
                            )
                        )
            ret = torch.where(d, torch.zeros_like(ret), ret)
            length = torch.where(d, torch.zeros_like(length), length)
            if steps % check_every == 0 or quota is None:
                if (quota is not None and bool((count >= quota).all())) or (quota is None and len(first) >= n):
                    break
                if progress is not None and progress.due():
                    progress(int(torch.minimum(count, quota).sum()) if quota is not None else len(first))
            if max_steps is not None and steps >= max_steps:
                break
    env.push_force.zero_()
    cur_t = env.episode_length_buf.clone()
    if quota is not None:
        out = {k: [] for k in ("reward", "length", "failed", "truncated", "last_t", "slot", "censored")}
        c, q = count.cpu().numpy(), quota.cpu().numpy()
        host = {k: v.cpu().numpy() for k, v in buf.items()}
        rl, ln, ct = ret.cpu().numpy(), length.cpu().numpy(), cur_t.cpu().numpy()
        for i in range(E):
            for j in range(min(c[i], q[i])):
                for k in host:
                    out[k].append(host[k][i, j])
                out["slot"].append(i)
                out["censored"].append(False)
            if c[i] < q[i]:  # max_steps reached: the running episode counts as censored
                out["reward"].append(rl[i]), out["length"].append(ln[i]), out["failed"].append(False)
                out["truncated"].append(False), out["last_t"].append(ct[i]), out["slot"].append(i)
                out["censored"].append(True)
        res = {k: np.asarray(v) for k, v in out.items()}
    else:
        res = {
            k: np.asarray([r[k] for r in first]) for k in ("reward", "length", "failed", "truncated", "last_t", "slot")
        }
        res["censored"] = np.zeros(len(first), dtype=bool)
    res["steps"] = steps
    return res


def validation_summary(reward, length, failures: int, time_outs: int, non_finite: int, max_episode_length: int) -> dict:
    """Table VI "Reward" and "Steps" of finished episodes (per-episode reward sums and lengths): mean, population
    std, min and max, and the counts of episode ends given."""
    m = len(length)
    return {
        "episodes": int(m),
        "max_episode_length": int(max_episode_length),
        "reward_mean": _mean(reward),
        "reward_std": _std(reward),
        "steps_mean": _mean(length),
        "steps_std": _std(length),
        "steps_min": int(np.min(length)) if m else None,
        "steps_max": int(np.max(length)) if m else None,
        "failures": int(failures),
        "time_outs": int(time_outs),
        "non_finite": int(non_finite),
    }


def tolerance_summary(
    schedule: PushSchedule, step_dt: float, survived, last_t, censored, non_finite: int, length
) -> dict:
    """Table VI "Tolerance" of finished episodes: ``survived`` (:meth:`PushSchedule.survived` of each episode's
    ``last_t``), mean ± std, min, max; the force that felled them (the push of their last window, censored ones
    left out), how many fell before the first push, were censored, or hit the non-finite guard; steps alive."""
    survived, censored = np.asarray(survived), np.asarray(censored, dtype=bool)
    # a censored episode survived every push whose window completed: (t // interval) pushes, the last one at
    # (t // interval - 1) * increment, i.e. survived() of its current step count
    level = np.floor_divide(np.asarray(last_t), schedule.interval)
    fatal = level * schedule.increment
    m = len(survived)
    ours = schedule.protocol == "ours"
    return {
        "episodes": int(m),
        "push_protocol": schedule.protocol,
        "protocol_label": schedule.label,
        "counted": "last force survived" if ours else "the next force after the last one applied (the reference's)",
        "push_dir": schedule.direction if ours else "3d (normalised Gaussian)",
        "push_duration_steps": int(schedule.duration) if ours else schedule.duration_s / step_dt,
        "push_duration_s": float(schedule.duration * step_dt if ours else schedule.duration_s),
        "push_interval_steps": int(schedule.interval),
        "push_increment_n": float(schedule.increment),
        "push_point": "torso_link COM (the robot's root), world frame",
        "tolerance_mean": _mean(survived),
        "tolerance_std": _std(survived),
        "tolerance_min": float(survived.min()) if m else None,
        "tolerance_max": float(survived.max()) if m else None,
        "fatal_force_mean": _mean(fatal[~censored]) if m else None,
        "fell_before_first_push": int(((level == 0) & ~censored).sum()),
        "censored": int(censored.sum()),
        "non_finite": int(non_finite),
        "steps_alive_mean": _mean(length),
    }


def _check_capacity(env) -> None:
    """An evaluation on overflowing physics has no result: :class:`~balance.scene.CapacityError` (envs without the
    check, e.g. test doubles, pass)."""
    check = getattr(env, "check_capacity", None)
    if check is not None:
        check()


def validation_episodes(env, policy, n: int, sampling: str = "quota", progress: Progress | None = None) -> dict:
    """Table VI "Reward" and "Steps": mean ± std over ``n`` episodes (``env`` with its time limit)."""
    t0 = time.time()
    r = collect_episodes(env, policy, n, sampling=sampling, progress=progress)
    _check_capacity(env)
    out = validation_summary(
        r["reward"],
        r["length"],
        r["failed"].sum(),
        time_outs=(r["truncated"] & (r["length"] >= env.max_episode_length)).sum(),
        non_finite=(r["truncated"] & (r["length"] < env.max_episode_length)).sum(),
        max_episode_length=env.max_episode_length,
    )
    out.update(env_steps=int(r["steps"]) * env.num_envs, wall_time_s=round(time.time() - t0, 3))
    return out


def tolerance_episodes(
    env,
    policy,
    n: int,
    schedule: PushSchedule,
    seed: int = 0,
    sampling: str = "quota",
    max_steps: int = 24000,
    progress: Progress | None = None,
) -> dict:
    """Table VI "Tolerance": the last push force survived [N], mean ± std over ``n`` episodes. ``env`` must have
    no time limit (``time_out=False``). Episodes still up after ``max_steps`` steps count as censored at the last
    force they survived."""
    import torch

    if getattr(env.cfg, "time_out", True):
        raise ValueError("the tolerance test needs an env without a time limit (time_out=False)")
    t0 = time.time()
    gen = torch.Generator(device=env.device)
    gen.manual_seed(int(seed))
    dirs = schedule.directions(env.num_envs, gen, env.device)

    def before_step(t):
        new = schedule.new_direction(t)
        dirs.copy_(torch.where(new.unsqueeze(1), schedule.directions(env.num_envs, gen, env.device), dirs))
        f = schedule.force(t, dirs)
        env.push_force.copy_(f.to(env.push_force.dtype))
        if schedule.protocol != "ours":  # ours acts for whole steps: coverage stays 1
            env.push_coverage.copy_(schedule.coverage(t).to(env.push_coverage.dtype))

    try:
        r = collect_episodes(
            env, policy, n, before_step=before_step, sampling=sampling, max_steps=max_steps, progress=progress
        )
    finally:
        env.push_coverage.fill_(1.0)
    _check_capacity(env)
    survived = schedule.survived(torch.as_tensor(r["last_t"]).long()).numpy()
    out = tolerance_summary(
        schedule, env.step_dt, survived, r["last_t"], r["censored"], r["truncated"].sum(), r["length"]
    )
    out.update(env_steps=int(r["steps"]) * env.num_envs, wall_time_s=round(time.time() - t0, 3))
    return out


def _mean(x) -> float | None:
    x = np.asarray(x, dtype=np.float64)
    return float(x.mean()) if x.size else None


def _std(x) -> float | None:
    """Population std (numpy's default, ddof=0) over episodes."""
    x = np.asarray(x, dtype=np.float64)
    return float(x.std()) if x.size else None


def table_vi_row(mode: str, validation: dict | None, tolerance: dict | None, *more: dict | None) -> str:
    """``| mode | reward | steps | tolerance | ...`` as in the paper's Table VI (mean ± std, rounded); one tolerance
    column per protocol given (:func:`table_vi_header` names them)."""

    def pm(d, key):
        if not d or d.get(f"{key}_mean") is None:
            return "–"
        return f"{d[f'{key}_mean']:.0f} ± {d[f'{key}_std']:.0f}"

    tols = " | ".join(pm(t, "tolerance") for t in (tolerance, *more))
    return f"| {mode} | {pm(validation, 'reward')} | {pm(validation, 'steps')} | {tols} |"


TABLE_VI_HEADER = "| Control mode | Reward | Steps | Tolerance [N] |\n|---|---|---|---|"


def table_vi_header(labels=("ours",)) -> str:
    """The Table VI header for tolerance columns of the protocols ``labels`` (:attr:`PushSchedule.label`)."""
    if list(labels) == ["ours"]:
        return TABLE_VI_HEADER
    cols = " | ".join(f"Tolerance [N], {lab}" for lab in labels)
    return f"| Control mode | Reward | Steps | {cols} |\n|---|---|---|" + "---|" * len(labels)
