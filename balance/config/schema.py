"""The config dataclasses, each field written once with ``setting(default, help, check)``: the scene
(:class:`SceneSettings`, :class:`SceneConfig`), the env (:class:`EnvSettings`, :class:`EnvConfig`), the training
run (:class:`TaskConfig`, :class:`PPOConfig`, :class:`DistillConfig`, :class:`RunConfig`, which make
:class:`TrainConfig` and :class:`DistillTrainConfig`), and the options of the other tools (:class:`EvalConfig`,
:class:`SweepConfig`, :class:`BenchConfig`); and what reading a saved run's config needs (:data:`LEGACY`,
:data:`REQUIRED_KEYS`, :data:`RECORD_KEYS`).
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from typing import Any, Dict, List, Optional, Tuple

from .. import robot_spec as spec
from ..task import MAX_OBS_HISTORY  # the longest observation history of the deployable actor (env.obs_history)
from .fields import (Algo, BoardAttach, Choices, Cone, ConfigError, Console, Contents, EffortLimit, Flag, Folder, Int,
                     IntList, Integrator, LossType, ModeName, Modes, Number, Obs, OneOf, PpoUpdate, PushDir,
                     PushProtocol, Reward,
                     RollerShape, Sampling, ScaleRange, SceneKeys, Schedule, Seeds, Settings, Solver, TorchCompileMode,
                     field_like, render, setting)


def _shallow(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in fields(obj)}


# ---------------------------------------------------------------------------------------------------- the scene
@dataclass
class SceneSettings(Settings):
    """The physics settings of the scene (the training config's ``scene:``). Defaults are the measured choice
    recorded in ``results/physics_choice.md``."""

    roller_fixed: bool = setting(False, "weld the roller to the ground (a plank on a fixed cylinder: a stable rocker)")
    # The reference's roller URDF has its symmetry axis mis-oriented: 0.0296 kg m^2 about the rolling axis, ~12x the
    # true 0.0024 (reference facts section 4). 12 is the roller the paper's numbers were trained on; with the true
    # roller PLS-R training collapses after ~25 M steps (results/pls_r/NOTES.md).
    roller_inertia_scale: float = setting(
        12.0, "x the true solid-cylinder inertia of the roller: 12 ~ the reference URDF's roller (1: the true one)",
        Number(gt=0))
    roller_shape: str = setting(
        "capsule", "capsule | cylinder (collision only; the reference's Isaac Gym loads its cylinder as a capsule)",
        OneOf(RollerShape))
    control_dt: float = setting(1.0 / 60.0, "[s] one policy step (paper: 60 Hz)", Number(gt=0))
    # 4 substeps take 23 % more time per step (results/physics_choice.md)
    substeps: int = setting(3, "physics steps per control step: 180 Hz (the reference: 2 PhysX substeps)", Int(1))
    armature: float = setting(0.01, "[kg m^2] added to every revolute joint (reflected rotor inertia)",
                              Number(ge=0))
    self_collisions: bool = setting(False, "robot-robot contacts (arms vs. legs, ...)")
    friction: float = setting(spec.FRICTION, "static = dynamic friction of every contact (Table IV)", Number(gt=0))
    rigid_gap: float = setting(0.005, "[m] contact detection gap", Number(ge=0))
    clearance: float = setting(0.0005, "[m] initial air gap between roller, board and feet", Number(ge=0))
    iterations: int = setting(20, "MuJoCo solver iterations", Int(1))
    ls_iterations: int = setting(10, "MuJoCo line-search iterations", Int(1))
    solver: str = setting("newton", "MuJoCo constraint solver: newton | cg", OneOf(Solver))
    integrator: str = setting("implicitfast", "euler | rk4 | implicit | implicitfast", OneOf(Integrator))
    cone: str = setting("pyramidal", "friction cone: pyramidal | elliptic", OneOf(Cone))
    multiccd: bool = setting(True, "MuJoCo's multi-point convex collision detection")
    # printed from the kernels, often many per step at thousands of worlds; they flag slow convergence, not lost data
    solver_warnings: bool = setting(False, "MuJoCo Warp's \"(linesearch) iteration limit reached\" console notes")
    nconmax: int = setting(48, "contacts per world", Int(1))
    njmax: int = setting(256, "constraint rows per world", Int(1))


@dataclass
class SceneConfig(SceneSettings):
    """Physics settings of :class:`balance.scene.Scene`: :class:`SceneSettings` plus the board variant and what a
    world holds."""

    board_attach: str = setting("right_foot", "right_foot: welded to the board, as in the reference code; none: a "
                                "free board (the paper's text)", OneOf(BoardAttach))
    contents: str = setting("all", "what a world holds: all | robot | roller | board_roller (tests, physics studies)",
                            OneOf(Contents))

    @classmethod
    def from_dict(cls, d: Mapping | None) -> SceneConfig:
        d = dict(d or {})
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown scene setting(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
        return cls(**d)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------------- the env
@dataclass
class EnvSettings(Settings):
    """The env settings below the task's switches (the training config's ``env:``). Defaults follow the paper and
    the reference code (``shared/docs`` §5-§9)."""

    failure_reward: float = setting(-1.0, "replaces the reward of a failure step")
    board_weight: float = setting(20.0, "weight of the board's roll angle in its reward term (20 in eq. 3)")
    foot_weight: float = setting(20.0, "weight of the left foot's distance in its reward term (20 in eq. 6)")
    torso_min_z: float = setting(0.35, "[m] a torso lower than this is a failure")
    foot_max_dist: float = setting(0.08, "[m] the left foot farther than this from its ideal spot is a failure")
    board_max_yaw_deg: float = setting(5.0, "[deg] a board yawed more than this is a failure")
    ground_eps: float = setting(0.002, "[m] board or robot body (not the feet) lower than this touches the ground")
    joint_pos_noise: float = setting(0.03, "[rad] U(+-) joint position noise at reset (Table IV)")
    joint_vel_noise: float = setting(0.1, "[rad/s] U(+-) joint velocity noise at reset (Table IV)")
    action_noise: float = setting(0.003, "std of the additive Gaussian action noise")
    mass_range: Tuple[float, float] = setting(
        (0.85, 1.15), "mass scale of the robot links and the board, drawn once at start-up", ScaleRange())
    kp_range: Tuple[float, float] = setting((0.75, 1.25), "PD stiffness scale, re-drawn at every reset of a world",
                                            ScaleRange())
    kd_range: Tuple[float, float] = setting((0.9, 1.1), "PD damping scale, re-drawn at every reset of a world",
                                            ScaleRange())
    board_imu: bool = setting(True, "obs=deployable: an IMU on the board (roll angle and rate)", Flag())
    sensor_noise: bool = setting(False, "obs=deployable: Gaussian sensor noise (balance/env.py SENSOR_NOISE)", Flag())
    obs_latency: int = setting(
        0, "obs=deployable: control steps of sensor latency (0 or 1; the previous targets are never late)",
        OneOf((0, 1)))
    roller_sensor: bool = setting(False, "obs=deployable: a range finder on the board (where the roller is along it)",
                                  Flag())
    obs_history: int = setting(
        1, f"obs=deployable: consecutive readings the actor sees, newest first (1-{MAX_OBS_HISTORY})",
        Int(1, MAX_OBS_HISTORY))
    capture: bool = setting(True, "run each step as one captured graph (CUDA graph / Warp CPU graph)")
    capacity_check_every: int = setting(250, "control steps between buffer-overflow checks (one host sync; 0: never)")
    # None: the per-world RNG streams come from ``seed``. A list of K seeds splits the worlds into K equal blocks;
    # world w of block k gets the stream that world w of a standalone env with ``seed=seeds[k]`` and
    # ``num_envs // K`` worlds gets (seed-batched training, balance/batched.py). ``seed`` is then unused.
    seeds: Optional[List[int]] = setting(
        None, "per-block world seeds: set only by seed-batched training (use the top-level seeds=[...])", IntList())


@dataclass
class EnvConfig(EnvSettings):
    """Task settings of :class:`balance.env.BalanceEnv`: :class:`EnvSettings` plus the mode, the number of worlds,
    the seed, the task's switches and the scene (a dict of :class:`SceneConfig` settings is taken too)."""

    mode: str = setting("PLS-R", "control mode (paper §II-C, Table V)", ModeName())
    num_envs: int = setting(4096, "parallel worlds", Int(1))
    seed: int = setting(42, "seeds the per-world RNG streams")
    reward: str = setting("reference", "reference: the sum the reference code computes (behind the paper's numbers; "
                          "it learns, results/pls_r/NOTES.md); paper: eq. 2-6 as printed", OneOf(Reward))
    randomize: bool = setting(True, "domain randomization (Table IV)")
    max_episode_length: int = setting(
        1000, "control steps at 60 Hz (16.7 s); a time-out is a truncation, not a failure",
        Int(1, text=">= 1", show_repr=False))
    time_out: bool = setting(True, "false: episodes end only by failure (the disturbance test)")
    obs: str = setting("paper", "actor observation: paper (Table III) or deployable (on-board sensors; the critic "
                       "keeps the full state)", OneOf(Obs))
    scene: SceneConfig = setting(SceneConfig, "the physics (SceneConfig)")

    def __post_init__(self):
        if isinstance(self.scene, Mapping):
            self.scene = SceneConfig.from_dict(self.scene)
        super().__post_init__()

    def rules(self) -> None:
        if self.seeds is not None and (not self.seeds or self.num_envs % len(self.seeds)):
            raise ConfigError(f"seeds={self.seeds!r} is not allowed with num_envs={self.num_envs}; it must be a "
                              "non-empty list whose length divides num_envs")

    @classmethod
    def from_dict(cls, d: Mapping) -> EnvConfig:
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown env setting(s) {', '.join(unknown)}; allowed: {', '.join(sorted(names))}")
        return cls(**d)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


