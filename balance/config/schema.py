"""The config dataclasses, each field written once with ``setting(default, help, check)``: the scene
(:class:`SceneSettings`, :class:`SceneConfig`), the env (:class:`EnvSettings`, :class:`EnvConfig`), the training
run (:class:`TaskConfig`, :class:`PPOConfig`, :class:`DistillConfig`, :class:`RunConfig`, which make
:class:`TrainConfig` and :class:`DistillTrainConfig`); and what reading a saved run's config needs (:data:`LEGACY`,
:data:`REQUIRED_KEYS`, :data:`RECORD_KEYS`). The other tools' options are in :mod:`balance.config.tools`.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import MISSING, dataclass, fields
from typing import List, Optional, Tuple

from .. import robot_spec as spec

# the longest observation history of the deployable actor (env.obs_history); the default noise of each sensor
from ..task import MAX_OBS_HISTORY, SENSOR_NOISE_STD
from .fields import (
    Algo,
    BoardAttach,
    Cone,
    ConfigError,
    Console,
    Contents,
    Flag,
    Int,
    Integrator,
    IntList,
    LossType,
    ModeName,
    Number,
    Obs,
    OneOf,
    PpoUpdate,
    Reward,
    RnnType,
    RobotContacts,
    RollerShape,
    ScaleRange,
    Schedule,
    Seeds,
    Settings,
    Solver,
    TorchCompileMode,
    field_like,
    setting,
)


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
        12.0,
        "x the true solid-cylinder inertia of the roller: 12 ~ the reference URDF's roller (1: the true one)",
        Number(gt=0),
    )
    roller_shape: str = setting(
        "capsule",
        "capsule | cylinder (collision only; the reference's Isaac Gym loads its cylinder as a capsule)",
        OneOf(RollerShape),
    )
    control_dt: float = setting(1.0 / 60.0, "[s] one policy step (paper: 60 Hz)", Number(gt=0))
    # 4 substeps take 23 % more time per step (results/physics_choice.md)
    substeps: int = setting(3, "physics steps per control step: 180 Hz (the reference: 2 PhysX substeps)", Int(1))
    armature: float = setting(0.01, "[kg m^2] added to every revolute joint (reflected rotor inertia)", Number(ge=0))
    self_collisions: bool = setting(False, "robot-robot contacts (arms vs. legs, ...)")
    robot_contacts: str = setting(
        "all",
        "all: every robot shape touches ground, board and roller | feet: only the feet (the others end an episode "
        "by their height; docs/scene.md)",
        OneOf(RobotContacts),
    )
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
    solver_warnings: bool = setting(False, 'MuJoCo Warp\'s "(linesearch) iteration limit reached" console notes')
    nconmax: int = setting(48, "contacts per world", Int(1))
    njmax: int = setting(256, "constraint rows per world", Int(1))

    def rules(self) -> None:
        if self.self_collisions and self.robot_contacts != RobotContacts.ALL:
            raise ConfigError(
                f"scene.self_collisions=true is not allowed with scene.robot_contacts={self.robot_contacts}; "
                "it needs scene.robot_contacts=all"
            )


@dataclass
class SceneConfig(SceneSettings):
    """Physics settings of :class:`balance.scene.Scene`: :class:`SceneSettings` plus the board variant and what a
    world holds."""

    board_attach: str = setting(
        "right_foot",
        "right_foot: welded to the board, as in the reference code; none: a free board (the paper's text)",
        OneOf(BoardAttach),
    )
    contents: str = setting(
        "all", "what a world holds: all | robot | roller | board_roller (tests, physics studies)", OneOf(Contents)
    )

    ITEM = "scene setting"


# ---------------------------------------------------------------------------------------------------- the env
def _noise(term: str, text: str):
    return setting(SENSOR_NOISE_STD[term], text, Number(ge=0))


@dataclass
class SensorNoiseStd(Settings):
    """The std of each on-board sensor's Gaussian noise (``env.sensor_noise=true``), per reading; the defaults are
    :data:`balance.task.SENSOR_NOISE_STD`. 0 leaves a sensor exact. With ``obs=paper`` they apply to the Table III
    terms those sensors read (:data:`balance.task.PAPER_SENSORS`)."""

    joint_pos: float = _noise("joint_pos", "joint encoder position [rad]")
    joint_vel: float = _noise("joint_vel", "joint encoder velocity [rad/s]")
    imu_ang_vel: float = _noise("imu_ang_vel", "torso gyro [rad/s]")
    imu_gravity: float = _noise("imu_gravity", "torso IMU gravity direction [-]")
    board_imu_angle: float = _noise("board_imu_angle", "board IMU roll angle [rad]")
    board_imu_rate: float = _noise("board_imu_rate", "board IMU roll rate [rad/s]")
    roller_offset: float = _noise("roller_offset", "roller range finder [m]")

    ITEM = "sensor"

    def vector(self) -> tuple[float, ...]:
        """The stds in :data:`balance.task.SENSOR_NOISE_STD`'s order (the observation kernel's ``noise``)."""
        return tuple(float(getattr(self, k)) for k in SENSOR_NOISE_STD)


@dataclass
class EnvSettings(Settings):
    """The env settings below the task's switches (the training config's ``env:``). Defaults follow the paper and
    the reference code (``shared/docs`` §5-§9)."""

    failure_reward: float = setting(-1.0, "replaces the reward of a failure step")
    board_weight: float = setting(20.0, "weight of the board's roll angle in its reward term (20 in eq. 3)")
    foot_weight: float = setting(20.0, "weight of the left foot's distance in its reward term (20 in eq. 6)")
    foot_penalty: float = setting(
        0.0,
        "[1/m] not in the paper: k of a -k D added to the foot term every step (D: the left foot's distance from its "
        "spot), to keep the free foot home; 0: off",
        Number(ge=0, finite=True),
    )
    torso_min_z: float = setting(0.35, "[m] a torso lower than this is a failure")
    foot_max_dist: float = setting(0.08, "[m] the left foot farther than this from its ideal spot is a failure")
    board_max_yaw_deg: float = setting(5.0, "[deg] a board yawed more than this is a failure")
    ground_eps: float = setting(0.002, "[m] board or robot body (not the feet) lower than this touches the ground")
    joint_pos_noise: float = setting(0.03, "[rad] U(+-) joint position noise at reset (Table IV)")
    joint_vel_noise: float = setting(0.1, "[rad/s] U(+-) joint velocity noise at reset (Table IV)")
    action_noise: float = setting(0.003, "std of the additive Gaussian action noise")
    mass_range: Tuple[float, float] = setting(
        (0.85, 1.15), "mass scale of the robot links and the board, drawn once at start-up", ScaleRange()
    )
    kp_range: Tuple[float, float] = setting(
        (0.75, 1.25), "PD stiffness scale, re-drawn at every reset of a world", ScaleRange()
    )
    kd_range: Tuple[float, float] = setting(
        (0.9, 1.1), "PD damping scale, re-drawn at every reset of a world", ScaleRange()
    )
    # not in the paper: the roller's rolling inertia is the least certain number of the scene (the reference's URDF
    # gives ~12x the true one), so a policy for the real board can be trained over a range that holds both
    roller_inertia_range: Tuple[float, float] = setting(
        (1.0, 1.0),
        "the roller's inertia scale (x scene.roller_inertia_scale), drawn once per world at start-up; e.g. "
        "scene.roller_inertia_scale=1 env.roller_inertia_range=[1,12] spans the true roller to the reference's",
        ScaleRange(),
    )
    board_imu: bool = setting(True, "obs=deployable: an IMU on the board (roll angle and rate)", Flag())
    sensor_noise: bool = setting(
        False,
        "Gaussian sensor noise of sensor_noise_std on the actor's readings (obs=paper: on the joint positions and "
        "velocities, torso angular velocity, board angle and, along the board, the roller position; the rest exact)",
        Flag(),
    )
    sensor_noise_std: SensorNoiseStd = setting(
        SensorNoiseStd,
        "with sensor_noise: each sensor's noise std (SensorNoiseStd), e.g. env.sensor_noise_std.joint_vel=0.02",
    )
    obs_latency: int = setting(
        0,
        "control steps the actor's readings are late (0 or 1; the previous targets never are; obs=paper: the "
        "actor acts on the state of the step before, the critic sees the current one)",
        OneOf((0, 1)),
    )
    roller_sensor: bool = setting(
        False, "obs=deployable: a range finder on the board (where the roller is along it)", Flag()
    )
    obs_history: int = setting(
        1,
        f"obs=deployable: consecutive readings the actor sees, newest first (1-{MAX_OBS_HISTORY})",
        Int(1, MAX_OBS_HISTORY),
    )
    capture: bool = setting(True, "run each step as one captured graph (CUDA graph / Warp CPU graph)")
    capacity_check_every: int = setting(
        250,
        "control steps between buffer-overflow checks, besides the checks at the end of every rollout and evaluation "
        "(one host sync; 0: never)",
    )
    # None: the per-world RNG streams come from ``seed``. A list of K seeds splits the worlds into K equal blocks;
    # world w of block k gets the stream that world w of a standalone env with ``seed=seeds[k]`` and
    # ``num_envs // K`` worlds gets (seed-batched training, balance/batched.py). ``seed`` is then unused.
    seeds: Optional[List[int]] = setting(
        None, "per-block world seeds: set only by seed-batched training (use the top-level seeds=[...])", IntList()
    )


def draws_roller_inertia(scale_range) -> bool:
    """Whether ``env.roller_inertia_range`` draws anything (the env and MuJoCo C alike): its default [1, 1] leaves the
    scene's roller, and every run's random streams, as they were."""
    return tuple(float(x) for x in scale_range) != (1.0, 1.0)


@dataclass
class EnvConfig(EnvSettings):
    """Task settings of :class:`balance.env.BalanceEnv`: :class:`EnvSettings` plus the mode, the number of worlds,
    the seed, the task's switches and the scene (a dict of :class:`SceneConfig` settings is taken too)."""

    mode: str = setting("PLS-R", "control mode (paper §II-C, Table V)", ModeName())
    num_envs: int = setting(4096, "parallel worlds", Int(1))
    seed: int = setting(42, "seeds the per-world RNG streams")
    reward: str = setting(
        "reference",
        "reference: the sum the reference code computes (behind the paper's numbers; "
        "it learns, results/pls_r/NOTES.md); paper: eq. 2-6 as printed",
        OneOf(Reward),
    )
    randomize: bool = setting(True, "domain randomization (Table IV)")
    max_episode_length: int = setting(
        1000,
        "control steps at 60 Hz (16.7 s); a time-out is a truncation, not a failure",
        Int(1, text=">= 1", show_repr=False),
    )
    time_out: bool = setting(True, "false: episodes end only by failure (the disturbance test)")
    obs: str = setting(
        "paper",
        "actor observation: paper (Table III) or deployable (on-board sensors; the critic keeps the full state)",
        OneOf(Obs),
    )
    scene: SceneConfig = setting(SceneConfig, "the physics (SceneConfig)")

    def __post_init__(self):
        if isinstance(self.scene, Mapping):
            self.scene = SceneConfig.from_dict(self.scene)
        if isinstance(self.sensor_noise_std, Mapping):
            self.sensor_noise_std = SensorNoiseStd.from_dict(self.sensor_noise_std)
        super().__post_init__()

    def rules(self) -> None:
        if self.seeds is not None and (not self.seeds or self.num_envs % len(self.seeds)):
            raise ConfigError(
                f"seeds={self.seeds!r} is not allowed with num_envs={self.num_envs}; it must be a "
                "non-empty list whose length divides num_envs"
            )

    ITEM = "env setting"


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

    algo: str = setting(
        "ppo",
        "the training algorithm: ppo | distill (set by train=ppo | train=distill)",
        OneOf(Algo, suffix=" (train=ppo | train=distill)"),
    )
    max_iterations: int = setting(
        2250, 'Table II "PPO epochs": PPO iterations (2250 x 32 x 4096 = 295 M steps)', Int(0)
    )
    num_steps_per_env: int = setting(32, "horizon per env and iteration (reference horizon_length)", Int(1))
    save_interval: int = setting(50, "iterations between checkpoints (the last one is always saved)", Int(1))
    learning_rate: float = setting(3.0e-5, "Table II; with schedule=adaptive only the starting value")
    schedule: str = setting(
        "adaptive",
        "adaptive: rsl-rl's KL schedule with desired_kl; fixed: the reference's constant rate",
        OneOf(Schedule),
    )
    desired_kl: float = setting(0.008, 'Table II "KL threshold"')
    clip_param: float = setting(0.2, "Table II")
    entropy_coef: float = setting(0.0, "Table II")
    bounds_loss_coef: float = setting(
        0.0,
        "weight of rl_games' bounds loss on the policy mean beyond +-1.1 (the reference's config: 1e-4; rsl-rl has "
        "none): 0 off; needs ppo_update=sync_free or graph and an MLP actor",
        Number(ge=0),
    )
    gamma: float = setting(0.99, "Table II")
    lam: float = setting(0.95, "Table II (GAE lambda)")
    num_learning_epochs: int = setting(4, "passes over each rollout (reference mini_epochs)", Int(1))
    mini_batch_size: int = setting(
        32768, 'Table II "PPO batch size" (a mini-batch); count = max(1, num_envs * horizon // this)', Int(1)
    )
    num_mini_batches: Optional[int] = setting(None, "null: from mini_batch_size; an integer overrides it")
    value_loss_coef: float = setting(1.0, "rl_games 0.5 * critic_coef 2 = 1.0 on the squared error, as rsl-rl's 1.0")
    max_grad_norm: float = setting(1.0, "rsl-rl always clips (the reference does not: truncate_grads False)")
    use_clipped_value_loss: bool = setting(True, "reference clip_value True")
    normalize_advantage_per_mini_batch: bool = setting(False, "normalize advantages per mini-batch, not per rollout")
    hidden_dims: List[int] = setting([256, 128, 64], "actor and critic hidden layers (paper Fig. 2)")
    activation: str = setting("elu", "actor and critic activation")
    obs_normalization: bool = setting(True, "actor and critic observation normalization (reference normalize_input)")
    init_std: float = setting(1.0, "initial action std (reference sigma_init 0: log std -> std 1)")
    min_std: float = setting(
        0.0,
        "lower bound on every action's std (rsl-rl's std_range; not in the paper, whose std has none): 0 none",
        Number(ge=0),
    )
    rnn_type: Optional[str] = setting(
        None,
        "null: the MLP actor of Fig. 2; gru | lstm: a recurrent actor (or student), the observation through "
        "rnn_num_layers recurrent layers of rnn_hidden_dim, then the MLP of hidden_dims (the critic stays an MLP)",
        OneOf(RnnType, null=True),
    )
    rnn_hidden_dim: int = setting(256, "with rnn_type: the recurrent layers' width (their state per layer)", Int(1))
    rnn_num_layers: int = setting(1, "with rnn_type: the number of stacked recurrent layers", Int(1))
    init_at_random_ep_len: bool = setting(False, "start episodes at random lengths (the reference starts at step 0)")
    init_actor: Optional[str] = setting(
        None,
        "a checkpoint (or run dir) whose policy -- a PPO actor or a distilled student of the same mode and actor "
        "observation -- this new run's actor (or student, distilling) starts from; its action std is init_std",
    )
    init_actor_sha256: Optional[str] = setting(None, "set with init_actor: that checkpoint's sha256")
    init_critic: Optional[str] = setting(
        None,
        "PPO: a PPO checkpoint (or run dir) of the same mode and critic observation whose critic this new "
        "run's critic starts from (e.g. the privileged teacher's, when fine-tuning a student)",
    )
    init_critic_sha256: Optional[str] = setting(None, "set with init_critic: that checkpoint's sha256")
    torch_compile_mode: Optional[str] = setting(
        None,
        "null: eager; default | max-autotune-no-cudagraphs: torch.compile actor and critic",
        OneOf(TorchCompileMode, null=True),
    )
    # sync_free: rsl-rl's update without host syncs per mini-batch (balance/fast_ppo.py; fused Adam, rounding-level
    # differences); graph: sync_free with one mini-batch step replayed from a CUDA graph (CUDA only; sync_free
    # elsewhere), the update 3.4x faster than rsl_rl's on an H200 (results/speed/)
    ppo_update: str = setting(
        "graph",
        "rsl_rl: rsl-rl's PPO.update; sync_free: without host syncs per mini-batch; "
        "graph: sync_free replayed from a CUDA graph",
        OneOf(PpoUpdate),
    )


