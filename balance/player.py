"""The ``play.py`` front end: evaluate a checkpoint (paper §III-A, Table VI), render, record and export it.

``python play.py <checkpoint or run dir> [key=value ...]``; the options are the fields of :class:`PlayConfig`, the
config tree's :class:`balance.config.EvalConfig` (``python play.py --help`` lists them with their defaults).
Everything about the policy and the env (mode, board variant, reward variant, physics) comes from the run's
saved config (the checkpoint's ``infos["config"]``, else ``config.yaml`` beside it).

Writes ``eval.json`` and ``table_vi.md`` (and the video, the USD) into ``<run dir>/eval/model_<it>/`` for the
default settings, ``<run dir>/eval/model_<it>-<options that differ, e.g. scene.friction=0.7,episodes=64>/``
otherwise (:mod:`balance.outputs`; the options of :data:`NOT_IN_NAME` are not part of the name), or into
``out_dir``, which may not hold the eval.json of another checkpoint or other settings. ``export=true`` writes
``<run dir>/exported/model_<it>/`` (``<out_dir>/exported/`` with ``out_dir``) with its ``manifest.json``. eval.json
records every option as run (``options``, ``out_dir`` aside), the checkpoint's sha256, and paths relative to its
folder.
"""

from __future__ import annotations

import datetime
from pathlib import Path

from . import cli, outputs, runs, train_config
from .config import EvalConfig, parse_options
from .runs import UsageError
from .scene import CapacityError

USAGE = "usage: python play.py <checkpoint.pt | run_dir> [key=value ...]"


#: play.py's options: the evaluation settings of the config tree (``key=value`` after the checkpoint path)
PlayConfig = EvalConfig


#: the keys eval.json always has
EVAL_FIELDS = (
    "checkpoint",
    "checkpoint_sha256",
    "iteration",
    "run_dir",
    "mode",
    "board_attach",
    "reward",
    "train_seed",
    "seed",
    "device",
    "num_envs",
    "randomize",
    "deterministic",
    "sampling",
    "scene_overrides",
    "sensor_overrides",
    "options",
    "validation",
    "tolerance",
    "tolerances",
    "table_vi_row",
    "video",
    "usd",
    "export",
    "created",
    "versions",
)

#: options that do not change the numbers: left out of an evaluation folder's name and of the check that an
#: ``out_dir`` holds the same settings (eval.json's ``options`` records them all the same); ``mode`` only has to
#: match the checkpoint's
NOT_IN_NAME = (
    "device",
    "mode",
    "progress_s",
    "video",
    "video_frames",
    "video_width",
    "video_height",
    "record_usd",
    "usd_frames",
    "export",
    "out_dir",
)


def parse_args(argv: list[str]) -> tuple[Path, PlayConfig]:
    """The checkpoint (or run dir) and the options, every option checked (the scene's keys and values by
    :class:`balance.config.SceneConfig`) before the checkpoint is read."""
    if not argv:
        raise UsageError(f"missing checkpoint; {USAGE}")
    ckpt, rest = argv[0], argv[1:]
    if "=" in ckpt:
        raise UsageError(f"the first argument must be the checkpoint, got {ckpt!r}; {USAGE}")
    return Path(ckpt), parse_options(rest, PlayConfig)


def push_schedules(opts: PlayConfig, step_dt: float = 1 / 60) -> list:
    """The disturbance tests an evaluation runs, the headline (``push_protocol``) first; with ``compare_protocols``
    also ours and the reference protocol at both of its push lengths (:data:`balance.evaluation.REFERENCE_DURATIONS`),
    each once."""
    from .evaluation import REFERENCE_DURATIONS, PushSchedule

    common = dict(interval=opts.push_interval, increment=opts.push_increment, step_dt=step_dt)
    ours = PushSchedule(duration=opts.push_duration, direction=opts.push_dir, **common)
    head = (
        ours
        if opts.push_protocol == "ours"
        else PushSchedule(protocol=opts.push_protocol, duration_s=opts.push_duration_s, **common)
    )
    out = [head]
    if opts.compare_protocols:
        others = [ours] + [PushSchedule(protocol="reference", duration_s=d, **common) for d in REFERENCE_DURATIONS]
        out += [o for o in others if o.label not in {s.label for s in out}]
    return out