# ---------------------------------------------------------------------------------------------------- training
@dataclass
class TaskConfig(Settings):
    """The ``task/`` group (the balance task: its common switches at the top level, every other env and scene
    setting below ``env:`` and ``scene:``) and the ``mode/`` group's ``mode``."""

    task: str = setting("balance", "the task (configs/task/)")
    reward: str = field_like(EnvConfig, "reward")
    randomize: bool = field_like(EnvConfig, "randomize")
    board_attach: str = field_like(SceneConfig, "board_attach")
    max_episode_length: int = field_like(EnvConfig, "max_episode_length")
    time_out: bool = field_like(EnvConfig, "time_out")
    obs: str = field_like(EnvConfig, "obs")
    env: EnvSettings = setting(EnvSettings, "every other env setting (EnvSettings)")
    scene: SceneSettings = setting(SceneSettings, "the physics (SceneSettings)")
    mode: str = field_like(EnvConfig, "mode", help="control mode (configs/mode/: paper §II-C, Table V)")


@dataclass
class TeacherModel(Settings):
    """The network of a distillation's teacher, read from the teacher's config (so that a resumed run rebuilds the
    teacher without its file)."""

    hidden_dims: List[int] = setting(MISSING, "hidden layer widths")
    activation: str = setting(MISSING, "activation function")
    obs_normalization: bool = setting(MISSING, "observation normalization")
    init_std: float = setting(MISSING, "initial action std")


