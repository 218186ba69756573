"""Throughput benchmark: physics-only, full env step and end-to-end PPO steps per second, with a profile.

    python -m balance.bench worlds=[1024,4096,16384] [substeps=[2,4]] [env=true] [ppo=5] [profile=4096]
                            [device=cuda:0] [json=out.json] [md=out.md] [scene.<key>=<value> ...]
                            [variants=['robot_contacts=feet','iterations=5 ls_iterations=5']] [kernels=50]

The options are ``key=value``, the fields of :class:`balance.config.BenchConfig` (``--help`` lists them with their
defaults). Physics-only: one control step = ``substeps`` SolverMuJoCo steps of the full scene (robot + board +
roller), captured in a CUDA graph (a Warp CPU graph on CPU) and replayed. With ``env=true`` the rows come from one
env build per setting: ``BalanceEnv.step`` with random actions (action mapping, physics, observations, rewards,
terminations and the masked reset, all captured), then the physics-only graph of the same scene, on the worlds those
steps left (where the env row fails, the physics row is the held scene's, kind ``physics (held scene)``). With ``ppo=K``
two more rows on the same env: rsl-rl's ``OnPolicyRunner.learn`` (the training config of ``train.py``: policy
inference, storage, GAE, 4 epochs of updates, logging) over K timed iterations after one warm-up, once with our
sync-free logger (what ``train.py`` uses) and once with rsl-rl's stock per-step bookkeeping (two host syncs per
step); ``ppo_compile=MODE`` and ``ppo_update=[sync_free,graph]`` add a row each (torch.compile'd networks; each
``ppo_update``). ``kernels=N`` (CUDA) times every kernel of the env step (physics and ours) over N eager control
steps under the random actions, on the env's diverse worlds, and sums them per family (broad and narrow phase,
constraint assembly, the solver's iterations and line search, integration, ...: :data:`KERNEL_FAMILIES`).
``variants=[...]`` repeats every row (and the profiles) once per set of scene settings over ``scene.*``, so that
levers are measured alone against the baseline on the same card in one run. ``profile=N`` splits
one training iteration at N worlds into its phases (each phase synchronised, so the sum is a little above the
free-running iteration). Rates are control steps x worlds per second of wall time, synchronised. Memory is what
the device has in use at the end of the row (cudaMemGetInfo), earlier rows freed.
"""

from __future__ import annotations

import csv
import json
import re
import sys
import time

from .config import BenchConfig, SceneConfig, parse_options
from .config.tools import scene_variant
from .runs import UsageError

USAGE = "usage: python -m balance.bench [key=value ...], e.g. worlds=[1024,4096] substeps=[3,4] env=true ppo=3"


def _device_name(device) -> str:
    import warp as wp

    d = wp.get_device(device)
    return d.name if d.is_cuda else f"cpu ({d.name})"


def _mem_gib(device) -> float:
    """GPU memory in use on the whole device [GiB] (NaN on CPU)."""
    import warp as wp

    d = wp.get_device(device)
    if not d.is_cuda:
        return float("nan")
    import torch

    free, total = torch.cuda.mem_get_info(d.ordinal)
    return (total - free) / 2**30


def _release(device) -> None:
    """Give freed Warp and torch memory back to the device, so the next row's memory is its own."""
    import gc

    import warp as wp

    gc.collect()
    d = wp.get_device(device)
    if d.is_cuda:
        import torch

        wp.synchronize_device(d)
        torch.cuda.empty_cache()


def _timeit(step, sync, steps: int, warmup: int) -> float:
    for _ in range(warmup):
        step()
    sync()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    return time.perf_counter() - t


def _held_scene(worlds: int, substeps: int, device: str, **scene_kw):
    """The full scene with every joint PD-held (the physics-only rows)."""
    import numpy as np

    from . import robot_spec as spec
    from .scene import Scene

    scene = Scene(SceneConfig(substeps=substeps, **scene_kw), num_worlds=worlds, device=device)
    scene.set_gains(np.full(23, spec.GAINS.kp_held), np.full(23, spec.GAINS.kd_held))
    return scene