@dataclass
class DistillConfig(PPOConfig):
    """Teacher-student distillation (rsl-rl 5.5.1's Distillation, DAgger-style): the student acts (its own mean
    plus fixed noise of std ``init_std``), the teacher -- a trained policy with the privileged Table III actor
    observation -- labels every visited state with its action, and the student regresses those actions from its
    own observation (``obs=deployable``: on-board sensors only). PPO's settings, five of them with other defaults,
    and the distillation's own: ``python train.py mode=PLS-R obs=deployable env.obs_history=8 train=distill
    teacher=<checkpoint or run dir>``."""

    algo: str = field_like(PPOConfig, "algo", default="distill")
    max_iterations: int = field_like(PPOConfig, "max_iterations", default=300, help="300 x 32 x 4096 = 39 M env steps")
    learning_rate: float = field_like(
        PPOConfig, "learning_rate", default=1.0e-3, help="Adam; constant unless learning_rate_final is set"
    )
    num_learning_epochs: int = field_like(PPOConfig, "num_learning_epochs", default=2, help="passes over each rollout")
    init_std: float = field_like(
        PPOConfig,
        "init_std",
        default=0.1,
        help="the student's action noise while it collects (fixed: the loss trains the mean only)",
    )
    teacher: Optional[str] = setting(
        None, "required: a checkpoint (or run dir) of the same mode trained with obs=paper"
    )
    teacher_model: Optional[TeacherModel] = setting(None, "filled at the start from the teacher's config")
    learning_rate_final: Optional[float] = setting(
        None,
        "e.g. 1.0e-4: linear decay from learning_rate (iteration 0) to this (the last iteration)",
        Number(gt=0, text="a number > 0 or null", null=True),
    )
    gradient_length: int = setting(4, "rollout steps (of num_envs transitions each) per optimizer step", Int(1))
    loss_type: str = setting("mse", "mse | huber, on the actions", OneOf(LossType))


