"""The training config: Hydra composition of ``configs/``, the device and seeding, validation, and the rsl-rl 5.5.1
train dicts (PPO, paper Table II; ``algo=distill``: rsl-rl's ``Distillation``) with the env keywords they go with;
and a resumed run's saved config with the user's overrides on top (:func:`apply_overrides`).

:mod:`balance.training` (``train.py``) and :mod:`balance.batched` (``seeds=[...]``) build their runs from it.
"""

from __future__ import annotations

import random
import sys

import numpy as np

from .runs import REPO_ROOT, UsageError

CONFIG_DIR = REPO_ROOT / "configs"
GROUPS = {"task": "task", "mode": "mode", "train": "algo"}  # Hydra group -> the key its file sets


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


# ---------------------------------------------------------------------------------------------------- resume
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
