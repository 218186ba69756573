"""PPO training of the balance task with rsl-rl 5.5.1 (paper Table II, reference config §10).

``train.py`` is a thin Hydra front end over :func:`run`; tests compose the same config with :func:`compose`.

A run directory ``runs/<mode>/<YYYYmmdd-HHMMSS>_s<seed>/`` holds

* ``config.yaml``: the fully resolved config (also stored in every checkpoint's ``infos["config"]``);
* ``model_<it>.pt``: rsl-rl checkpoints, written atomically (temp file in the same folder, then ``os.replace``);
  ``iter`` is the index of the last finished iteration, so a resume starts at ``iter + 1``;
* ``metrics.csv``: one row per iteration (see :data:`METRIC_COLUMNS`), appended on resume;
* TensorBoard event files and rsl-rl's ``git/`` diffs.

``seeds=[...]`` (seed-batched training, :mod:`balance.batched`) writes one such directory per seed.
"""

from __future__ import annotations

import contextlib
import csv
import datetime
import io
import math
import os
import random
import re
import sys
import time
import warnings
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
CONFIG_DIR = REPO_ROOT / "configs"
GROUPS = {"task": "task", "mode": "mode", "train": "algo"}  # Hydra group -> the key its file sets
CHECKPOINT_RE = re.compile(r"^model_(\d+)\.pt$")


class StopTraining(Exception):
    """Raised by :class:`RunLogger` after the iteration that passes ``stop_after_s``."""


from .cli import UsageError  # noqa: E402,F401  (the front ends' error type, re-exported)


def quiet() -> None:
    """Silence Warp's per-module load lines and Newton's joint-order notice (front ends only)."""
    import warp as wp

    if hasattr(wp, "LOG_WARNING"):
        wp.config.log_level = wp.LOG_WARNING  # warp >= 1.19 (config.quiet is gone)
    wp.config.quiet = True
    warnings.filterwarnings("ignore", message="Joint order is not in depth-first")


# ---------------------------------------------------------------------------------------------------- config
def compose(overrides=()):
    """The composed Hydra config (``configs/config.yaml`` + groups, typed by :mod:`balance.config`'s schema) for a
    list of ``key=value`` overrides; a bad key or value is a :class:`UsageError` of one line."""
    from . import config

    try:
        return config.compose(overrides)
    except config.ConfigError as e:
        raise UsageError(str(e)) from None


def _one_line(msg: str) -> str:
    """Hydra's multi-line composition errors as one line (option lists joined by commas)."""
    msg = msg.split("Config search path:")[0]
    head, *rest = [ln.strip() for ln in msg.strip().splitlines() if ln.strip()]
    out = head
    for ln in rest:
        if ln.endswith(":"):
            out += "; " + ln
        elif out.endswith((":", ".")):
            out += " " + ln
        else:
            out += (", " if "Available options" in out else "; ") + ln
    return out


def resolve_device(device: str | None) -> str:
    """``None``/``"auto"``: ``cuda:0`` when there is one, else ``cpu`` with a one-line warning."""
    import torch

    if device in (None, "", "auto"):
        if torch.cuda.is_available():
            return "cuda:0"
        print("warning: no CUDA device found; running on the CPU", file=sys.stderr)
        return "cpu"
    device = str(device)
    if device == "cuda":
        device = "cuda:0"
    if device.startswith("cuda"):
        ordinal = int(device.split(":")[1]) if ":" in device else 0
        if not torch.cuda.is_available() or ordinal >= torch.cuda.device_count():
            raise UsageError(f"device {device!r} is not available here; pass device=cpu (or leave device unset)")
    elif device != "cpu":
        raise UsageError(f"device {device!r} is not allowed; use cpu, cuda or cuda:<n>")
    return device