@dataclass
class PPOConfig(Settings):
    """PPO (rsl-rl 5.5.1) as in the paper's Table II and the reference's rl_games config (shared/docs §10)."""

    algo: str = setting("ppo", "the training algorithm: ppo | distill (set by train=ppo | train=distill)",
                        OneOf(Algo, suffix=" (train=ppo | train=distill)"))
    max_iterations: int = setting(2250, "Table II \"PPO epochs\": PPO iterations (2250 x 32 x 4096 = 295 M steps)",
                                  Int(0))
    num_steps_per_env: int = setting(32, "horizon per env and iteration (reference horizon_length)", Int(1))
    save_interval: int = setting(50, "iterations between checkpoints (the last one is always saved)", Int(1))
    learning_rate: float = setting(3.0e-5, "Table II; with schedule=adaptive only the starting value")
    schedule: str = setting("adaptive", "adaptive: rsl-rl's KL schedule with desired_kl; fixed: the reference's "
                            "constant rate", OneOf(Schedule))
    desired_kl: float = setting(0.008, "Table II \"KL threshold\"")
    clip_param: float = setting(0.2, "Table II")
    entropy_coef: float = setting(0.0, "Table II")
    gamma: float = setting(0.99, "Table II")
    lam: float = setting(0.95, "Table II (GAE lambda)")
    num_learning_epochs: int = setting(4, "passes over each rollout (reference mini_epochs)", Int(1))
    mini_batch_size: int = setting(
        32768, "Table II \"PPO batch size\" (a mini-batch); count = max(1, num_envs * horizon // this)", Int(1))
    num_mini_batches: Optional[int] = setting(None, "null: from mini_batch_size; an integer overrides it")
    value_loss_coef: float = setting(1.0, "rl_games 0.5 * critic_coef 2 = 1.0 on the squared error, as rsl-rl's 1.0")
    max_grad_norm: float = setting(1.0, "rsl-rl always clips (the reference does not: truncate_grads False)")
    use_clipped_value_loss: bool = setting(True, "reference clip_value True")
    normalize_advantage_per_mini_batch: bool = setting(False, "normalize advantages per mini-batch, not per rollout")
    hidden_dims: List[int] = setting([256, 128, 64], "actor and critic hidden layers (paper Fig. 2)")
    activation: str = setting("elu", "actor and critic activation")
    obs_normalization: bool = setting(True, "actor and critic observation normalization (reference normalize_input)")
    init_std: float = setting(1.0, "initial action std (reference sigma_init 0: log std -> std 1)")
    init_at_random_ep_len: bool = setting(False, "start episodes at random lengths (the reference starts at step 0)")
    torch_compile_mode: Optional[str] = setting(
        None, "null: eager; default | max-autotune-no-cudagraphs: torch.compile actor and critic",
        OneOf(TorchCompileMode, null=True))
    # sync_free: rsl-rl's update without host syncs per mini-batch (balance/fast_ppo.py; fused Adam, rounding-level
    # differences); graph: sync_free with one mini-batch step replayed from a CUDA graph (CUDA only; sync_free
    # elsewhere), the update 3.4x faster than rsl_rl's on an H200 (results/speed/)
    ppo_update: str = setting("graph", "rsl_rl: rsl-rl's PPO.update; sync_free: without host syncs per mini-batch; "
                              "graph: sync_free replayed from a CUDA graph", OneOf(PpoUpdate))