@dataclass
class RunConfig(Settings):
    """The run's own settings (``configs/config.yaml``)."""

    seed: int = field_like(
        EnvConfig, "seed", help="seeds torch, numpy, python's random and the env (before the env is built)"
    )
    seeds: Optional[List[int]] = setting(
        None,
        "e.g. [1,2,3]: seed-batched training, one policy and num_envs worlds per seed, one env "
        "(balance/batched.py); each seed's run equals seed=<that seed> trained alone",
        Seeds(),
    )
    device: Optional[str] = setting(None, "null: cuda:0 when there is one, else cpu (with a warning)")
    num_envs: int = field_like(EnvConfig, "num_envs")
    run_dir: Optional[str] = setting(None, "null: runs/<mode>/<YYYYmmdd-HHMMSS>_s<seed>")
    resume: Optional[str] = setting(
        None,
        "a checkpoint (model_<it>.pt) or a run directory (its latest checkpoint); reuses that run's config. The "
        "latest checkpoint continues the run; an earlier one starts a new run <run dir>-from<it> (see parent)",
    )
    parent: Optional[str] = setting(
        None,
        "set by resume= from an earlier checkpoint than a run's latest: the checkpoint this run branched from (its "
        "path relative to this run directory; metrics.csv starts with the parent's rows up to it)",
    )
    parent_sha256: Optional[str] = setting(None, "set with parent: that checkpoint's sha256")
    console: str = setting("line", "line: one console line per iteration; full: rsl-rl's block as well", OneOf(Console))
    stop_after_s: Optional[float] = setting(
        None,
        "wall seconds from the start of the command (the set-up counted): after the iteration that passes them, save "
        "a checkpoint and stop (exit 0); resume= continues",
        Number(gt=0, text="a number of seconds > 0 or null", null=True),
    )
    keep_checkpoints: Optional[int] = setting(
        None, "null: keep every checkpoint; N: keep only the newest N model_<it>.pt of the run", Int(1, null=True)
    )
    save_best_after: Optional[int] = setting(
        50,
        "from this iteration on, keep model_best.pt: the checkpoint of the highest mean training reward (the last "
        "100 episodes) so far, named in best.json (the reference's rl_games save_best_after); null: none",
        Int(0, null=True),
    )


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
        if self.init_critic and self.algo == Algo.DISTILL:
            raise ConfigError("init_critic is not allowed with train=distill (a distillation has no critic)")
        if self.bounds_loss_coef > 0 and self.algo == Algo.DISTILL:
            raise ConfigError("bounds_loss_coef is not allowed with train=distill (a PPO loss term)")
        if self.bounds_loss_coef > 0 and (self.ppo_update == PpoUpdate.RSL_RL or self.rnn_type is not None):
            raise ConfigError(
                f"bounds_loss_coef={self.bounds_loss_coef:g} needs ppo_update=sync_free or graph and an MLP actor "
                f"(got ppo_update={self.ppo_update}, rnn_type={self.rnn_type}: rsl-rl's own update, which has no "
                "bounds loss)"
            )

    def env_config(self) -> EnvConfig:
        """The env of this run: the task's switches, ``env:``, ``scene:`` and the run's mode, worlds and seed."""
        scene = SceneConfig(board_attach=self.board_attach, **_shallow(self.scene))
        return EnvConfig(
            **_shallow(self.env),
            mode=self.mode,
            num_envs=self.num_envs,
            seed=self.seed,
            reward=self.reward,
            randomize=self.randomize,
            max_episode_length=self.max_episode_length,
            time_out=self.time_out,
            obs=self.obs,
            scene=scene,
        )