def bench_physics(worlds: int, substeps: int, device: str, steps: int, warmup: int, **scene_kw) -> dict:
    import warp as wp

    scene = _held_scene(worlds, substeps, device, **scene_kw)
    scene.capture()
    dt = _timeit(scene.step, lambda: wp.synchronize_device(device), steps, warmup)
    scene.check_capacity()
    return dict(
        kind="physics", worlds=worlds, substeps=substeps, steps_per_s=steps * worlds / dt, ms_per_step=1e3 * dt / steps
    )


def _random_steps(env):
    """A function that steps ``env`` once with the benchmark's random actions (uniform in [-1, 1], 64 batches drawn
    from seed 0, taken in turn)."""
    import torch

    gen = torch.Generator(device=env.device).manual_seed(0)
    acts = torch.rand((64, env.num_envs, env.num_actions), generator=gen, device=env.device) * 2 - 1
    k = [0]

    def step():
        env.step(acts[k[0] % len(acts)])
        k[0] += 1

    return step


def bench_env(
    worlds: int,
    substeps: int,
    device: str,
    steps: int,
    warmup: int,
    mode: str = "PLS-R",
    ppo_iterations: int = 0,
    profile: bool = False,
    scene: dict | None = None,
    ppo_compile: str | None = None,
    ppo_updates: tuple = (),
) -> list[dict]:
    """Full env step with random actions, then physics-only on the same scene (one build for both rows), then
    (``ppo_iterations`` > 0) end-to-end PPO on the same env and (``profile``) the phase split of one iteration."""
    import warp as wp

    from . import make_env

    env = make_env(mode=mode, num_envs=worlds, device=device, scene={**(scene or {}), "substeps": substeps})
    step = _random_steps(env)
    sync = lambda: wp.synchronize_device(device)  # noqa: E731
    dt_env = _timeit(step, sync, steps, warmup)
    env.scene.check_capacity()
    env.scene.capture()
    dt_phys = _timeit(env.scene.step, sync, steps, warmup)
    env.scene.check_capacity()
    env.scene.graph = None  # the physics rows are done; free their graph
    rows = [
        dict(
            kind="physics",
            worlds=worlds,
            substeps=substeps,
            steps_per_s=steps * worlds / dt_phys,
            ms_per_step=1e3 * dt_phys / steps,
        ),
        dict(
            kind=f"env ({mode})",
            worlds=worlds,
            substeps=substeps,
            steps_per_s=steps * worlds / dt_env,
            ms_per_step=1e3 * dt_env / steps,
        ),
    ]
    if ppo_iterations > 0 or profile:
        env.reset_all()
        if ppo_iterations > 0:
            for sync_free in (True, False):
                rows.append(bench_ppo(env, ppo_iterations, sync_free=sync_free))
            extra = ([dict(compile_mode=ppo_compile)] if ppo_compile else []) + [dict(update=u) for u in ppo_updates]
            for kw in extra:  # a variant that fails is a row with its error, not the end of the benchmark
                try:
                    rows.append(bench_ppo(env, ppo_iterations, **kw))
                except Exception as e:
                    rows.append(_failed(_ppo_kind(True, kw.get("compile_mode"), kw.get("update")), worlds, substeps, e))
        if profile:
            rows[-1]["profile"] = profile_iteration(env)
    return rows


def _runner(env, sync_free: bool, log_dir: str, compile_mode: str | None = None, update: str | None = None):
    """rsl-rl's runner with train.py's config on ``env``; ``update``: a ``ppo_update`` (None: train.py's default)."""
    from .runner import BalanceRunner
    from .train_config import compose, rslrl_config

    cfg = compose(
        [f"mode={env.cfg.mode}", f"num_envs={env.num_envs}"]
        + ([f"ppo_update={update}"] if update else [])
        + ([f"torch_compile_mode={compile_mode}"] if compile_mode else [])
    )
    runner = BalanceRunner(env, rslrl_config(cfg, env.num_envs), log_dir=log_dir, device=str(env.device))
    runner.logger.sync_free = sync_free
    return runner


def _close(runner) -> None:
    """Close the run's TensorBoard writer before its temporary log folder goes (its thread may still write)."""
    writer = getattr(runner.logger, "writer", None)
    if writer is not None and hasattr(writer, "close"):
        writer.close()


def _sync(env):
    import torch

    if env.device.type == "cuda":
        torch.cuda.synchronize(env.device)