@dataclass
class DistillConfig(PPOConfig):
    """Teacher-student distillation (rsl-rl 5.5.1's Distillation, DAgger-style): the student acts (its own mean
    plus fixed noise of std ``init_std``), the teacher -- a trained policy with the privileged Table III actor
    observation -- labels every visited state with its action, and the student regresses those actions from its
    own observation (``obs=deployable``: on-board sensors only). PPO's settings, five of them with other defaults,
    and the distillation's own: ``python train.py mode=PLS-R obs=deployable env.obs_history=8 train=distill
    teacher=<checkpoint or run dir>``."""

    algo: str = field_like(PPOConfig, "algo", default="distill")
    max_iterations: int = field_like(PPOConfig, "max_iterations", default=300,
                                     help="300 x 32 x 4096 = 39 M env steps")
    learning_rate: float = field_like(PPOConfig, "learning_rate", default=1.0e-3,
                                      help="Adam; constant unless learning_rate_final is set")
    num_learning_epochs: int = field_like(PPOConfig, "num_learning_epochs", default=2,
                                          help="passes over each rollout")
    init_std: float = field_like(PPOConfig, "init_std", default=0.1, help="the student's action noise while it "
                                 "collects (fixed: the loss trains the mean only)")
    teacher: Optional[str] = setting(None, "required: a checkpoint (or run dir) of the same mode trained with "
                                     "obs=paper")
    teacher_model: Optional[TeacherModel] = setting(None, "filled at the start from the teacher's config")
    learning_rate_final: Optional[float] = setting(
        None, "e.g. 1.0e-4: linear decay from learning_rate (iteration 0) to this (the last iteration)",
        Number(gt=0, text="a number > 0 or null", null=True))
    gradient_length: int = setting(4, "rollout steps (of num_envs transitions each) per optimizer step", Int(1))
    loss_type: str = setting("mse", "mse | huber, on the actions", OneOf(LossType))