def seed_everything(seed: int) -> None:
    """Seed python's random, numpy and torch (all devices)."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def env_overrides(cfg) -> dict:
    """:func:`balance.make_env` keyword overrides (EnvConfig fields but mode and num_envs) from a training config,
    read by :func:`balance.config.load_run_config` (a saved config that lacks a newer setting gets the value it was
    trained with, :data:`balance.config.LEGACY`)."""
    from .config import load_run_config

    env = load_run_config(_plain(cfg)).env_config().to_dict()
    del env["mode"], env["num_envs"]
    return env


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


def num_mini_batches(cfg, num_envs: int) -> int:
    """Table II's mini-batch of 32768 transitions: ``max(1, num_envs * horizon // mini_batch_size)``."""
    if cfg.get("num_mini_batches") is not None:
        return max(1, int(cfg.num_mini_batches))
    return max(1, num_envs * int(cfg.num_steps_per_env) // int(cfg.mini_batch_size))


ALGOS = ("ppo", "distill")
LOSS_TYPES = ("mse", "huber")
NEEDS_TEACHER = "algo=distill needs teacher=<checkpoint or run dir of a privileged (obs=paper) policy>"


def _gaussian_mlp(hidden_dims, activation, obs_normalization, init_std) -> dict:
    return dict(class_name="MLPModel", hidden_dims=list(hidden_dims), activation=str(activation),
                obs_normalization=bool(obs_normalization),
                distribution_cfg={"class_name": "GaussianDistribution", "init_std": float(init_std),
                                  "std_type": "scalar"})


def rslrl_config(cfg, num_envs: int) -> dict:
    """The rsl-rl 5.5.1 ``OnPolicyRunner`` train config for a training config (``algo=distill``: rsl-rl's
    ``Distillation`` with a ``student`` on the actor observation and a ``teacher`` on the privileged one)."""
    if cfg.get("algo", "ppo") == "distill":
        return distill_config(cfg)
    model = dict(class_name="MLPModel", hidden_dims=list(cfg.hidden_dims), activation=str(cfg.activation),
                 obs_normalization=bool(cfg.obs_normalization))
    return {
        **_runner_settings(cfg, {"actor": ["policy"], "critic": ["critic"]}, f"{cfg.mode} s{cfg.seed}"),
        "algorithm": {
            "class_name": PPO_UPDATES[cfg.get("ppo_update") or "rsl_rl"],
            "learning_rate": float(cfg.learning_rate),
            "schedule": str(cfg.schedule),
            "desired_kl": float(cfg.desired_kl),
            "clip_param": float(cfg.clip_param),
            "entropy_coef": float(cfg.entropy_coef),
            "gamma": float(cfg.gamma),
            "lam": float(cfg.lam),
            "num_learning_epochs": int(cfg.num_learning_epochs),
            "num_mini_batches": num_mini_batches(cfg, num_envs),
            "value_loss_coef": float(cfg.value_loss_coef),
            "max_grad_norm": float(cfg.max_grad_norm),
            "use_clipped_value_loss": bool(cfg.use_clipped_value_loss),
            "normalize_advantage_per_mini_batch": bool(cfg.normalize_advantage_per_mini_batch),
        },
        "actor": _gaussian_mlp(cfg.hidden_dims, cfg.activation, cfg.obs_normalization, cfg.init_std),
        "critic": dict(model),
    }


def _runner_settings(cfg, obs_groups: dict, run_name: str) -> dict:
    """The runner keys PPO and distillation share (critic / teacher: the full Table III state)."""
    return {
        "num_steps_per_env": int(cfg.num_steps_per_env),
        "save_interval": int(cfg.save_interval),
        "obs_groups": obs_groups,
        "logger": "tensorboard",
        "run_name": run_name,
        "check_for_nan": False,  # the env has its own NaN guard (termination reason non_finite)
        "torch_compile_mode": cfg.get("torch_compile_mode"),
    }


def distill_config(cfg) -> dict:
    """``algo=distill``: the student (this config's network, fixed noise ``init_std`` while collecting) reads the
    actor observation ("policy"), the teacher (``teacher_model``, the teacher run's actor) the privileged Table III
    state ("critic", the same numbers a privileged actor reads)."""
    t = cfg.get("teacher_model")
    if not t:
        raise UsageError(NEEDS_TEACHER)
    return {
        **_runner_settings(cfg, {"student": ["policy"], "teacher": ["critic"]}, f"{cfg.mode} s{cfg.seed} distill"),
        "algorithm": {
            "class_name": "Distillation",
            "learning_rate": float(cfg.learning_rate),
            "num_learning_epochs": int(cfg.num_learning_epochs),
            "gradient_length": int(cfg.gradient_length),
            "max_grad_norm": float(cfg.max_grad_norm),
            "loss_type": str(cfg.loss_type),
        },
        "student": _gaussian_mlp(cfg.hidden_dims, cfg.activation, cfg.obs_normalization, cfg.init_std),
        "teacher": _gaussian_mlp(t["hidden_dims"], t["activation"], t["obs_normalization"], t["init_std"]),
    }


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


def _plain(node):
    from omegaconf import DictConfig, ListConfig, OmegaConf

    if isinstance(node, (DictConfig, ListConfig)):
        return OmegaConf.to_container(node, resolve=True)
    return node


COMPILE_MODES = (None, "default", "max-autotune-no-cudagraphs")  # rsl-rl rejects the CUDA-graph modes
#: ppo_update -> the rsl-rl algorithm class
PPO_UPDATES = {"rsl_rl": "PPO", "sync_free": "balance.fast_ppo:SyncFreePPO", "graph": "balance.fast_ppo:GraphPPO"}


def _validate(cfg) -> None:
    algo = cfg.get("algo", "ppo")
    if algo not in ALGOS:
        raise UsageError(f"algo={algo!r} is not allowed; allowed: {', '.join(ALGOS)} (train=ppo | train=distill)")
    if algo == "distill":
        g = cfg.get("gradient_length")
        if not isinstance(g, int) or isinstance(g, bool) or g < 1:
            raise UsageError(f"gradient_length={g!r} is not allowed; it must be an integer >= 1")
        if (int(cfg.num_learning_epochs) * int(cfg.num_steps_per_env)) % g:
            raise UsageError(f"gradient_length={g} must divide num_learning_epochs x num_steps_per_env = "
                             f"{int(cfg.num_learning_epochs) * int(cfg.num_steps_per_env)} (else rollout steps are "
                             "never learned from)")
        if cfg.get("loss_type") not in LOSS_TYPES:
            raise UsageError(f"loss_type={cfg.get('loss_type')!r} is not allowed; allowed: {', '.join(LOSS_TYPES)}")
    final = cfg.get("learning_rate_final")
    if final is not None:
        if algo != "distill":
            raise UsageError("learning_rate_final is for train=distill only (PPO sets its rate with "
                             "schedule=adaptive | fixed)")
        if isinstance(final, bool) or not isinstance(final, (int, float)) or final <= 0:
            raise UsageError(f"learning_rate_final={final!r} is not allowed; it must be a number > 0 or null")
    if cfg.schedule not in ("adaptive", "fixed"):
        raise UsageError(f"schedule={cfg.schedule!r} is not allowed; allowed: adaptive, fixed")
    if cfg.console not in ("line", "full"):
        raise UsageError(f"console={cfg.console!r} is not allowed; allowed: line, full")
    for key in ("num_envs", "num_steps_per_env", "save_interval", "num_learning_epochs", "mini_batch_size"):
        v = cfg.get(key)
        if not isinstance(v, int) or isinstance(v, bool) or v < 1:
            raise UsageError(f"{key}={v!r} is not allowed; it must be an integer >= 1")
    if (cfg.get("env") or {}).get("seeds") is not None:
        raise UsageError("env.seeds is set only by seed-batched training; pass seeds=[...] instead")
    if cfg.get("torch_compile_mode") not in COMPILE_MODES:
        raise UsageError(f"torch_compile_mode={cfg.get('torch_compile_mode')!r} is not allowed; allowed: null, "
                         + ", ".join(m for m in COMPILE_MODES if m))
    if (cfg.get("ppo_update") or "rsl_rl") not in PPO_UPDATES:
        raise UsageError(f"ppo_update={cfg.get('ppo_update')!r} is not allowed; allowed: {', '.join(PPO_UPDATES)}")
    stop = cfg.get("stop_after_s")
    if stop is not None and (isinstance(stop, bool) or not isinstance(stop, (int, float)) or stop <= 0):
        raise UsageError(f"stop_after_s={stop!r} is not allowed; it must be a number of seconds > 0 or null")
    if not isinstance(cfg.max_iterations, int) or cfg.max_iterations < 0:
        raise UsageError(f"max_iterations={cfg.max_iterations!r} is not allowed; it must be an integer >= 0")


def learning_rate_at(cfg, it: int) -> float | None:
    """The distillation's learning rate for iteration ``it`` when ``learning_rate_final`` is set: linear from
    ``learning_rate`` at iteration 0 to ``learning_rate_final`` at ``max_iterations - 1`` (held there after);
    ``None`` for a constant rate."""
    final = cfg.get("learning_rate_final")
    if final is None:
        return None
    lr0, last = float(cfg["learning_rate"]), max(int(cfg["max_iterations"]) - 1, 1)
    return lr0 + (float(final) - lr0) * min(max(it, 0), last) / last


# ---------------------------------------------------------------------------------------------------- checkpoints
def find_checkpoint(path: str | os.PathLike) -> Path:
    """A checkpoint file as given, or the latest ``model_<it>.pt`` (highest ``it``) of a run directory."""
    p = Path(path).expanduser()
    if p.is_dir():
        found = sorted((int(m.group(1)), f) for f in p.iterdir() if (m := CHECKPOINT_RE.match(f.name)))
        if not found:
            raise UsageError(f"no checkpoint (model_<iteration>.pt) in {p}")
        return found[-1][1]
    if not p.is_file():
        raise UsageError(f"checkpoint {p} does not exist")
    return p


def load_checkpoint(path: Path, map_location="cpu") -> dict:
    """``torch.load`` an rsl-rl checkpoint; a missing, unreadable or foreign file is a :class:`UsageError`."""
    import torch

    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=False)
    except Exception as e:  # truncated zip, pickle garbage, wrong format
        msg = (str(e).splitlines() or ["unreadable"])[0].split(". ")[0][:160]
        raise UsageError(f"checkpoint {path} is corrupt or not a checkpoint ({type(e).__name__}: {msg})") from None
    needed = ("actor_state_dict", "critic_state_dict", "optimizer_state_dict", "iter")
    distilled = ("student_state_dict", "teacher_state_dict", "optimizer_state_dict", "iter")  # algo=distill
    if not isinstance(ckpt, dict) or (any(k not in ckpt for k in needed) and any(k not in ckpt for k in distilled)):
        raise UsageError(f"checkpoint {path} is not an rsl-rl 5.x checkpoint (it lacks {', '.join(needed)})")
    return ckpt