def bench_ppo(
    env,
    iterations: int,
    sync_free: bool = True,
    warmup: int | None = None,
    compile_mode: str | None = None,
    update: str | None = None,
) -> dict:
    """End-to-end PPO: ``runner.learn`` wall time over ``iterations`` after ``warmup`` (env steps per second;
    default 1, 2 for the CUDA-graph update, which records its graph in its second update);
    ``compile_mode``: torch.compile actor and critic (the compilation happens in the warm-up); ``update``: the
    ``ppo_update`` (rsl_rl, sync_free or graph; None: train.py's default)."""
    import contextlib
    import io
    import tempfile

    from .runner import PPO_CLASSES

    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as d, contextlib.redirect_stdout(io.StringIO()):
        runner = _runner(env, sync_free, d, compile_mode, update)
        update = {c: k for k, c in PPO_CLASSES.items()}[runner.cfg["algorithm"]["class_name"]]  # the ppo_update
        graphable = getattr(runner.alg, "graphable", None)  # GraphPPO
        if graphable is not None and not graphable():
            update = "graph_eager"  # ppo_update=graph off CUDA is the (eager) sync-free update
        if warmup is None:
            warmup = 2 if graphable is not None and graphable() else 1
        runner.learn(warmup)
        _sync(env)
        t = time.perf_counter()
        runner.learn(iterations)
        _sync(env)
        dt = time.perf_counter() - t
        n_steps = iterations * runner.cfg["num_steps_per_env"] * env.num_envs
        row = dict(
            kind=_ppo_kind(sync_free, compile_mode, update),
            worlds=env.num_envs,
            substeps=env.scene.cfg.substeps,
            steps_per_s=n_steps / dt,
            ms_per_step=1e3 * dt / (iterations * runner.cfg["num_steps_per_env"]),
            iteration_s=dt / iterations,
        )
        with open(f"{d}/metrics.csv") as f:
            m = list(csv.DictReader(f))[warmup:]
        row["collect_s"] = sum(float(r["collect_time_s"]) for r in m) / max(len(m), 1)
        row["learn_s"] = sum(float(r["learn_time_s"]) for r in m) / max(len(m), 1)
        _close(runner)
    return row


_UPDATE_LABEL = {
    "rsl_rl": " (rsl-rl update)",
    "sync_free": " (sync-free update)",
    "graph": " (CUDA-graph update)",
    "graph_eager": " (CUDA-graph update: sync-free off CUDA)",
}


def _ppo_kind(sync_free: bool, compile_mode: str | None, update: str | None) -> str:
    """Row label; ``update``: a ``ppo_update`` (None: train.py's default)."""
    return (
        "ppo"
        + ("" if sync_free else " (rsl-rl logger)")
        + (f" (torch.compile {compile_mode})" if compile_mode else "")
        + _UPDATE_LABEL.get(update, "")
    )


def profile_iteration(env, iterations: int = 2) -> dict:
    """Milliseconds per training iteration in each phase (every phase synchronised), mean over ``iterations``
    after one warm-up: policy inference (``alg.act``), env step, rollout storage (``alg.process_env_step``),
    logger bookkeeping, returns (GAE) and the PPO update."""
    import contextlib
    import io
    import tempfile

    import torch

    phases = ("inference", "env_step", "storage", "logger", "returns", "update", "log")
    tot = dict.fromkeys(phases, 0.0)
    with tempfile.TemporaryDirectory(ignore_cleanup_errors=True) as d, contextlib.redirect_stdout(io.StringIO()):
        runner = _runner(env, True, d)
        runner.logger.init_logging_writer()
        alg, lg = runner.alg, runner.logger
        obs = env.get_observations().to(runner.device)
        alg.train_mode()

        def timed(name, fn, *a):
            _sync(env)
            t = time.perf_counter()
            out = fn(*a)
            _sync(env)
            if rec[0]:
                tot[name] += time.perf_counter() - t
            return out

        rec = [False]
        for it in range(iterations + 1):
            rec[0] = it > 0
            with torch.inference_mode():
                for _ in range(runner.cfg["num_steps_per_env"]):
                    actions = timed("inference", alg.act, obs)
                    obs, rew, dones, extras = timed("env_step", env.step, actions)
                    timed("storage", alg.process_env_step, obs, rew, dones, extras)
                    timed("logger", lg.process_env_step, rew, dones, extras, None)
                timed("returns", alg.compute_returns, obs)
            loss = timed("update", alg.update)
            timed(
                "log",
                lg.log,
                it,
                0,
                iterations + 1,
                1.0,
                1.0,
                loss,
                alg.learning_rate,
                alg.get_policy().output_std,
                None,
            )
        _close(runner)
    ms = {k: 1e3 * v / iterations for k, v in tot.items()}
    ms["total"] = sum(ms.values())
    return ms