@dataclass
class RunConfig(Settings):
    """The run's own settings (``configs/config.yaml``)."""

    seed: int = field_like(EnvConfig, "seed", help="seeds torch, numpy, python's random and the env (before the "
                           "env is built)")
    seeds: Optional[List[int]] = setting(
        None, "e.g. [1,2,3]: seed-batched training, one policy and num_envs worlds per seed, one env "
        "(balance/batched.py); each seed's run equals seed=<that seed> trained alone", Seeds())
    device: Optional[str] = setting(None, "null: cuda:0 when there is one, else cpu (with a warning)")
    num_envs: int = field_like(EnvConfig, "num_envs")
    run_dir: Optional[str] = setting(None, "null: runs/<mode>/<YYYYmmdd-HHMMSS>_s<seed>")
    resume: Optional[str] = setting(None, "a checkpoint (model_<it>.pt) or a run directory (its latest checkpoint); "
                                    "reuses that run's config")
    console: str = setting("line", "line: one console line per iteration; full: rsl-rl's block as well",
                           OneOf(Console))
    stop_after_s: Optional[float] = setting(
        None, "wall seconds: after the iteration that passes it, save a checkpoint and stop (exit 0); resume= "
        "continues", Number(gt=0, text="a number of seconds > 0 or null", null=True))


@dataclass
class TrainConfig(RunConfig, PPOConfig, TaskConfig):
    """The config ``python train.py`` composes with ``train=ppo``: the task and mode, PPO's settings and the run's,
    all at the top level (``env.<key>`` and ``scene.<key>`` below)."""

    def rules(self) -> None:
        expected = Algo.DISTILL if isinstance(self, DistillConfig) else Algo.PPO
        if self.algo != expected:
            raise ConfigError(f"algo={self.algo} is not allowed with train={expected}; pass train={self.algo}")
        if self.env.seeds is not None:
            raise ConfigError("env.seeds is set only by seed-batched training; pass seeds=[...] instead")

    def env_config(self) -> EnvConfig:
        """The env of this run: the task's switches, ``env:``, ``scene:`` and the run's mode, worlds and seed."""
        scene = SceneConfig(board_attach=self.board_attach, **_shallow(self.scene))
        return EnvConfig(**_shallow(self.env), mode=self.mode, num_envs=self.num_envs, seed=self.seed,
                         reward=self.reward, randomize=self.randomize, max_episode_length=self.max_episode_length,
                         time_out=self.time_out, obs=self.obs, scene=scene)


@dataclass
class DistillTrainConfig(DistillConfig, TrainConfig):
    """The config ``python train.py train=distill`` composes: :class:`TrainConfig` with :class:`DistillConfig`'s
    settings."""

    def rules(self) -> None:
        super().rules()
        steps = self.num_learning_epochs * self.num_steps_per_env
        if steps % self.gradient_length:
            raise ConfigError(f"gradient_length={self.gradient_length} must divide num_learning_epochs x "
                              f"num_steps_per_env = {steps} (else rollout steps are never learned from)")