def policy_state_dict(ckpt: dict) -> dict:
    """The acting policy's weights: PPO's actor, or a distilled student."""
    return ckpt["actor_state_dict"] if "actor_state_dict" in ckpt else ckpt["student_state_dict"]


def checkpoint_config(ckpt: dict, path: Path) -> dict:
    """The training config of a checkpoint: ``infos["config"]``, else the ``config.yaml`` beside it."""
    infos = ckpt.get("infos") or {}
    if isinstance(infos, dict) and isinstance(infos.get("config"), dict):
        return infos["config"]
    beside = path.parent / "config.yaml"
    if beside.is_file():
        import yaml

        with open(beside) as f:
            return yaml.safe_load(f)
    raise UsageError(f"checkpoint {path} carries no config and there is no config.yaml beside it")


def atomic_write(path: Path, write) -> None:
    """``write(tmp_path)`` into a temp file in ``path``'s folder, then ``os.replace`` it onto ``path``."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp{os.getpid()}")
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


def _write_yaml(path: Path, data: dict) -> None:
    import yaml

    def write(tmp):
        with open(tmp, "w") as f:
            yaml.safe_dump(data, f, sort_keys=False)

    atomic_write(path, write)


# ---------------------------------------------------------------------------------------------------- runner
from rsl_rl.runners import OnPolicyRunner  # noqa: E402
from rsl_rl.utils.logger import Logger  # noqa: E402

TERM_NAMES = ("board_level", "upright", "board_velocity", "foot")  # balance.kernels.rewards.TERMS
REASON_NAMES = ("torso_low", "board_ground", "foot_far", "board_yaw", "body_ground", "time_out", "non_finite")
#: metrics.csv columns, one row per iteration
METRIC_COLUMNS = (
    ["iteration", "env_steps", "wall_time_s", "steps_per_s", "collect_time_s", "learn_time_s",
     "mean_reward", "mean_episode_length"]
    + [f"reward_{t}" for t in TERM_NAMES] + ["reward_total"]
    + ["episodes", "failures", "time_outs"] + [f"ends_{r}" for r in REASON_NAMES]
    + ["learning_rate", "loss_value", "loss_surrogate", "loss_entropy", "action_std",
       "loss_behavior"]  # algo=distill: the student's regression loss on the teacher's actions
)


class RunLogger(Logger):
    """rsl-rl's logger (TensorBoard) plus ``metrics.csv`` and one console line per iteration."""

    def __init__(self, *args, csv_path: Path, console: str = "line", env_steps: int = 0, wall_time: float = 0.0,
                 **kwargs):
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

    def log(self, it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
            rnd_weight, **kwargs):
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
        with contextlib.redirect_stdout(io.StringIO()) if self.console == "line" else contextlib.nullcontext():
            super().log(it, start_it, total_it, collect_time, learn_time, loss_dict, learning_rate, action_std,
                        rnd_weight, **kwargs)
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
            "iteration": it, "env_steps": self.env_steps, "wall_time_s": round(self.wall_time, 3),
            "steps_per_s": round(sps, 1), "collect_time_s": round(collect_time, 4),
            "learn_time_s": round(learn_time, 4), "mean_reward": mean_rew, "mean_episode_length": mean_len,
            "reward_total": means.get("Episode_Reward/total", math.nan),
            "episodes": episodes, "failures": episodes - time_outs, "time_outs": time_outs,
            "learning_rate": learning_rate, "loss_value": loss_dict.get("value", math.nan),
            "loss_surrogate": loss_dict.get("surrogate", math.nan), "loss_entropy": loss_dict.get("entropy", math.nan),
            "action_std": float(action_std.detach().mean()), "loss_behavior": loss_dict.get("behavior", math.nan),
        }
        for t in TERM_NAMES:
            row[f"reward_{t}"] = means.get(f"Episode_Reward/{t}", math.nan)
        for r in REASON_NAMES:
            row[f"ends_{r}"] = int(round(vals.get(f"Episode_Termination/{r}", 0.0)))
        self._append_row(row)
        if self.after_iteration is not None:
            self.after_iteration(it)
        if self.console == "line":
            done = it + 1 - start_it
            eta = statistics.mean(self._iter_times) * (total_it - start_it - done)
            print(f"{self.label}it {it:>5}/{total_it - 1}  {sps:>9,.0f} steps/s  reward {mean_rew:8.2f}  "
                  f"len {mean_len:7.1f}  fail {episodes - time_outs:>4} t/o {time_outs:>4}  lr {learning_rate:.2e}  "
                  + (f"value {row['loss_value']:.3g}" if math.isnan(row["loss_behavior"]) else
                     f"behavior {row['loss_behavior']:.3g}")
                  + f"  {_hms(self.wall_time)} elapsed  ETA {_hms(eta)}", flush=True)
        if self.stop_at is not None and time.time() >= self.stop_at:
            raise StopTraining(it)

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