def build_actor(train_cfg: dict, device: str):
    """The trained actor (rsl-rl ``MLPModel``, or ``RNNModel`` for a run with ``rnn_type``; eval mode) for a run
    config, weights not yet loaded."""
    import torch
    from omegaconf import OmegaConf
    from rsl_rl import models
    from tensordict import TensorDict

    from .modes import get_mode

    mode = get_mode(train_cfg["mode"])
    rc = train_config.rslrl_config(OmegaConf.create(train_cfg), 1)
    kw = dict(rc["actor"] if "actor" in rc else rc["student"])  # PPO's actor, or a distilled student
    model = getattr(models, kw.pop("class_name"))
    from .env import EnvConfig, policy_obs_size

    env_cfg = EnvConfig.from_dict(
        {"mode": mode.name, "num_envs": 1, **train_config.env_overrides(OmegaConf.create(train_cfg))}
    )
    obs = TensorDict({"policy": torch.zeros(1, policy_obs_size(env_cfg))}, batch_size=[1])
    return model(obs, {"actor": ["policy"]}, "actor", mode.num_actions, **kw).to(device).eval()


def checkpoint_env(path, num_envs: int, device: str = "cpu", seed: int = 3, **overrides):
    """A checkpoint's env as it was trained (its env settings, ``overrides`` over them, the env's ``seed``) and its
    actor with the checkpoint's weights: ``(env, actor, train_cfg, checkpoint)`` (the analysis scripts under
    ``results/``)."""
    from omegaconf import OmegaConf

    from . import make_env

    found = runs.find_checkpoint(path)
    ckpt = runs.load_checkpoint(found)
    cfg = runs.checkpoint_config(ckpt, found)
    over = {**train_config.env_overrides(OmegaConf.create(cfg)), "seed": seed, **overrides}
    env = make_env(cfg["mode"], num_envs, device=device, **over)
    actor = build_actor(cfg, device)
    actor.load_state_dict(runs.policy_state_dict(ckpt))
    return env, actor, cfg, ckpt


def drive(env, actor, steps: int, push_std: float = 0.0, push_every: int = 120, push_at: int = 60, seed: int = 0):
    """Step ``env`` ``steps`` times and yield ``(t, actions, obs, rewards, dones)`` after each step: the actor's
    deterministic actions on the current observation (``actor=None``: uniform random actions in [-1, 1] from a torch
    generator seeded with ``seed``), and with ``push_std`` > 0 a horizontal push at the torso, N(0, ``push_std``) N
    per axis from a numpy generator seeded with ``seed``, for the one control step ``t % push_every == push_at``
    (none otherwise)."""
    import numpy as np
    import torch

    gen, rng = torch.Generator().manual_seed(seed), np.random.default_rng(seed)
    n = env.num_envs
    obs = env.get_observations()
    for t in range(steps):
        with torch.no_grad():
            a = actor(obs) if actor is not None else torch.rand((n, env.num_actions), generator=gen) * 2 - 1
        push = np.zeros((n, 3), np.float32)
        if push_std > 0 and t % push_every == push_at:
            push[:, :2] = rng.normal(0.0, push_std, (n, 2))
        env.scene.push_force.assign(push)
        obs, rew, done, _ = env.step(a.to(env.device))
        yield t, a, obs, rew, done


def active_contacts(env):
    """The active contacts of every world after the env's last step: ``(worlds, pairs)``, each contact's world and
    its geom pair, each geom named by its body (``"ground"`` for the ground plane), the two names sorted (the
    analysis scripts under ``results/``)."""
    m, d = env.scene.solver.mj_model, env.scene.solver.mjw_data
    names = [m.geom(g).name.split("/")[-2] if "/" in m.geom(g).name else "ground" for g in range(m.ngeom)]
    k = int(d.nacon.numpy()[0])
    pairs = [tuple(sorted((names[a], names[b]))) for a, b in d.contact.geom.numpy()[:k]]
    return d.contact.worldid.numpy()[:k], pairs


def _make_env(train_cfg: dict, opts: PlayConfig, num_envs: int, device: str, seed: int, time_out: bool):
    from . import make_env

    over = train_config.eval_env_overrides(
        train_cfg,
        time_out=time_out,
        max_episode_length=opts.max_episode_length,
        randomize=opts.randomize,
        scene=opts.scene,
        roller_inertia_range=opts.roller_inertia_range,
        sensors=train_config.sensor_overrides(train_cfg, opts.sensor_noise, opts.obs_latency, opts.sensor_noise_std),
    )
    over["seed"] = seed
    try:
        return make_env(mode=train_cfg["mode"], num_envs=num_envs, device=device, **over)
    except ValueError as e:
        raise UsageError(str(e)) from None