#: ``train=`` -> the schema of the composed config
TRAIN_SCHEMAS = {Algo.PPO: TrainConfig, Algo.DISTILL: DistillTrainConfig}
#: settings introduced after runs were saved without them, with the value such a run was trained with; every other
#: setting added since the first saved runs (seeds, obs and its sensors, stop_after_s, torch_compile_mode,
#: scene.solver_warnings, env.obs_history, env.roller_sensor, learning_rate_final) came with the behaviour before it
#: as its default
LEGACY = {
    "scene.roller_shape": "cylinder",  # the cylinder roller was the only shape before scene.roller_shape
    "scene.roller_inertia_scale": 1.0,  # the true roller's inertia before scene.roller_inertia_scale
    "ppo_update": "rsl_rl",  # rsl-rl's own update before ppo_update
}
#: the keys without which a dict is no training config (the mode, the seed and the task's switches)
REQUIRED_KEYS = ("mode", "seed", "reward", "randomize", "board_attach", "max_episode_length", "time_out")
#: keys a run adds to its saved config that are no settings (torchrun: the number of processes)
RECORD_KEYS = ("world_size",)


# ---------------------------------------------------------------------------------------------------- other tools
def _push_rules(cfg) -> None:
    """The disturbance test's rules across fields (of an :class:`EvalConfig` or a :class:`Sim2SimConfig`): the
    checks of :class:`balance.evaluation.PushSchedule`, at the scene's default control step."""
    if not 1 <= cfg.push_duration <= cfg.push_interval:
        raise ConfigError(f"push_duration={cfg.push_duration} is not allowed; it must be in 1..{cfg.push_interval}")
    window = cfg.push_interval * SceneSettings.control_dt
    if not 0 < cfg.push_duration_s <= window:
        raise ConfigError(f"push_duration_s={cfg.push_duration_s!r} is not allowed; it must be in (0, {window:g}] "
                          "(push_interval x the control step)")


@dataclass
class EvalConfig(Settings):
    """Evaluation of a checkpoint (``play.py``'s options): validation episodes and the disturbance protocol of
    :mod:`balance.evaluation`, rendering, recording and export."""

    episodes: int = setting(2048, "validation episodes (0: skip)", Int(0, text=">= 0", show_repr=False))
    tolerance_episodes: int = setting(2048, "disturbance-test episodes (0: skip)",
                                      Int(0, text=">= 0", show_repr=False))
    num_envs: Optional[int] = setting(None, "null: min(episodes, 2048 on CUDA / 64 on CPU)",
                                      Int(1, text=">= 1", null=True, show_repr=False))
    device: Optional[str] = setting(None, "null: cuda:0 when there is one, else cpu")
    seed: Optional[int] = setting(None, "null: the run's training seed")
    mode: Optional[str] = setting(None, "must match the checkpoint's mode when given", ModeName(null=True))
    randomize: bool = setting(False, "training-time domain randomization during evaluation")
    max_episode_length: int = field_like(EnvConfig, "max_episode_length",
                                         help="validation episodes: at most this many control steps (16.7 s at 60 Hz)")
    sampling: str = setting("quota", "quota: fixed episodes per env slot (unbiased); first: the first N to finish",
                            OneOf(Sampling))
    push_protocol: str = setting("ours", "the headline disturbance test (eval.json \"tolerance\", Table VI's first "
                                 "tolerance): ours | reference (the reference code's: 3-D pushes of push_duration_s, "
                                 "the next force counted)", OneOf(PushProtocol))
    push_duration_s: float = setting(1 / 120, "push_protocol=reference: each push's length [s] (1/120 or 1/60)")
    compare_protocols: bool = setting(True, "also run the other protocols (ours, reference at 1/120 s and 1/60 s)")
    push_dir: str = setting("horizontal", "push_protocol=ours: horizontal | 3d", OneOf(PushDir))
    push_duration: int = setting(1, "push_protocol=ours: control steps each push lasts (1 = 1/60 s)")
    push_interval: int = setting(120, "control steps between pushes (2 s)", Int(1, text=">= 1", show_repr=False))
    push_increment: float = setting(10.0, "[N] per push", Number(gt=0))
    tolerance_max_steps: int = setting(24000, "safety cap on the disturbance test's length (censors what is still up)",
                                       Int(0, text=">= 0", show_repr=False))
    video: bool = setting(False, "MP4 + GIF of a few episodes (software renderer, headless)")
    video_frames: int = setting(1200, "20 s at 60 Hz: a full 1000-step episode and the start of the next",
                                Int(0, text=">= 0", show_repr=False))
    video_width: int = setting(640, "video width [px]")
    video_height: int = setting(480, "video height [px]")
    record_usd: bool = setting(False, "time-sampled USD of a rollout (usdview)")
    usd_frames: int = setting(300, "frames of the USD rollout", Int(0, text=">= 0", show_repr=False))
    export: bool = setting(False, "<run>/exported/model_<it>/: policy.onnx, policy.pt, policy.npz (normalizer folded "
                           "in, checked) and manifest.json")
    out_dir: Optional[str] = setting(None, "null: <run>/eval/model_<it>[-<the settings that differ>]/; a folder: "
                                     "written there (refused if it holds another checkpoint's or settings' eval)")
    sensor_noise: Optional[bool] = setting(None, "obs=deployable: Gaussian sensor noise other than the run's (null: "
                                           "as trained)")
    obs_latency: Optional[int] = setting(None, "obs=deployable: 0 or 1 control step of latency (null: as trained)",
                                         OneOf((0, 1), null=True, show_null=False))
    scene: Dict[str, Any] = setting({}, "physics other than the run's, e.g. scene.roller_shape=cylinder (robustness "
                                    "checks); empty: the scene the policy was trained in", SceneKeys(SceneConfig),
                                    keys=SceneConfig)

    def rules(self) -> None:
        _push_rules(self)
        if self.video and self.video_frames < 2:
            raise ConfigError("video_frames must be >= 2")