class BalanceRunner(OnPolicyRunner):
    """``OnPolicyRunner`` with atomic checkpoints that carry the run's config, and :class:`RunLogger`."""

    def __init__(self, env, train_cfg: dict, log_dir: str | None, device: str, *, config: dict | None = None,
                 console: str = "line", env_steps: int = 0, wall_time: float = 0.0):
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints both networks
            super().__init__(env, train_cfg, log_dir=log_dir, device=device)
        self.config = config or {}
        if log_dir is not None:
            self.logger = RunLogger(
                log_dir=log_dir, cfg=self.cfg, env_cfg=env.cfg, num_envs=env.num_envs,
                is_distributed=self.is_distributed, gpu_world_size=self.gpu_world_size,
                gpu_global_rank=self.gpu_global_rank, device=self.device,
                csv_path=Path(log_dir) / "metrics.csv", console=console, env_steps=env_steps, wall_time=wall_time)
            self.logger.git_status_repos = [str(REPO_ROOT)]  # not rsl_rl's install (a pip package)
            self.logger.after_iteration = lambda it: self.set_learning_rate(it + 1)

    def set_learning_rate(self, it: int) -> None:
        """Apply :func:`learning_rate_at` for iteration ``it`` to the optimizer (nothing for a constant rate)."""
        lr = learning_rate_at(self.config, it) if self.config else None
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

    def save(self, path: str, infos: dict | None = None) -> None:
        """rsl-rl's checkpoint dict, written to a temp file in the same folder and renamed (atomic)."""
        import torch

        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        saved["infos"] = self.infos() if infos is None else infos
        atomic_write(Path(path), lambda tmp: torch.save(saved, tmp))
        self.logger.save_model(path, self.current_learning_iteration)


