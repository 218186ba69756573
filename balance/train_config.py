"""The training config of a run: its typed tree (:func:`typed`; composition and every check live in
:mod:`balance.config`) and the dict it is saved as (:func:`record`), the device and seeding, the rsl-rl 5.5.1 train
dicts (PPO, paper Table II; ``algo=distill``: rsl-rl's ``Distillation``) with the env keywords they go with; and a
resumed run's saved config with the user's overrides on top (:func:`apply_overrides`).

:mod:`balance.training` (``train.py``) and :mod:`balance.batched` (``seeds=[...]``) build their runs from it.
"""

from __future__ import annotations

import contextlib
import random
import sys

import numpy as np

from .config import (
    GROUPS,
    TRAIN_SCHEMAS,
    Algo,
    DistillConfig,
    EnvSettings,
    PpoUpdate,
    SensorNoiseStd,
    TrainConfig,
    UsageError,
    check_overrides,
    check_value,
    compose,  # noqa: F401  (the composed config of configs/, for train.py and the tests)
    load_run_config,
    parse_overrides,
    to_object,
)

NEEDS_TEACHER = "algo=distill needs teacher=<checkpoint or run dir of a privileged (obs=paper) policy>"
#: ppo_update -> the rsl-rl algorithm class
PPO_UPDATES = {
    PpoUpdate.RSL_RL: "PPO",
    PpoUpdate.SYNC_FREE: "balance.fast_ppo:SyncFreePPO",
    PpoUpdate.GRAPH: "balance.fast_ppo:GraphPPO",
}


def typed(cfg) -> TrainConfig:
    """The typed tree (:class:`~balance.config.TrainConfig` or :class:`~balance.config.DistillTrainConfig`) of a
    training config: a tree as it is, a composed config with every check run (:func:`balance.config.to_object`),
    a saved one (a dict or an untyped ``DictConfig``) as :func:`balance.config.load_run_config` reads it (a
    setting it lacks gets the value the run was trained with)."""
    return cfg if isinstance(cfg, TrainConfig) else to_object(cfg)


def record(tree: TrainConfig, **extra) -> dict:
    """The plain dict a run saves as ``config.yaml`` and in its checkpoints' ``infos["config"]``: the composed
    config's keys in the schema's order (tuples as lists), then ``extra`` (:data:`balance.config.RECORD_KEYS`)."""
    from omegaconf import OmegaConf

    return {**OmegaConf.to_container(OmegaConf.structured(tree)), **extra}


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


class RngState:
    """A copy of the global RNGs that training draws from: python's ``random``, numpy's legacy global, torch's CPU
    generator and, on CUDA, the device's generator. ``RngState(seed, device)`` holds them as
    :func:`seed_everything` leaves them; :meth:`active` swaps them in for a block (one policy of a seed-batched
    run); :meth:`capture` and :meth:`apply` read and set the global ones (a checkpoint's continuation state)."""

    def __init__(self, seed: int | None, device: str):
        self.cuda = _cuda_device(device)
        outer = self.capture(device)
        if seed is not None:
            seed_everything(int(seed))
        self.state = self.capture(device)
        self.apply(outer, device)

    @staticmethod
    def capture(device: str) -> list:
        """The global RNG states, as :meth:`apply` takes them."""
        import torch

        s = [random.getstate(), np.random.get_state(), torch.get_rng_state()]
        if (cuda := _cuda_device(device)) is not None:
            s.append(torch.cuda.get_rng_state(cuda))
        return s

    @staticmethod
    def apply(state: list, device: str) -> None:
        import torch

        random.setstate(state[0])
        np.random.set_state(state[1])
        torch.set_rng_state(state[2])
        if (cuda := _cuda_device(device)) is not None and len(state) > 3:
            torch.cuda.set_rng_state(state[3], cuda)

    @contextlib.contextmanager
    def active(self):
        """Swap these RNG states in for the block; afterwards store them and put the outer ones back."""
        outer = self.capture(self.cuda or "cpu")
        self.apply(self.state, self.cuda or "cpu")
        try:
            yield
        finally:
            self.state = self.capture(self.cuda or "cpu")
            self.apply(outer, self.cuda or "cpu")


def _cuda_device(device):
    import torch

    return torch.device(device) if str(device).startswith("cuda") else None


def env_overrides(cfg) -> dict:
    """:func:`balance.make_env` keyword overrides (EnvConfig fields but mode and num_envs) from a training config
    (:func:`typed`)."""
    env = typed(cfg).env_config().to_dict()
    del env["mode"], env["num_envs"]
    return env


