"""The options of the tools around training, each field written once with ``setting(default, help, check)``:
evaluation (:class:`EvalConfig`, ``play.py``), the second simulator (:class:`Sim2SimConfig`,
``python -m balance.sim2sim``), seed sweeps (:class:`SweepConfig`), the benchmark (:class:`BenchConfig`) and the
ahead-of-time CUDA kernel build (:class:`PrecompileConfig`).
"""

from __future__ import annotations

import typing
from dataclasses import MISSING, dataclass
from typing import Any, Dict, List, Optional, Tuple

from .fields import (
    Check,
    Choices,
    ConfigError,
    EffortLimit,
    Flag,
    Folder,
    Int,
    ModeName,
    Modes,
    Number,
    OneOf,
    PolicyBackend,
    PpoUpdate,
    PushDir,
    PushProtocol,
    Sampling,
    ScaleRange,
    SceneKeys,
    Seeds,
    Settings,
    TextList,
    TorchCompileMode,
    field_like,
    render,
    setting,
)
from .schema import EnvConfig, SceneConfig, SceneSettings, SensorNoiseStd


# ---------------------------------------------------------------------------------------------------- other tools
def _randomization_rules(cfg) -> None:
    """An evaluation's randomization options only act with ``randomize=true``."""
    if cfg.roller_inertia_range is not None and not cfg.randomize:
        raise ConfigError(
            f"roller_inertia_range={list(cfg.roller_inertia_range)} needs randomize=true (without it the roller is "
            "the scene's: scene.roller_inertia_scale=<x> sets it)"
        )


def _push_rules(cfg) -> None:
    """The disturbance test's rules across fields (of an :class:`EvalConfig` or a :class:`Sim2SimConfig`): the
    checks of :class:`balance.evaluation.PushSchedule`, at the scene's default control step."""
    if not 1 <= cfg.push_duration <= cfg.push_interval:
        raise ConfigError(f"push_duration={cfg.push_duration} is not allowed; it must be in 1..{cfg.push_interval}")
    window = cfg.push_interval * SceneSettings.control_dt
    if not 0 < cfg.push_duration_s <= window:
        raise ConfigError(
            f"push_duration_s={cfg.push_duration_s!r} is not allowed; it must be in (0, {window:g}] "
            "(push_interval x the control step)"
        )