@dataclass
class DistillTrainConfig(DistillConfig, TrainConfig):
    """The config ``python train.py train=distill`` composes: :class:`TrainConfig` with :class:`DistillConfig`'s
    settings."""

    def rules(self) -> None:
        super().rules()
        steps = self.num_learning_epochs * self.num_steps_per_env
        if steps % self.gradient_length:
            raise ConfigError(
                f"gradient_length={self.gradient_length} must divide num_learning_epochs x "
                f"num_steps_per_env = {steps} (else rollout steps are never learned from)"
            )


#: ``train=`` -> the schema of the composed config
TRAIN_SCHEMAS = {Algo.PPO: TrainConfig, Algo.DISTILL: DistillTrainConfig}
#: settings introduced after runs were saved without them, with the value such a run was trained with; every other
#: setting added since the first saved runs (seeds, obs and its sensors, stop_after_s, torch_compile_mode,
#: scene.solver_warnings, env.obs_history, env.roller_sensor, learning_rate_final, bounds_loss_coef) came with the
#: behaviour before it as its default
LEGACY = {
    "scene.roller_shape": "cylinder",  # the cylinder roller was the only shape before scene.roller_shape
    "scene.roller_inertia_scale": 1.0,  # the true roller's inertia before scene.roller_inertia_scale
    "ppo_update": "rsl_rl",  # rsl-rl's own update before ppo_update
}
#: the keys without which a dict is no training config (the mode, the seed and the task's switches)
REQUIRED_KEYS = ("mode", "seed", "reward", "randomize", "board_attach", "max_episode_length", "time_out")
#: keys a run adds to its saved config that are no settings (torchrun: the number of processes)
RECORD_KEYS = ("world_size",)