def eval_env_overrides(
    run_cfg: dict,
    *,
    time_out: bool,
    max_episode_length: int,
    randomize: bool = False,
    scene: dict | None = None,
    roller_inertia_range=None,
    sensors: dict | None = None,
) -> dict:
    """:func:`balance.make_env` keyword overrides for evaluating a run (play.py, ``balance.sim2sim``): the run's env
    settings (:func:`env_overrides` of its config dict) with the evaluation's over them: randomization, time-out,
    episode length, ``scene`` settings over the run's, the roller inertia range (None: the run's) and ``sensors``
    (:func:`sensor_overrides`)."""
    from omegaconf import OmegaConf

    over = env_overrides(OmegaConf.create(run_cfg))
    over.update(
        randomize=bool(randomize),
        time_out=time_out,
        max_episode_length=int(max_episode_length),
        scene={**over["scene"], **(scene or {})},
        **(sensors or {}),
    )
    if roller_inertia_range is not None:
        over["roller_inertia_range"] = roller_inertia_range
    return over


def num_mini_batches(cfg, num_envs: int) -> int:
    """Table II's mini-batch of 32768 transitions: ``max(1, num_envs * horizon // mini_batch_size)``, unless
    ``num_mini_batches`` is set."""
    t = typed(cfg)
    if t.num_mini_batches is not None:
        return max(1, t.num_mini_batches)
    return max(1, num_envs * t.num_steps_per_env // t.mini_batch_size)


def _gaussian_mlp(hidden_dims, activation, obs_normalization, init_std, min_std) -> dict:
    distribution = {"class_name": "GaussianDistribution", "init_std": float(init_std), "std_type": "scalar"}
    if min_std > 0:  # rsl-rl clamps the std into std_range (its default lower end 1e-6)
        distribution["std_range"] = (float(min_std), 1e6)
    return dict(
        class_name="MLPModel",
        hidden_dims=list(hidden_dims),
        activation=activation,
        obs_normalization=obs_normalization,
        distribution_cfg=distribution,
    )


def actor_model(cfg) -> dict:
    """The rsl-rl model config of the policy a run trains (PPO's actor, a distillation's student): the Gaussian MLP
    of ``hidden_dims``, or with ``rnn_type`` rsl-rl's ``RNNModel`` (the normalized observation through
    ``rnn_num_layers`` GRU / LSTM layers of ``rnn_hidden_dim``, then that MLP)."""
    t = typed(cfg)
    model = _gaussian_mlp(t.hidden_dims, t.activation, t.obs_normalization, t.init_std, t.min_std)
    if t.rnn_type is None:
        return model
    return dict(
        model,
        class_name="RNNModel",
        rnn_type=str(t.rnn_type),
        rnn_hidden_dim=int(t.rnn_hidden_dim),
        rnn_num_layers=int(t.rnn_num_layers),
    )


def rslrl_config(cfg, num_envs: int) -> dict:
    """The rsl-rl 5.5.1 ``OnPolicyRunner`` train config for a training config (:func:`typed`; ``algo=distill``:
    rsl-rl's ``Distillation`` with a ``student`` on the actor observation and a ``teacher`` on the privileged
    one)."""
    t = typed(cfg)
    if t.algo == Algo.DISTILL:
        return distill_config(t)
    model = dict(
        class_name="MLPModel",
        hidden_dims=list(t.hidden_dims),
        activation=t.activation,
        obs_normalization=t.obs_normalization,
    )
    return {
        **_runner_settings(t, {"actor": ["policy"], "critic": ["critic"]}, f"{t.mode} s{t.seed}"),
        "algorithm": {
            "class_name": PPO_UPDATES[t.ppo_update],
            "learning_rate": float(t.learning_rate),
            "schedule": t.schedule,
            "desired_kl": float(t.desired_kl),
            "clip_param": float(t.clip_param),
            "entropy_coef": float(t.entropy_coef),
            "gamma": float(t.gamma),
            "lam": float(t.lam),
            "num_learning_epochs": t.num_learning_epochs,
            "num_mini_batches": num_mini_batches(t, num_envs),
            "value_loss_coef": float(t.value_loss_coef),
            "max_grad_norm": float(t.max_grad_norm),
            "use_clipped_value_loss": t.use_clipped_value_loss,
            "normalize_advantage_per_mini_batch": t.normalize_advantage_per_mini_batch,
            # SyncFreePPO's (and GraphPPO's) own term; rsl-rl's PPO takes no such argument (refused with it)
            **({"bounds_loss_coef": float(t.bounds_loss_coef)} if t.bounds_loss_coef > 0 else {}),
        },
        "actor": actor_model(t),
        "critic": dict(model),
    }


def _runner_settings(t: TrainConfig, obs_groups: dict, run_name: str) -> dict:
    """The runner keys PPO and distillation share (critic / teacher: the full Table III state)."""
    return {
        "num_steps_per_env": t.num_steps_per_env,
        "save_interval": t.save_interval,
        "obs_groups": obs_groups,
        "logger": "tensorboard",
        "run_name": run_name,
        "check_for_nan": False,  # the env has its own NaN guard (termination reason non_finite)
        "torch_compile_mode": t.torch_compile_mode,
    }


def distill_config(cfg) -> dict:
    """``algo=distill``: the student (this config's network, fixed noise ``init_std`` while collecting) reads the
    actor observation ("policy"), the teacher (``teacher_model``, the teacher run's actor) the privileged Table III
    state ("critic", the same numbers a privileged actor reads)."""
    t = typed(cfg)
    teacher = t.teacher_model
    if teacher is None:
        raise UsageError(NEEDS_TEACHER)
    return {
        **_runner_settings(t, {"student": ["policy"], "teacher": ["critic"]}, f"{t.mode} s{t.seed} distill"),
        "algorithm": {
            "class_name": "Distillation",
            "learning_rate": float(t.learning_rate),
            "num_learning_epochs": t.num_learning_epochs,
            "gradient_length": t.gradient_length,
            "max_grad_norm": float(t.max_grad_norm),
            "loss_type": t.loss_type,
        },
        "student": actor_model(t),
        "teacher": _gaussian_mlp(  # the teacher labels with its mean: no floor under a std it does not use
            teacher.hidden_dims, teacher.activation, teacher.obs_normalization, teacher.init_std, min_std=0.0
        ),
    }


def learning_rate_at(cfg, it: int) -> float | None:
    """The distillation's learning rate for iteration ``it`` when ``learning_rate_final`` is set: linear from
    ``learning_rate`` at iteration 0 to ``learning_rate_final`` at ``max_iterations - 1`` (held there after);
    ``None`` for a constant rate (and for PPO, whose rate rsl-rl sets)."""
    t = typed(cfg)
    if not isinstance(t, DistillConfig) or t.learning_rate_final is None:
        return None
    lr0, last = float(t.learning_rate), max(t.max_iterations - 1, 1)
    return lr0 + (float(t.learning_rate_final) - lr0) * min(max(it, 0), last) / last


# ---------------------------------------------------------------------------------------------------- resume
def apply_overrides(saved, overrides) -> TrainConfig:
    """The typed tree of a resumed run: its saved config (:func:`balance.config.load_run_config`: a setting it
    lacks gets the value the run was trained with) with the user's explicit overrides on top, each checked
    against the run's schema first (:func:`balance.config.check_overrides`); a config group's option must be the
    run's. A saved ``stop_after_s`` is dropped: a time budget belongs to the command that gave it, not to the
    run."""
    from omegaconf import OmegaConf

    tree = load_run_config(saved)
    check_overrides(overrides, schema=TRAIN_SCHEMAS[tree.algo])
    cfg = OmegaConf.structured(tree)
    cfg.stop_after_s = None
    for ov in parse_overrides(overrides):
        key = ov.key_or_group
        if key == "resume" or "/" in key or key.split(".")[0] == "hydra":
            continue
        value = ov.value()
        if key in GROUPS:
            have = cfg[GROUPS[key]]
            if str(value) != str(have):
                raise UsageError(f"{key}={value} does not match the resumed run ({GROUPS[key]}={have})")
            continue
        OmegaConf.update(cfg, key, value, merge=True)
    return to_object(cfg)


def sensor_overrides(run_cfg, sensor_noise=None, obs_latency=None, sensor_noise_std=None) -> dict:
    """Evaluation-time sensor settings of a policy (play.py, sim2sim): ``sensor_noise`` / ``obs_latency`` other
    than the run's (``None``: as trained) and ``sensor_noise_std`` (sensor -> std; empty or ``None``: the run's),
    each checked as the env checks it; the stds are returned whole (the run's, updated). Both apply to either
    actor observation (``obs=paper``: the noise of the terms a sensor reads, :data:`balance.task.PAPER_SENSORS`)."""
    over = {k: v for k, v in (("sensor_noise", sensor_noise), ("obs_latency", obs_latency)) if v is not None}
    named = list(over) + (["sensor_noise_std"] if sensor_noise_std else [])
    if not named:
        return over
    t = typed(run_cfg)
    over = {k: check_value(EnvSettings, k, v) for k, v in over.items()}
    if sensor_noise_std:  # checked by SensorNoiseStd, kept a plain dict (eval.json records it)
        over["sensor_noise_std"] = SensorNoiseStd.from_dict(
            {**t.env.sensor_noise_std.to_dict(), **sensor_noise_std}
        ).to_dict()
    return over