@dataclass
class EvalConfig(Settings):
    """Evaluation of a checkpoint (``play.py``'s options): validation episodes and the disturbance protocol of
    :mod:`balance.evaluation`, rendering, recording and export."""

    episodes: int = setting(2048, "validation episodes (0: skip)", Int(0, text=">= 0", show_repr=False))
    tolerance_episodes: int = setting(2048, "disturbance-test episodes (0: skip)", Int(0, text=">= 0", show_repr=False))
    num_envs: Optional[int] = setting(
        None, "null: min(episodes, 2048 on CUDA / 64 on CPU)", Int(1, text=">= 1", null=True, show_repr=False)
    )
    device: Optional[str] = setting(None, "null: cuda:0 when there is one, else cpu")
    seed: Optional[int] = setting(None, "null: the run's training seed")
    mode: Optional[str] = setting(None, "must match the checkpoint's mode when given", ModeName(null=True))
    randomize: bool = setting(False, "training-time domain randomization during evaluation")
    max_episode_length: int = field_like(
        EnvConfig, "max_episode_length", help="validation episodes: at most this many control steps (16.7 s at 60 Hz)"
    )
    sampling: str = setting(
        "quota", "quota: fixed episodes per env slot (unbiased); first: the first N to finish", OneOf(Sampling)
    )
    push_protocol: str = setting(
        "ours",
        'the headline disturbance test (eval.json "tolerance", Table VI\'s first '
        "tolerance): ours | reference (the reference code's: 3-D pushes of push_duration_s, "
        "the next force counted)",
        OneOf(PushProtocol),
    )
    push_duration_s: float = setting(1 / 120, "push_protocol=reference: each push's length [s] (1/120 or 1/60)")
    compare_protocols: bool = setting(True, "also run the other protocols (ours, reference at 1/120 s and 1/60 s)")
    push_dir: str = setting("horizontal", "push_protocol=ours: horizontal | 3d", OneOf(PushDir))
    push_duration: int = setting(1, "push_protocol=ours: control steps each push lasts (1 = 1/60 s)")
    push_interval: int = setting(120, "control steps between pushes (2 s)", Int(1, text=">= 1", show_repr=False))
    push_increment: float = setting(10.0, "[N] per push", Number(gt=0))
    tolerance_max_steps: int = setting(
        24000,
        "safety cap on the disturbance test's length (censors what is still up)",
        Int(0, text=">= 0", show_repr=False),
    )
    progress_s: float = setting(
        60.0,
        "a line of the episodes counted so far at most every this many seconds (0: none)",
        Number(ge=0, text=">= 0"),
    )
    video: bool = setting(False, "MP4 + GIF of a few episodes (software renderer, headless)")
    video_frames: int = setting(
        1200, "20 s at 60 Hz: a full 1000-step episode and the start of the next", Int(0, text=">= 0", show_repr=False)
    )
    video_width: int = setting(640, "video width [px]")
    video_height: int = setting(480, "video height [px]")
    record_usd: bool = setting(False, "time-sampled USD of a rollout (usdview)")
    usd_frames: int = setting(300, "frames of the USD rollout", Int(0, text=">= 0", show_repr=False))
    export: bool = setting(
        False,
        "<run>/exported/model_<it>/: policy.onnx, policy.pt, policy.npz (normalizer folded "
        "in, checked) and manifest.json",
    )
    out_dir: Optional[str] = setting(
        None,
        "null: <run>/eval/model_<it>[-<the settings that differ>]/; a folder: "
        "written there (refused if it holds another checkpoint's or settings' eval)",
    )
    sensor_noise: Optional[bool] = setting(None, "Gaussian sensor noise other than the run's (null: as trained)")
    obs_latency: Optional[int] = setting(
        None,
        "0 or 1 control step of the actor's sensor latency (null: as trained)",
        OneOf((0, 1), null=True, show_null=False),
    )
    sensor_noise_std: Dict[str, Any] = setting(
        {},
        "sensor noise stds other than the run's, e.g. sensor_noise_std.roller_offset=0.001 (they "
        "apply with sensor noise on)",
        SceneKeys(SensorNoiseStd, "sensor noise stds"),
        keys=SensorNoiseStd,
    )
    roller_inertia_range: Optional[Tuple[float, float]] = setting(
        None,
        "with randomize=true: the roller's inertia scale range other than the run's env.roller_inertia_range (null: "
        "as trained; [1,1]: the scene's roller alone)",
        ScaleRange(null=True),
    )
    scene: Dict[str, Any] = setting(
        {},
        "physics other than the run's, e.g. scene.roller_shape=cylinder (robustness "
        "checks); empty: the scene the policy was trained in",
        SceneKeys(SceneConfig),
        keys=SceneConfig,
    )

    def rules(self) -> None:
        _push_rules(self)
        _randomization_rules(self)
        if self.video and self.video_frames < 2:
            raise ConfigError("video_frames must be >= 2")


@dataclass
class Sim2SimConfig(Settings):
    """The options of ``python -m balance.sim2sim`` (an exported policy in MuJoCo's C engine): the evaluation's
    episodes and disturbance test (:class:`EvalConfig`'s settings, with fewer episodes: one CPU world) and the
    second simulator's own."""

    episodes: int = field_like(
        EvalConfig, "episodes", default=100, help="validation episodes (<= max_episode_length steps each; 0: skip)"
    )
    tolerance_episodes: int = field_like(EvalConfig, "tolerance_episodes", default=20)
    seed: Optional[int] = field_like(EvalConfig, "seed")
    mode: Optional[str] = field_like(EvalConfig, "mode", help="must match the run's mode when given")
    config: Optional[str] = setting(None, "the run's config.yaml or checkpoint, when the path does not lead to it")
    max_episode_length: int = field_like(EvalConfig, "max_episode_length")
    push_protocol: str = field_like(
        EvalConfig,
        "push_protocol",
        help="the disturbance test: ours | reference (the "
        "reference code's: 3-D pushes of push_duration_s, the next force counted)",
    )
    push_duration_s: float = field_like(EvalConfig, "push_duration_s")
    push_dir: str = field_like(EvalConfig, "push_dir")
    push_duration: int = field_like(EvalConfig, "push_duration")
    push_interval: int = field_like(EvalConfig, "push_interval")
    push_increment: float = field_like(EvalConfig, "push_increment")
    tolerance_max_steps: int = field_like(
        EvalConfig, "tolerance_max_steps", help="per episode (>= 1); an episode still up then is censored"
    )
    progress_s: float = field_like(EvalConfig, "progress_s")
    effort_limit: str = setting(
        "joint",
        "joint: actuatorfrcrange on the joint (as Newton compiles it) | actuator: the actuator's forcerange",
        OneOf(EffortLimit),
    )
    backend: str = setting(
        "auto",
        "the policy's runtime (balance.deploy): onnx (policy.onnx on onnxruntime) | numpy (policy.npz) | auto "
        "(onnx when onnxruntime is installed and policy.onnx is there, else numpy)",
        OneOf(PolicyBackend),
    )
    out_dir: Optional[str] = field_like(
        EvalConfig, "out_dir", help="null: <run>/sim2sim/model_<it>[-<the settings that differ>]/"
    )
    sensor_noise: Optional[bool] = field_like(EvalConfig, "sensor_noise")
    sensor_noise_std: Dict[str, Any] = field_like(EvalConfig, "sensor_noise_std")
    obs_latency: Optional[int] = field_like(EvalConfig, "obs_latency")
    randomize: bool = field_like(
        EvalConfig,
        "randomize",
        help="training-time domain randomization: masses, PD gains and action noise as the run's env draws them "
        "(masses and gains at every episode's start)",
    )
    roller_inertia_range: Optional[Tuple[float, float]] = field_like(EvalConfig, "roller_inertia_range")
    scene: Dict[str, Any] = field_like(EvalConfig, "scene")

    def rules(self) -> None:
        if self.tolerance_max_steps < 1:
            raise ConfigError(f"tolerance_max_steps={self.tolerance_max_steps} is not allowed; it must be >= 1")
        _push_rules(self)
        _randomization_rules(self)