#: (prefix of the Python module that defines a Warp kernel, its family in the kernel profile); the first match wins
KERNEL_FAMILIES = (
    ("mujoco_warp._src.collision_driver", "collision: broad phase"),
    ("mujoco_warp._src.collision_", "collision: narrow phase"),
    ("mujoco_warp._src.constraint", "constraint assembly"),
    ("mujoco_warp._src.solver", "solver"),  # split by kernel name: LINE_SEARCH or not
    ("mujoco_warp._src.smooth", "kinematics and dynamics (smooth)"),
    ("mujoco_warp._src.forward", "actuation and integration (forward)"),
    ("mujoco_warp._src.derivative", "implicit integration's derivatives"),
    ("mujoco_warp._src.passive", "passive forces (gravity, springs, damping)"),
    ("mujoco_warp._src.", "MuJoCo Warp, other"),
    ("newton.", "Newton: state and control transfer"),
    ("balance.", "ours: the env's kernels, pushes, overflow flags"),
)
#: the solver's kernels whose name has this are its line search
LINE_SEARCH = "linesearch"
_HASH = re.compile(r"_[0-9a-f]{7,}$")


def module_family(module: str, key: str) -> str:
    """The family of a kernel named ``key`` defined in the Python module ``module`` (:data:`KERNEL_FAMILIES`)."""
    for prefix, family in KERNEL_FAMILIES:
        if module.startswith(prefix):
            if family == "solver":
                return "solver: line search" if LINE_SEARCH in key else "solver: iterations (gradient, Hessian)"
            return family
    return module


def kernel_families() -> dict[str, str]:
    """Every loaded Warp kernel's name (as CUDA timing reports it, and without its hash) -> its family."""
    import warp._src.context as ctx

    out = {}
    for module in list(ctx.user_modules.values()):
        for kernel in list(getattr(module, "kernels", {}).values()):
            family = module_family(getattr(kernel.func, "__module__", "") or module.name, kernel.key)
            out.setdefault(kernel.key, family)
            try:
                out.setdefault(kernel.get_mangled_name(), family)
            except RuntimeError:  # a kernel never built has no hash yet: its key alone names it
                pass
    return out


def family_of(name: str, families: dict[str, str]) -> str:
    """The family of a kernel timing row's ``name`` ("forward kernel <mangled name>"; unknown: "other")."""
    bare = name.removeprefix("forward kernel ").removeprefix("backward kernel ")
    return families.get(bare) or families.get(_HASH.sub("", bare)) or "other"


def aggregate_families(rows: list[dict], families: dict[str, str]) -> list[dict]:
    """Kernel rows (:func:`aggregate_timing`'s) summed per family: ``family``, ``kernels`` (distinct names),
    ``calls``, ``ms``, ``share``, largest first."""
    tot: dict[str, list] = {}
    for r in rows:
        t = tot.setdefault(family_of(r["name"], families), [0, 0.0, 0.0, 0.0])
        t[0] += 1
        t[1] += r["calls"]
        t[2] += r["ms"]
        t[3] += r["share"]
    out = [dict(family=f, kernels=k, calls=c, ms=ms, share=sh) for f, (k, c, ms, sh) in tot.items()]
    return sorted(out, key=lambda r: -r["ms"])


