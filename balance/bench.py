"""Throughput benchmark: physics-only and full env steps per second, step captured in one graph.

    python -m balance.bench --worlds 1024 4096 16384 --substeps 2 4 [--env] [--device cuda:0] [--json out.json]

Physics-only: one control step = ``substeps`` SolverMuJoCo steps of the full scene (robot + board + roller),
captured in a CUDA graph (a Warp CPU graph on CPU) and replayed. With ``--env`` the rows come from one env build per setting:
``BalanceEnv.step`` with random actions (action mapping, physics, observations, rewards, terminations and the
masked reset, all captured), then the physics-only graph of the same scene. Rates are control steps x worlds per second of wall time, synchronised.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


def _device_name(device) -> str:
    import warp as wp

    d = wp.get_device(device)
    return d.name if d.is_cuda else f"cpu ({d.name})"


def _mem_gib(device) -> float:
    import warp as wp

    d = wp.get_device(device)
    if not d.is_cuda:
        return float("nan")
    try:
        import torch

        return torch.cuda.max_memory_allocated(d.ordinal) / 2**30 + _warp_mem(d)
    except Exception:  # pragma: no cover
        return _warp_mem(d)


def _warp_mem(d) -> float:
    import warp as wp

    try:
        return wp.get_mempool_used_mem_high(d) / 2**30
    except Exception:  # pragma: no cover
        return float("nan")


def _timeit(step, sync, steps: int, warmup: int) -> float:
    for _ in range(warmup):
        step()
    sync()
    t = time.perf_counter()
    for _ in range(steps):
        step()
    sync()
    return time.perf_counter() - t


def bench_physics(worlds: int, substeps: int, device: str, steps: int, warmup: int, **scene_kw) -> dict:
    import warp as wp

    from .scene import Scene, SceneConfig
    from . import robot_spec as spec
    import numpy as np

    scene = Scene(SceneConfig(substeps=substeps, **scene_kw), num_worlds=worlds, device=device)
    scene.set_gains(np.full(23, spec.GAINS.kp_held), np.full(23, spec.GAINS.kd_held))
    scene.capture()
    dt = _timeit(scene.step, lambda: wp.synchronize_device(device), steps, warmup)
    scene.check_capacity()
    return dict(kind="physics", worlds=worlds, substeps=substeps, steps_per_s=steps * worlds / dt,
                ms_per_step=1e3 * dt / steps)


def bench_env(worlds: int, substeps: int, device: str, steps: int, warmup: int, mode: str = "PLS-R") -> list[dict]:
    """Full env step with random actions, then physics-only on the same scene (one build for both rows)."""
    import torch
    import warp as wp

    from . import make_env

    env = make_env(mode=mode, num_envs=worlds, device=device, scene={"substeps": substeps})
    gen = torch.Generator(device=env.device).manual_seed(0)
    acts = torch.rand((64, worlds, env.num_actions), generator=gen, device=env.device) * 2 - 1
    k = [0]

    def step():
        env.step(acts[k[0] % len(acts)])
        k[0] += 1

    sync = lambda: wp.synchronize_device(device)  # noqa: E731
    dt_env = _timeit(step, sync, steps, warmup)
    env.scene.check_capacity()
    env.scene.capture()
    dt_phys = _timeit(env.scene.step, sync, steps, warmup)
    env.scene.check_capacity()
    return [dict(kind="physics", worlds=worlds, substeps=substeps, steps_per_s=steps * worlds / dt_phys,
                 ms_per_step=1e3 * dt_phys / steps),
            dict(kind=f"env ({mode})", worlds=worlds, substeps=substeps, steps_per_s=steps * worlds / dt_env,
                 ms_per_step=1e3 * dt_env / steps)]


def _failed(kind, n, sub, e) -> dict:
    import traceback

    traceback.print_exc()
    return dict(kind=kind, worlds=n, substeps=sub, steps_per_s=float("nan"), ms_per_step=float("nan"),
                error=f"{type(e).__name__}: {e}"[:300])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, nargs="+", default=[1024, 4096, 16384])
    ap.add_argument("--substeps", type=int, nargs="+", default=[4])
    ap.add_argument("--device", default=None, help="warp device (default: cuda:0 if present, else cpu)")
    ap.add_argument("--steps", type=int, default=200, help="timed control steps per row")
    ap.add_argument("--warmup", type=int, default=20)
    ap.add_argument("--env", action="store_true", help="also time the full env step (random actions)")
    ap.add_argument("--mode", default="PLS-R")
    ap.add_argument("--json", default=None, help="write the rows to this JSON file")
    ap.add_argument("--md", default=None, help="write the table to this Markdown file")
    args = ap.parse_args(argv)

    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    device = args.device or ("cuda:0" if wp.is_cuda_available() else "cpu")
    name = _device_name(device)
    rows = []
    header = ["| device | kind | worlds | substeps | control steps/s | ms/step | peak GPU mem [GiB] |",
              "|---|---|---|---|---|---|---|"]
    lines = list(header)
    print("\n".join(header))
    for sub in args.substeps:
        for n in args.worlds:
            got = []
            if args.env:
                try:
                    got = bench_env(n, sub, device, args.steps, args.warmup, mode=args.mode)
                except Exception as e:  # report and go on: one row failing (e.g. memory) is a result too
                    got = [_failed(f"env ({args.mode})", n, sub, e)]
            if not args.env or "error" in got[0]:
                try:
                    got.insert(0, bench_physics(n, sub, device, args.steps, args.warmup))
                except Exception as e:
                    got.insert(0, _failed("physics", n, sub, e))
            for row in got:
                row["device"] = name
                row["mem_gib"] = _mem_gib(device)
                rows.append(row)
                line = (f"| {name} | {row['kind']} | {n} | {sub} | {row['steps_per_s']:,.0f} | "
                        f"{row['ms_per_step']:.2f} | {row['mem_gib']:.2f} |" + (f" {row['error']}" if "error" in row else ""))
                lines.append(line)
                print(line, flush=True)
    if args.md:
        with open(args.md, "w") as f:
            f.write("\n".join(lines) + "\n")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