def _versions() -> dict:
    import importlib.metadata as md

    out = {}
    for p in ("torch", "warp-lang", "newton", "rsl-rl-lib", "mujoco-warp"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def run(checkpoint, opts: PlayConfig, replace: bool = False) -> dict:
    """Evaluate ``checkpoint`` per ``opts``; returns the eval.json dict (also written to disk, :func:`out_folder`;
    not when only exporting), with ``path`` (eval.json's, or None) and ``export_dir`` (or None) added.
    ``replace``: an explicit ``out_dir`` may hold another checkpoint's evaluation or one with other settings (the
    sweep's folder of each run's latest evaluation)."""
    import gc
    import shutil

    from .evaluation import table_vi_header, table_vi_row

    evaluates = bool(opts.episodes or opts.tolerance_episodes or opts.video or opts.record_usd)
    if not evaluates and not opts.export:
        raise UsageError(
            "nothing to do: episodes=0 and tolerance_episodes=0 without video=true, record_usd=true or export=true"
        )
    cli.quiet()
    ckpt_path = runs.find_checkpoint(checkpoint)
    ckpt = runs.load_checkpoint(ckpt_path, map_location="cpu")
    cfg = runs.checkpoint_config(ckpt, ckpt_path)
    if not isinstance(cfg, dict) or "mode" not in cfg:
        raise UsageError(f"the config of checkpoint {ckpt_path} has no mode")
    if opts.mode is not None and opts.mode != cfg["mode"]:
        raise UsageError(f"mode={opts.mode} does not match checkpoint {ckpt_path.name}, trained in mode {cfg['mode']}")
    sensors = train_config.sensor_overrides(
        cfg, opts.sensor_noise, opts.obs_latency, opts.sensor_noise_std
    )  # checked before any work
    sha = outputs.sha256(ckpt_path)
    options = outputs.settings(opts, ("out_dir",))
    it = ckpt.get("iter")
    out_dir, exp_dir = out_folder(ckpt_path, opts, it), export_folder(ckpt_path, opts, it)
    if evaluates and not (replace and opts.out_dir):
        outputs.check_folder(out_dir, "eval.json", {"checkpoint_sha256": sha}, options, NOT_IN_NAME)
    if opts.export:
        outputs.check_folder(exp_dir, "manifest.json", {"checkpoint_sha256": sha}, {}, ())
    device = train_config.resolve_device(opts.device)
    seed = int(cfg.get("seed", 0) if opts.seed is None else opts.seed)
    train_config.seed_everything(seed)
    try:
        actor = build_actor(cfg, device)
        weights = runs.policy_state_dict(ckpt)
        mismatch = runs.state_mismatch({"actor_state_dict": weights}, {"actor_state_dict": actor.state_dict()})
        if mismatch is None:
            actor.load_state_dict(weights)
    except Exception as e:
        mismatch = str(e).splitlines()[0]
    if mismatch is not None:
        raise UsageError(f"checkpoint {ckpt_path} does not match its config: {mismatch}")
    actor.eval()
    staged = evaluates and not opts.out_dir  # a folder named by the settings: written beside it, then swapped in
    work = exp_work = None
    made_out_dir = False
    try:
        if evaluates:
            work = outputs.staging(out_dir) if staged else out_dir
            made_out_dir = not work.exists()
            work.mkdir(parents=True, exist_ok=True)
        try:
            result = _evaluate(ckpt, ckpt_path, cfg, opts, device, seed, sensors, actor, work, out_dir)
        except CapacityError as e:  # an evaluation on overflowing physics has no result
            if not staged and not made_out_dir:
                raise UsageError(f"{e}; the evaluation was not written (rerun with larger sizes)") from None
            shutil.rmtree(work, ignore_errors=True)
            raise UsageError(f"{e}; nothing was written (rerun with larger sizes)") from None
        result.update(
            checkpoint=outputs.relative(ckpt_path, out_dir),
            checkpoint_sha256=sha,
            run_dir=outputs.relative(ckpt_path.parent, out_dir),
            options=options,
        )
        if opts.export:
            exp_work = outputs.staging(exp_dir)
            result["export"] = _export(
                actor, exp_work, exp_dir, out_dir, result.pop("_sample_obs"), ckpt_path, sha, int(ckpt["iter"]), cfg
            )
            outputs.replace_folder(exp_work, exp_dir)
        result.pop("_sample_obs", None)
        labels = list(result["tolerances"]) or [s.label for s in push_schedules(opts)]
        row = table_vi_row(cfg["mode"], result["validation"], *[result["tolerances"].get(k) for k in labels])
        result["table_vi_row"] = row
        result["created"] = datetime.datetime.now().isoformat(timespec="seconds")
        result["versions"] = _versions()
        if evaluates:
            outputs.write_json(work / "eval.json", result)
            runs.atomic_write(work / "table_vi.md", lambda tmp: tmp.write_text(f"{table_vi_header(labels)}\n{row}\n"))
            if staged:
                outputs.replace_folder(work, out_dir)
            print(f"eval: {out_dir / 'eval.json'}", flush=True)
    finally:
        for tmp in (work if staged else None, exp_work):
            if tmp is not None and tmp.exists():
                shutil.rmtree(tmp, ignore_errors=True)
        gc.collect()
    print(row, flush=True)
    return dict(
        result, path=str(out_dir / "eval.json") if evaluates else None, export_dir=str(exp_dir) if opts.export else None
    )


def out_folder(ckpt_path: Path, opts: PlayConfig, iteration: int | None = None) -> Path:
    """Where play.py writes an evaluation: ``out_dir``, else ``<run dir>/eval/<checkpoint stem>[-<settings>]``
    (:func:`balance.runs.checkpoint_stem`; :func:`balance.outputs.folder_name`, without the options of
    :data:`NOT_IN_NAME`)."""
    if opts.out_dir:
        return Path(opts.out_dir)
    return (
        Path(ckpt_path).parent
        / "eval"
        / outputs.folder_name(runs.checkpoint_stem(ckpt_path, iteration), opts, NOT_IN_NAME)
    )


def export_folder(ckpt_path: Path, opts: PlayConfig, iteration: int | None = None) -> Path:
    """Where ``export=true`` writes: ``<out_dir>/exported``, else ``<run dir>/exported/<checkpoint stem>``."""
    if opts.out_dir:
        return Path(opts.out_dir) / "exported"
    return Path(ckpt_path).parent / "exported" / runs.checkpoint_stem(ckpt_path, iteration)


def _evaluate(ckpt, ckpt_path, cfg, opts, device, seed, sensors, actor, work, shown) -> dict:
    """The episodes, video and USD of :func:`run` (files into ``work``, shown at ``shown``)."""
    import gc

    from .evaluation import Progress, tolerance_episodes, validation_episodes

    n_max = max(opts.episodes, opts.tolerance_episodes, 1)
    num_envs = opts.num_envs or min(n_max, 2048 if device.startswith("cuda") else 64)
    mode = cfg["mode"]
    print(
        f"{ckpt_path}: mode {mode}, iteration {ckpt['iter']}, board_attach {cfg.get('board_attach')}, "
        f"reward {cfg.get('reward')}; {num_envs} envs on {device}, randomize={opts.randomize}"
        + "".join(f", scene.{k}={v}" for k, v in opts.scene.items())
        + "".join(f", {k}={v}" for k, v in sensors.items()),
        flush=True,
    )
    result = {
        "checkpoint": None,
        "checkpoint_sha256": None,
        "iteration": int(ckpt["iter"]),
        "run_dir": None,
        "mode": mode,
        "board_attach": cfg.get("board_attach"),
        "reward": cfg.get("reward"),
        "train_seed": cfg.get("seed"),
        "seed": seed,
        "device": device,
        "num_envs": num_envs,
        "randomize": bool(opts.randomize),
        "deterministic": True,
        "sampling": opts.sampling,
        "scene_overrides": dict(opts.scene),
        "sensor_overrides": sensors,
        "options": None,
        "validation": None,
        "tolerance": None,
        "tolerances": {},
        "table_vi_row": None,
        "video": None,
        "usd": None,
        "export": None,
        "_sample_obs": None,
    }
    if opts.episodes or opts.video or opts.record_usd:
        env = _make_env(cfg, opts, num_envs, device, seed, time_out=True)
        result["_sample_obs"] = env.get_observations()["policy"][:64].cpu()
        if opts.episodes:
            progress = Progress("validation", opts.episodes, opts.progress_s)
            v = validation_episodes(env, actor, opts.episodes, sampling=opts.sampling, progress=progress)
            result["validation"] = v
            print(
                f"validation: {v['episodes']} episodes, reward {v['reward_mean']:.1f} ± {v['reward_std']:.1f}, "
                f"steps {v['steps_mean']:.1f} ± {v['steps_std']:.1f} ({v['failures']} failures, "
                f"{v['time_outs']} time-outs) in {v['wall_time_s']:.1f} s",
                flush=True,
            )
        if opts.video or opts.record_usd:
            if env.num_envs > 16:  # a small env for rendering: stepping all worlds only to draw one is waste
                del env
                gc.collect()
                env = _make_env(cfg, opts, 1, device, seed, time_out=True)
            if opts.video:
                result["video"] = _video(env, actor, opts, work, shown, mode, ckpt_path)
            if opts.record_usd:
                from .recording import record_usd

                usd = record_usd(env, actor, work / f"{ckpt_path.stem}_rollout.usd", opts.usd_frames)
                result["usd"] = dict(usd, path=Path(usd["path"]).name)
                print(f"usd: {shown / result['usd']['path']} ({opts.usd_frames} frames)", flush=True)
        del env
        gc.collect()
    if opts.tolerance_episodes:
        env = _make_env(cfg, opts, num_envs, device, seed, time_out=False)
        for sched in push_schedules(opts, env.step_dt):  # each protocol on the same episodes' seed
            t = tolerance_episodes(
                env,
                actor,
                opts.tolerance_episodes,
                sched,
                seed=seed,
                sampling=opts.sampling,
                max_steps=opts.tolerance_max_steps,
                progress=Progress(f"tolerance ({sched.label})", opts.tolerance_episodes, opts.progress_s),
            )
            result["tolerances"][sched.label] = t
            if result["tolerance"] is None:
                result["tolerance"] = t
            how = (
                f"{opts.push_dir}, {opts.push_duration} step pushes"
                if sched.protocol == "ours"
                else f"3d, {sched.duration_s:.4g} s pushes, next-force count"
            )
            print(
                f"tolerance ({sched.label}): {t['episodes']} episodes, {t['tolerance_mean']:.1f} ± "
                f"{t['tolerance_std']:.1f} N ({how}; censored {t['censored']}) in {t['wall_time_s']:.1f} s",
                flush=True,
            )
        del env
        gc.collect()
    return result


def _export(
    actor, work: Path, final: Path, out_dir: Path, sample_obs, ckpt_path: Path, sha: str, iteration: int, cfg: dict
) -> dict:
    """The policy's export into ``work`` (to become ``final``) with its manifest; eval.json's ``export`` entry
    (paths relative to ``out_dir``)."""
    from .export import export_policy, write_manifest

    try:
        info = export_policy(actor, work, sample_obs=sample_obs)
    except RuntimeError as e:
        raise UsageError(str(e)) from None
    write_manifest(
        work,
        info,
        checkpoint=ckpt_path,
        checkpoint_sha256=sha,
        iteration=iteration,
        run_cfg=cfg,
        versions=dict(_versions(), **_export_versions()),
    )
    err = info["max_abs_error"]
    npz = f", numpy {err['numpy']:.1e}" if "numpy" in err else ""
    print(
        f"export: {final} (policy.onnx, policy.pt{', policy.npz' if npz else ''}, manifest.json; max abs error "
        f"onnx {err['onnx']:.1e}, torchscript {err['torchscript']:.1e}{npz})",
        flush=True,
    )

    def rel(name):
        return outputs.relative(final / name, out_dir)

    return dict(
        info,
        folder=outputs.relative(final, out_dir),
        manifest=rel("manifest.json"),
        onnx=rel("policy.onnx"),
        torchscript=rel("policy.pt"),
        numpy=rel("policy.npz") if info["numpy"] else None,
    )


def _export_versions() -> dict:
    import importlib.metadata as md

    out = {}
    for p in ("onnx", "onnxruntime", "numpy"):
        try:
            out[p] = md.version(p)
        except md.PackageNotFoundError:
            out[p] = None
    return out


def _video(env, actor, opts: PlayConfig, work: Path, shown: Path, mode: str, ckpt_path: Path) -> dict:
    from .recording import rollout_frames, write_video

    frames, info = rollout_frames(
        env,
        actor,
        opts.video_frames,
        width=opts.video_width,
        height=opts.video_height,
        label=f"{mode}  {ckpt_path.name}",
    )
    mp4, gif = f"{ckpt_path.stem}.mp4", f"{ckpt_path.stem}.gif"
    try:
        write_video(frames, work / mp4, fps=round(1.0 / env.step_dt), gif_path=work / gif)
    except RuntimeError as e:
        raise UsageError(str(e)) from None
    print(
        f"video: {shown / mp4} ({len(frames)} frames, {info['episodes_started']} episode(s)), {shown / gif}", flush=True
    )
    return dict(info, mp4=mp4, gif=gif, width=opts.video_width, height=opts.video_height, fps=round(1.0 / env.step_dt))


def main(argv: list[str] | None = None) -> int:
    """``play.py``'s entry point: returns the exit code (2 with ``error: ...`` on stderr for bad input)."""
    from . import cli

    return cli.main(argv, USAGE, PlayConfig, lambda args: run(*parse_args(args)))