def aggregate_timing(results) -> list[dict]:
    """Warp activity timings (``wp.timing_end()`` results: ``.name``, ``.elapsed`` [ms]) -> one row per name,
    ``calls``, ``ms`` (sum) and ``share`` of the total, largest first."""
    tot: dict[str, list] = {}
    for r in results:
        t = tot.setdefault(r.name, [0, 0.0])
        t[0] += 1
        t[1] += float(r.elapsed)
    total = sum(t[1] for t in tot.values()) or 1.0
    rows = [dict(name=k, calls=c, ms=ms, share=ms / total) for k, (c, ms) in tot.items()]
    return sorted(rows, key=lambda r: -r["ms"])


def kernel_profile(
    worlds: int, substeps: int, device: str, steps: int, warmup: int, mode: str = "PLS-R", **scene_kw
) -> dict:
    """GPU time per kernel of the env step under the benchmark's random actions (eager, not captured, so every
    launch is timed by Warp's CUDA activity timing): ``{"ms_per_step": kernel ms per control step, "families":
    :func:`aggregate_families` rows, "kernels": aggregate_timing rows with ms and launches per control step, each
    with its family}``. On the env's own diverse worlds, not the held scene of the physics-only rows: there every
    world is the same, so a step's solver loop runs what one world needs (~1 iteration while the held robot stands,
    2.5 on average over 200 steps through its fall), while under random actions a world takes ~3 and the slowest of
    4096, which the loop waits for, ~7 (``results/solver_iterations/``); the solver's iteration kernels' launches
    per step show the loop count. CUDA only."""
    import warp as wp

    if not wp.get_device(device).is_cuda:
        raise ValueError(f"kernels= needs a CUDA device, got {device!r}")
    from . import make_env

    env = make_env(mode=mode, num_envs=worlds, device=device, scene={**scene_kw, "substeps": substeps}, capture=False)
    return profile_env_kernels(env, steps, warmup, lambda: wp.timing_begin(cuda_filter=wp.TIMING_KERNEL), wp.timing_end)


def profile_env_kernels(env, steps: int, warmup: int, begin, end) -> dict:
    """:func:`kernel_profile`'s measurement on a built (uncaptured) ``env``: ``warmup`` random-action steps, then
    ``begin()``, ``steps`` timed steps, ``end()`` (-> timing results with ``.name`` and ``.elapsed`` [ms])."""
    import warp as wp

    step = _random_steps(env)
    for _ in range(warmup):
        step()
    wp.synchronize_device(env.wp_device)
    begin()
    for _ in range(steps):
        step()
    rows = aggregate_timing(end())
    env.scene.check_capacity()
    for r in rows:
        r["ms"] /= steps
        r["calls"] /= steps
    fam = kernel_families()
    for r in rows:
        r["family"] = family_of(r["name"], fam)
    return dict(
        worlds=env.num_envs,
        substeps=env.scene.cfg.substeps,
        ms_per_step=sum(r["ms"] for r in rows),
        families=aggregate_families(rows, fam),
        kernels=rows,
    )


def kernel_table(prof: dict, name: str, top: int = 25) -> list[str]:
    """:func:`kernel_profile`'s result as Markdown: the ``top`` kernels (the rest in one row), then, when the
    profile has them, the kernel families."""
    fam = "family" in (prof["kernels"][0] if prof["kernels"] else {})
    lines = [
        "",
        f"GPU time per kernel, env step under random actions at {prof['worlds']} worlds "
        f"({prof['substeps']} substeps, eager) on {name}: {prof['ms_per_step']:.2f} ms of kernels per step",
        "",
        "| kernel | launches per step | ms per step | share |" + (" family |" if fam else ""),
        "|---|---|---|---|" + ("---|" if fam else ""),
    ]
    for r in prof["kernels"][:top]:
        lines.append(
            f"| {r['name']} | {r['calls']:.0f} | {r['ms']:.3f} | {100 * r['share']:.1f} % |"
            + (f" {r['family']} |" if fam else "")
        )
    rest = prof["kernels"][top:]
    if rest:
        lines.append(
            f"| ({len(rest)} others) | {sum(r['calls'] for r in rest):.0f} | "
            f"{sum(r['ms'] for r in rest):.3f} | {100 * sum(r['share'] for r in rest):.1f} % |" + (" |" if fam else "")
        )
    if prof.get("families"):
        lines += [
            "",
            f"The same per kernel family (the MuJoCo Warp, Newton or balance module that defines each kernel; "
            f"the solver's kernels named *{LINE_SEARCH}* are its line search):",
            "",
            "| family | kernels | launches per step | ms per step | share |",
            "|---|---|---|---|---|",
        ]
        lines += [
            f"| {r['family']} | {r['kernels']} | {r['calls']:.0f} | {r['ms']:.3f} | {100 * r['share']:.1f} % |"
            for r in prof["families"]
        ]
    return lines