@dataclass
class Sim2SimConfig(Settings):
    """The options of ``python -m balance.sim2sim`` (an exported policy in MuJoCo's C engine): the evaluation's
    episodes and disturbance test (:class:`EvalConfig`'s settings, with fewer episodes: one CPU world) and the
    second simulator's own."""

    episodes: int = field_like(EvalConfig, "episodes", default=100,
                               help="validation episodes (<= max_episode_length steps each; 0: skip)")
    tolerance_episodes: int = field_like(EvalConfig, "tolerance_episodes", default=20)
    seed: Optional[int] = field_like(EvalConfig, "seed")
    mode: Optional[str] = field_like(EvalConfig, "mode", help="must match the run's mode when given")
    config: Optional[str] = setting(None, "the run's config.yaml or checkpoint, when the path does not lead to it")
    max_episode_length: int = field_like(EvalConfig, "max_episode_length")
    push_protocol: str = field_like(EvalConfig, "push_protocol", help="the disturbance test: ours | reference (the "
                                    "reference code's: 3-D pushes of push_duration_s, the next force counted)")
    push_duration_s: float = field_like(EvalConfig, "push_duration_s")
    push_dir: str = field_like(EvalConfig, "push_dir")
    push_duration: int = field_like(EvalConfig, "push_duration")
    push_interval: int = field_like(EvalConfig, "push_interval")
    push_increment: float = field_like(EvalConfig, "push_increment")
    tolerance_max_steps: int = field_like(EvalConfig, "tolerance_max_steps",
                                          help="per episode (>= 1); an episode still up then is censored")
    effort_limit: str = setting("joint", "joint: actuatorfrcrange on the joint (as Newton compiles it) | actuator: "
                                "the actuator's forcerange", OneOf(EffortLimit))
    out_dir: Optional[str] = field_like(EvalConfig, "out_dir", help="null: <run>/sim2sim/model_<it>[-<the settings "
                                        "that differ>]/")
    sensor_noise: Optional[bool] = field_like(EvalConfig, "sensor_noise")
    obs_latency: Optional[int] = field_like(EvalConfig, "obs_latency")

    def rules(self) -> None:
        if self.tolerance_max_steps < 1:
            raise ConfigError(f"tolerance_max_steps={self.tolerance_max_steps} is not allowed; it must be >= 1")
        _push_rules(self)


