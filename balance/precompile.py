"""Build the CUDA kernels on a host without a GPU, for a GPU node that should not spend its first minutes compiling
them (an offline node, a short job): ``python -m balance.precompile out=DIR`` (or ``bash
scripts/build_cuda_kernels.sh DIR``) fills DIR, a Warp kernel cache, and on the GPU node ``WARP_CACHE_PATH=DIR
python train.py ...`` loads the kernels instead of compiling them (~230 s on a fresh machine).

How: a short CPU pass through what ``train.py`` and ``play.py`` launch (a two-iteration training run, a seed
batch, the evaluation with both disturbance protocols, a deployable env with its sensors) defines every Warp kernel
and every overload of a generic kernel; then each Warp module holding them is compiled ahead of time
(``warp.compile_aot_module``) for each CUDA architecture of ``arch`` (90: H100, H200), as PTX and as CUBIN (Warp
loads one or the other depending on the node's driver), into ``DIR/<warp version>/``, where Warp looks on the node.

A module's folder is named by a hash of its code and options, which the node computes again: the artifacts are
found only where the node runs this checkout with the same pinned packages (``pyproject.toml``). Kernels the node
builds on CUDA paths that the CPU pass does not take, or for other sizes, are compiled there as usual: the cache
can only save time, never change a result. Only modules that the CPU pass loaded are built; ``only=`` limits them
to names that start with a prefix.
"""

from __future__ import annotations

import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

from .config import PrecompileConfig, UsageError, parse_options

USAGE = "usage: python -m balance.precompile out=DIR [arch=[90]] [only=PREFIX]"


def define_kernels(work: Path) -> None:
    """Run, on the CPU, the code paths whose kernels a GPU node runs (their generic overloads included)."""
    import torch

    from . import make_env, player, training
    from .config import EvalConfig

    tiny = ["mode=PLS-RP", "num_envs=4", "num_steps_per_env=8", "max_iterations=2", "device=cpu"]
    with contextlib.redirect_stdout(io.StringIO()):  # the runs' and the evaluation's console lines
        run = training.main(tiny + ["seed=1", f"run_dir={work / 'run'}"])
        training.main(tiny + ["seeds=[1,2]", f"run_dir={work / 'batch'}"])
        # every disturbance protocol (ours, the reference's at both push lengths) in one evaluation
        evaluation = EvalConfig(episodes=2, tolerance_episodes=2, num_envs=2, device="cpu", out_dir=str(work / "eval"))
        player.run(Path(run) / "model_1.pt", evaluation)
    env = make_env(
        mode="PLS-R", num_envs=2, device="cpu", obs="deployable", sensor_noise=True, obs_latency=1, roller_sensor=True
    )
    for _ in range(3):
        env.step(torch.zeros(2, env.num_actions))


def modules(only: str | None = None) -> list:
    """The Warp modules that the CPU pass loaded (launched a kernel of), by name: what a node runs. Modules that are
    imported but never launched here (the viewer, cloth and soft-body contacts, ...) are left out; some take many
    minutes to build."""
    from warp._src import context

    out = []
    for m in sorted(context.user_modules.values(), key=lambda m: m.name):
        if only and not m.name.startswith(only):
            continue
        if m.execs and any(not k.is_generic or k.overloads for k in m.kernels.values()):
            out.append(m)
    return out


def build(args: PrecompileConfig) -> list[Path]:
    """Define the kernels, compile the modules for ``args.arch`` into ``args.out``; returns the artifacts."""
    import warp as wp

    wp.config.quiet = True
    wp.init()
    out = Path(args.out).expanduser().resolve() / wp.config.version
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="precompile_") as work:
        define_kernels(Path(work))
    mods = modules(args.only)
    if not mods:
        raise UsageError(f"no Warp module to compile{f' whose name starts with {args.only!r}' if args.only else ''}")
    print(f"{len(mods)} modules defined in {time.time() - t0:.0f} s; compiling for sm_{args.arch} into {out}")
    artifacts = []
    t0 = time.time()
    for i, m in enumerate(mods, 1):
        folder = out / m.get_module_identifier()
        for use_ptx in (True, False):
            artifacts += wp.compile_aot_module(m, arch=args.arch, module_dir=folder, use_ptx=use_ptx)
        print(f"  [{i}/{len(mods)}] {m.name} ({time.time() - t0:.0f} s)", flush=True)
    print(f"done: {len(artifacts)} artifacts of {len(mods)} modules in {out} ({time.time() - t0:.0f} s)")
    return artifacts


def main(argv=None) -> int:
    """``python -m balance.precompile``: returns the exit code (2 with one ``error: ...`` line for bad input)."""
    from . import cli

    return cli.main(argv, USAGE, PrecompileConfig, lambda args: build(parse_options(args, PrecompileConfig)))


if __name__ == "__main__":
    sys.exit(main())