def _failed(kind, n, sub, e) -> dict:
    import traceback

    traceback.print_exc()
    return dict(
        kind=kind,
        worlds=n,
        substeps=sub,
        steps_per_s=float("nan"),
        ms_per_step=float("nan"),
        error=f"{type(e).__name__}: {e}"[:300],
    )


def main(argv=None) -> int:
    """``python -m balance.bench``: returns the exit code (2 with one ``error: ...`` line for bad input)."""
    from . import cli

    return cli.main(argv, USAGE, BenchConfig, lambda args: run(parse_options(args, BenchConfig)))


def run(args: BenchConfig) -> list[dict]:
    """Time every row of ``args`` (printed as they finish; the table and rows written to ``md`` and ``json``);
    returns the rows. With ``variants`` the rows come once for ``scene`` alone (variant ``baseline``) and once per
    variant (its settings over ``scene``'s), each set with its own profile and kernel profile."""
    scene = dict(args.scene)
    substeps = args.substeps if args.substeps is not None else [SceneConfig.substeps]
    sets = [("baseline", {})] + [(v, scene_variant(v)) for v in args.variants]
    labelled = bool(args.variants)

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    device = args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    if args.kernels and not _has_cuda_timing(device):
        raise UsageError(f"kernels= needs a CUDA device (Warp's CUDA activity timing), got {device!r}")
    name = _device_name(device)
    rows = []
    header = [
        "| device |" + (" variant |" if labelled else "") + " kind | worlds | substeps | env steps/s | ms/step | "
        "GPU mem used [GiB] |",
        "|---|---|---|---|---|---|---|" + ("---|" if labelled else ""),
    ]
    if scene:
        header = [f"Scene settings: {' '.join(f'{k}={v}' for k, v in scene.items())}", ""] + header
    lines = list(header)
    print("\n".join(header))
    extra = []  # the profile and kernel tables, after the rows
    for label, variant in sets:
        sc = {**scene, **variant}
        for sub in substeps:
            for n in args.worlds:
                got = []
                if args.env:
                    try:
                        got = bench_env(
                            n,
                            sub,
                            device,
                            args.steps,
                            args.warmup,
                            mode=args.mode,
                            ppo_iterations=args.ppo,
                            profile=args.profile == n,
                            scene=sc,
                            ppo_compile=args.ppo_compile,
                            ppo_updates=tuple(args.ppo_update),
                        )
                    except Exception as e:  # report and go on: one row failing (e.g. memory) is a result too
                        got = [_failed(f"env ({args.mode})", n, sub, e)]
                if not args.env or "error" in got[0]:
                    # with env=true the physics row comes from the env's worlds after its random steps; where the env
                    # failed, from the held scene, a different load (every world the same, standing): labelled so
                    kind = "physics (held scene)" if args.env else "physics"
                    try:
                        got.insert(0, dict(bench_physics(n, sub, device, args.steps, args.warmup, **sc), kind=kind))
                    except Exception as e:
                        got.insert(0, _failed(kind, n, sub, e))
                mem = _mem_gib(device)
                for row in got:
                    row["device"] = name
                    row["mem_gib"] = mem
                    row["scene"] = sc
                    if labelled:
                        row["variant"] = label
                    rows.append(row)
                    line = (
                        f"| {name} |"
                        + (f" {label} |" if labelled else "")
                        + f" {row['kind']} | {n} | {sub} | {row['steps_per_s']:,.0f} | "
                        f"{row['ms_per_step']:.2f} | {row['mem_gib']:.2f} |"
                        + (f" {row['error']}" if "error" in row else "")
                    )
                    lines.append(line)
                    print(line, flush=True)
                    if "profile" in row:
                        table = _profile_table(row, name, label if labelled else None)
                        extra += table
                        print("\n".join(table), flush=True)
                del got
                _release(device)
        if args.kernels:
            tag = {"variant": label} if labelled else {}
            try:
                kp = kernel_profile(args.worlds[0], substeps[0], device, args.kernels, args.warmup, args.mode, **sc)
                rows.append(dict(kind="kernel profile", device=name, scene=sc, **kp, **tag))
                table = kernel_table(kp, name + (f", {label}" if labelled else ""))
            except Exception as e:  # like a row: the error is the result, the other variants still run
                rows.append(
                    dict(_failed("kernel profile", args.worlds[0], substeps[0], e), device=name, scene=sc, **tag)
                )
                table = ["", f"Kernel profile{f' ({label})' if labelled else ''}: {rows[-1]['error']}"]
            extra += table
            print("\n".join(table), flush=True)
            _release(device)
        # after every set: what finished is on disk if a later set never ends
        _write(args, lines + extra + (variant_tables(rows) if labelled else []), rows)
    return rows