@dataclass
class SweepConfig(Settings):
    """The options of a seed sweep (``python -m balance.sweep``) beyond its command and the train.py and play.py
    settings it passes on."""

    #: a new sweep's runs folder and seeds (runs=null, seeds=null and nothing recorded)
    DEFAULT_RUNS: typing.ClassVar[str] = "runs/sweep"
    DEFAULT_SEEDS: typing.ClassVar[Tuple[int, ...]] = (1, 2, 3, 4, 5)

    modes: Optional[List[str]] = setting(None, "null: the sweep's recorded modes, else all six", Modes())
    seeds: Optional[List[int]] = setting(None, f"null: each mode's recorded seeds, else {render(DEFAULT_SEEDS)} (the "
                                         "paper's count)", Seeds(single=True))
    out: str = setting("results/repro", "the sweep's folder (sweep.json, figures, tables, records)", Folder())
    runs: Optional[str] = setting(None, f"null: the recorded runs folder, else {DEFAULT_RUNS} (run dirs "
                                  "<runs>/<mode>/s<seed>)", Folder(null=True))
    evaluate: bool = setting(True, "false: train only", Flag(show_raw=True))
    threshold: float = setting(800.0, "the reward line of Fig. 5 and the threshold crossings",
                               Number(text="a number", finite=True, show_raw=True))
    stop_after_s: Optional[float] = setting(
        None, "this command's time budget [s] (not part of the sweep's settings)",
        Number(gt=0, text="a number of seconds > 0", null=True, finite=True, show_raw=True))


@dataclass
class BenchConfig(Settings):
    """Throughput benchmark options (``python -m balance.bench``)."""

    worlds: List[int] = setting([1024, 4096, 16384], "worlds per row")
    substeps: Optional[List[int]] = setting(None, "substeps per control step, one set of rows each (null: the "
                                            "scene's default)")
    device: Optional[str] = setting(None, "warp device (null: cuda:0 if present, else cpu)")
    steps: int = setting(200, "timed control steps per row", Int(1))
    warmup: int = setting(20, "untimed control steps before each row", Int(0))
    env: bool = setting(False, "also time the full env step (random actions)")
    ppo: int = setting(0, "with env=true: also time end-to-end PPO training over this many iterations (0: off)",
                       Int(0))
    ppo_compile: Optional[str] = setting(None, "with ppo: one more PPO row with torch.compile'd actor and critic",
                                         OneOf(TorchCompileMode, null=True))
    ppo_update: List[str] = setting([], "with ppo: one more PPO row per ppo_update (balance/fast_ppo.py)",
                                    Choices(PpoUpdate))
    profile: Optional[int] = setting(None, "with env=true: split one training iteration at this many worlds (one of "
                                     "worlds) into its phases")
    kernels: int = setting(0, "CUDA: also time every physics kernel over this many eager control steps at the first "
                           "worlds and substeps (0: off)", Int(0))
    mode: str = field_like(EnvConfig, "mode")
    scene: Dict[str, Any] = setting({}, "scene settings for every row, e.g. scene.iterations=10 scene.cone=elliptic",
                                    SceneKeys(SceneConfig), keys=SceneConfig)
    json: Optional[str] = setting(None, "write the rows to this JSON file")
    md: Optional[str] = setting(None, "write the table to this Markdown file")

    def rules(self) -> None:
        if not self.worlds or any(n < 1 for n in self.worlds):
            raise ConfigError(f"worlds={render(self.worlds)} is not allowed; it must be a non-empty list of "
                              "integers >= 1")
        if self.substeps is not None and (not self.substeps or any(s < 1 for s in self.substeps)):
            raise ConfigError(f"substeps={render(self.substeps)} is not allowed; it must be a non-empty list of "
                              "integers >= 1 or null")
        if (self.ppo_compile or self.ppo_update) and not self.ppo:
            raise ConfigError("ppo_compile and ppo_update need ppo=<iterations>")
        if (self.ppo or self.profile is not None) and not self.env:
            raise ConfigError("ppo and profile need env=true")
        if self.profile is not None and self.profile not in self.worlds:
            raise ConfigError(f"profile={self.profile} must be one of worlds={render(self.worlds)}")
        if "substeps" in self.scene:
            raise ConfigError("scene.substeps is not a bench setting; use substeps=[...] (one set of rows each)")