# ---------------------------------------------------------------------------------------------------- run
def default_run_dir(cfg, stamp: str | None = None) -> Path:
    stamp = stamp or datetime.datetime.now().strftime("%Y%m%d-%H%M%S")
    return REPO_ROOT / "runs" / str(cfg.mode) / f"{stamp}_s{cfg.seed}"


def apply_overrides(saved: dict, overrides) -> "DictConfig":  # noqa: F821
    """The saved config of a resumed run with the user's explicit overrides applied on top. A saved
    ``stop_after_s`` is dropped: a time budget belongs to the command that gave it, not to the run."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from omegaconf import OmegaConf

    saved = dict(saved)
    if "stop_after_s" in saved:
        saved["stop_after_s"] = None
    cfg = OmegaConf.create(saved)
    try:
        parsed = OverridesParser.create().parse_overrides(list(overrides))
    except Exception as e:
        raise UsageError(_one_line(str(e))) from None
    for ov in parsed:
        key = ov.key_or_group
        if key in ("resume", "hydra") or key.startswith("hydra."):
            continue
        value = ov.value()
        if key in GROUPS:
            have = saved.get(GROUPS[key])
            if str(value) != str(have):
                raise UsageError(f"{key}={value} does not match the resumed run ({GROUPS[key]}={have})")
            continue
        if ov.is_delete():
            raise UsageError(f"~{key} cannot be used with resume")
        if OmegaConf.select(cfg, key, default="__missing__") == "__missing__" and not ov.is_add():
            raise UsageError(f"unknown key {key!r} in the resumed run's config")
        OmegaConf.update(cfg, key, value, merge=True, force_add=True)
    return cfg


from .scene import CapacityError  # noqa: E402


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


def _truncate_metrics(path: Path, start_it: int) -> None:
    """Drop rows of iterations >= ``start_it`` (a resume from an earlier checkpoint redoes them)."""
    if not path.exists():
        return
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return
    keep = [rows[0]] + [r for r in rows[1:] if r and int(r[0]) < start_it]
    if len(keep) == len(rows):
        return

    def write(tmp):
        with open(tmp, "w", newline="") as f:
            csv.writer(f).writerows(keep)

    atomic_write(path, write)


def main(overrides=()) -> Path:
    """In-process entry point (tests): compose ``configs/`` with ``overrides`` and :func:`run`."""
    return run(compose(overrides), overrides)