@dataclass
class SweepConfig(Settings):
    """The options of a seed sweep (``python -m balance.sweep``) beyond its command and the train.py and play.py
    settings it passes on."""

    #: a new sweep's runs folder and seeds (runs=null, seeds=null and nothing recorded)
    DEFAULT_RUNS: typing.ClassVar[str] = "runs/sweep"
    DEFAULT_SEEDS: typing.ClassVar[Tuple[int, ...]] = (1, 2, 3, 4, 5)

    modes: Optional[List[str]] = setting(None, "null: the sweep's recorded modes, else all six", Modes())
    seeds: Optional[List[int]] = setting(
        None, f"null: each mode's recorded seeds, else {render(DEFAULT_SEEDS)} (the paper's count)", Seeds(single=True)
    )
    out: str = setting("results/repro", "the sweep's folder (sweep.json, figures, tables, records)", Folder())
    runs: Optional[str] = setting(
        None, f"null: the recorded runs folder, else {DEFAULT_RUNS} (run dirs <runs>/<mode>/s<seed>)", Folder(null=True)
    )
    evaluate: bool = setting(True, "false: train only", Flag(show_raw=True))
    threshold: float = setting(
        800.0,
        "the reward line of Fig. 5 and the threshold crossings",
        Number(text="a number", finite=True, show_raw=True),
    )
    stop_after_s: Optional[float] = setting(
        None,
        "this command's time budget [s] (not part of the sweep's settings)",
        Number(gt=0, text="a number of seconds > 0", null=True, finite=True, show_raw=True),
    )
    sweeps: Optional[List[str]] = setting(
        None, "compare: the sweep folders (their out=) drawn and tabulated together, 2 to 4", TextList("folder")
    )
    labels: Optional[List[str]] = setting(
        None, "compare: one label per sweep (null: each folder's name)", TextList("label")
    )


@dataclass
class PrecompileConfig(Settings):
    """Ahead-of-time CUDA kernel build options (``python -m balance.precompile``)."""

    out: str = setting(MISSING, "the Warp kernel cache to fill (WARP_CACHE_PATH on the GPU node)", Folder())
    arch: List[int] = setting([90], "CUDA architectures (90: H100, H200; 80: A100; 89: L40S, RTX 4090)")
    only: Optional[str] = setting(None, "compile only the Warp modules whose name starts with this (null: all)")

    def rules(self) -> None:
        if not self.arch or any(a < 50 or a > 200 for a in self.arch):
            raise ConfigError(
                f"arch={render(self.arch)} is not allowed; it must be a non-empty list of CUDA architectures "
                "such as [90] or [80,90]"
            )