def variant_tables(rows: list[dict]) -> list[str]:
    """With ``variants``: each variant's rows against the baseline's of the same kind, worlds and substeps
    (steps/s and the change in %), then, where kernel profiles ran, each variant's kernel time per family."""
    order = list(dict.fromkeys(r["variant"] for r in rows))
    timed = [r for r in rows if r["kind"] != "kernel profile"]
    keys = list(dict.fromkeys((r["kind"], r["worlds"], r["substeps"]) for r in timed))
    cell = {(r["variant"], r["kind"], r["worlds"], r["substeps"]): r for r in timed}

    def speed(v, key):
        r, b = cell.get((v, *key)), cell.get(("baseline", *key))
        if r is None:
            return "–"
        if "error" in r:
            return "error"
        if v == "baseline" or b is None or "error" in b:
            return f"{r['steps_per_s']:,.0f}"
        return f"{r['steps_per_s']:,.0f} ({100 * (r['steps_per_s'] / b['steps_per_s'] - 1):+.1f} %)"

    out = [
        "",
        "Each variant against the baseline (env steps/s; the change against the baseline's row of the same kind, "
        "worlds and substeps):",
        "",
        "| kind | worlds | substeps | " + " | ".join(order) + " |",
        "|---|---|---|" + "---|" * len(order),
        *(f"| {k} | {n} | {sub} | " + " | ".join(speed(v, (k, n, sub)) for v in order) + " |" for k, n, sub in keys),
    ]
    prof = {r["variant"]: r for r in rows if r["kind"] == "kernel profile" and "families" in r}
    if prof:
        cols = [v for v in order if v in prof]
        ms = {v: {f["family"]: f["ms"] for f in prof[v]["families"]} for v in cols}
        fams = sorted({f for v in cols for f in ms[v]}, key=lambda f: -max(ms[v].get(f, 0.0) for v in cols))
        out += [
            "",
            f"Kernel time per family, env step under random actions at {prof[cols[0]]['worlds']} worlds, eager "
            "[ms per control step]:",
            "",
            "| family | " + " | ".join(cols) + " |",
            "|---|" + "---|" * len(cols),
            *(f"| {f} | " + " | ".join(f"{ms[v].get(f, 0.0):.3f}" for v in cols) + " |" for f in fams),
            "| total | " + " | ".join(f"{prof[v]['ms_per_step']:.2f}" for v in cols) + " |",
        ]
    return out


def _has_cuda_timing(device) -> bool:
    import warp as wp

    return wp.get_device(device).is_cuda


def _write(args: BenchConfig, lines: list[str], rows: list[dict]) -> None:
    if args.md:
        with open(args.md, "w") as f:
            f.write("\n".join(lines) + "\n")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


def _profile_table(row: dict, name: str, label: str | None) -> list[str]:
    p = row["profile"]
    return [
        "",
        f"One PPO iteration at {row['worlds']} worlds ({row['substeps']} substeps) on {name}"
        + (f", {label}" if label else "")
        + ", each phase synchronised [ms]:",
        "",
        "| phase | ms per iteration | share |",
        "|---|---|---|",
        *(f"| {k} | {v:.1f} | {100 * v / p['total']:.0f} % |" for k, v in p.items() if k != "total"),
        f"| total | {p['total']:.1f} | 100 % |",
    ]


if __name__ == "__main__":
    sys.exit(main())