def scene_variant(text: str, what: str = "variants entry") -> dict:
    """One entry of the benchmark's ``variants``: space-separated ``key=value`` scene settings (Hydra's value
    grammar), e.g. ``'iterations=5 ls_iterations=5'`` -> ``{"iterations": 5, "ls_iterations": 5}``, checked as
    :class:`SceneConfig` settings; anything else is one :class:`ConfigError` line, which names the text as ``what``
    (another tool's scene settings: its own name for them)."""
    from .hydra import _fraction, parse_overrides

    out = {}
    for item in str(text).split():
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ConfigError(f"{what} {text!r}: {item!r} is not key=value")
        if key == "substeps":
            raise ConfigError(f"{what} {text!r}: substeps is not a variant setting; use substeps=[...]")
        value = parse_overrides([item])[0].value()
        out[key] = _fraction(BenchConfig, f"scene.{key}", value) if key in SceneConfig.__dataclass_fields__ else value
    if not out:
        raise ConfigError("variants entries must not be empty; e.g. variants=['robot_contacts=feet','iterations=5']")
    try:
        SceneConfig.from_dict(out)
    except ConfigError as e:
        raise ConfigError(f"{what} {text!r}: {e}") from None
    return out


class SceneVariants(Check):
    """A list of :func:`scene_variant` strings (one string: a list of one)."""

    def __call__(self, name, value, raw=None):
        value = [value] if isinstance(value, str) else value
        if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
            shown = raw if raw is not None else render(value)
            raise ConfigError(
                f"{name}={shown} is not allowed; it must be a list of quoted scene settings, "
                f"e.g. {name}=['robot_contacts=feet','iterations=5 ls_iterations=5']"
            )
        for v in value:
            scene_variant(v)
        return list(value)


@dataclass
class BenchConfig(Settings):
    """Throughput benchmark options (``python -m balance.bench``)."""

    worlds: List[int] = setting([1024, 4096, 16384], "worlds per row")
    substeps: Optional[List[int]] = setting(
        None, "substeps per control step, one set of rows each (null: the scene's default)"
    )
    device: Optional[str] = setting(None, "warp device (null: cuda:0 if present, else cpu)")
    steps: int = setting(200, "timed control steps per row", Int(1))
    warmup: int = setting(20, "untimed control steps before each row", Int(0))
    env: bool = setting(False, "also time the full env step (random actions)")
    ppo: int = setting(0, "with env=true: also time end-to-end PPO training over this many iterations (0: off)", Int(0))
    ppo_compile: Optional[str] = setting(
        None, "with ppo: one more PPO row with torch.compile'd actor and critic", OneOf(TorchCompileMode, null=True)
    )
    ppo_update: List[str] = setting(
        [], "with ppo: one more PPO row per ppo_update (balance/fast_ppo.py)", Choices(PpoUpdate)
    )
    profile: Optional[int] = setting(
        None, "with env=true: split one training iteration at this many worlds (one of worlds) into its phases"
    )
    kernels: int = setting(
        0,
        "CUDA: also time every physics kernel over this many eager control steps at the first "
        "worlds and substeps (0: off)",
        Int(0),
    )
    mode: str = field_like(EnvConfig, "mode")
    scene: Dict[str, Any] = setting(
        {},
        "scene settings for every row, e.g. scene.iterations=10 scene.cone=elliptic",
        SceneKeys(SceneConfig),
        keys=SceneConfig,
    )
    variants: List[str] = setting(
        [],
        "scene settings benchmarked against scene.* alone in the same run, one set of rows each (space-separated "
        "key=value), e.g. variants=['robot_contacts=feet','iterations=5 ls_iterations=5']",
        SceneVariants(),
    )
    json: Optional[str] = setting(None, "write the rows to this JSON file")
    md: Optional[str] = setting(None, "write the table to this Markdown file")

    def rules(self) -> None:
        if not self.worlds or any(n < 1 for n in self.worlds):
            raise ConfigError(
                f"worlds={render(self.worlds)} is not allowed; it must be a non-empty list of integers >= 1"
            )
        if self.substeps is not None and (not self.substeps or any(s < 1 for s in self.substeps)):
            raise ConfigError(
                f"substeps={render(self.substeps)} is not allowed; it must be a non-empty list of integers >= 1 or null"
            )
        if (self.ppo_compile or self.ppo_update) and not self.ppo:
            raise ConfigError("ppo_compile and ppo_update need ppo=<iterations>")
        if (self.ppo or self.profile is not None) and not self.env:
            raise ConfigError("ppo and profile need env=true")
        if self.profile is not None and self.profile not in self.worlds:
            raise ConfigError(f"profile={self.profile} must be one of worlds={render(self.worlds)}")
        if "substeps" in self.scene:
            raise ConfigError("scene.substeps is not a bench setting; use substeps=[...] (one set of rows each)")
