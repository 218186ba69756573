"""Compile the CUDA (sm_90: H100, H200) build of every Warp kernel here, on a CPU-only machine, so that a fresh GPU
machine can skip the ~230 s of kernel compilation before its first training iteration (DEVELOPERS.md).

    python results/gpu_precompile.py [--parts 2] [--only PREFIX] [--out .gpuwheels/wc]

1. a tiny CPU sweep (2 seeds of PLS-R, 2 iterations, a 16-episode evaluation) defines every generic kernel overload
   the GPU sweep and train.py launch (run once first to fill the CPU cache, then again in each part);
2. every Warp module with kernels is compiled ahead of time for sm_90, both as CUBIN and as PTX (Warp picks PTX when
   the driver is at least as new as its CUDA toolkit, CUBIN otherwise), into a private kernel cache, in ``--parts``
   processes side by side;
3. the CUDA artifacts and their .meta files are packed as ``<out>/wc.tgz.NN-of-MM`` (6 MiB pieces), the layout
   ``results/gpu_cache.sh restore`` unpacks into /tmp/wc and ``results/gpu_pieces.sh`` carries beside the wheels.

A module's cache directory is named by a hash of its code and options; the CUDA build's hash differs from the CPU
build's (presumably its block-size option) and should be the one a GPU machine computes for the same code, so the
artifacts can be found there only if this checkout's code and the pinned packages are exactly the GPU machine's. Measured 2026-12-16 on the
2-core CPU machine (an earlier draft of this script, without ``SKIP``): one part built its 105 modules in 802 s; the
other stalled for over 30 min on ``soft_face_contacts`` (Newton cloth contacts, unused here), hence ``SKIP``;
the 202 modules built pack to 18.4 MiB (both formats, four 6 MiB pieces).
Status: the GPU side (that a fresh machine finds these artifacts) has not been checked yet.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


SKIP = ("newton._src.viewer", "soft_")  # viewer and cloth-contact modules: never launched here, and slow to build


def part_main(part: int, nparts: int, only: str | None, work: str) -> None:
    """One process: load the modules by a tiny CPU sweep, then compile its share of them for sm_90."""
    import warp as wp  # its kernel cache: WARP_CACHE_PATH=<cache> (Warp adds its version below it)

    sys.path.insert(0, str(ROOT))
    from balance import sweep

    t = time.time()
    rc = sweep.main(
        [
            "modes=[PLS-R]",
            "seeds=[1,2]",
            "num_envs=16",
            "max_iterations=2",
            "num_steps_per_env=8",
            "mini_batch_size=64",
            "eval.episodes=16",
            "eval.tolerance_episodes=16",
            "eval.num_envs=16",
            f"out={work}/out{part}",
            f"runs={work}/runs{part}",
            "device=cpu",
        ]
    )
    if rc not in (0, None):
        raise SystemExit(f"error: the CPU sweep that defines the kernels failed (exit {rc})")
    if part < 0:
        print(f"CPU sweep {time.time() - t:.0f} s (the CPU kernels are in the cache now)", flush=True)
        return
    from warp._src import context as ctx

    mods = sorted(
        (
            m
            for m in ctx.user_modules.values()
            if m.kernels and not m.name.startswith(SKIP) and (not only or m.name.startswith(only))
        ),
        key=lambda m: m.name,
    )[part::nparts]
    print(f"part {part}: CPU sweep {time.time() - t:.0f} s; compiling {len(mods)} modules for sm_90", flush=True)
    t = time.time()
    done = skipped = 0
    for m in mods:
        if not any((not k.is_generic) or k.overloads for k in m.kernels.values()):
            skipped += 1  # only generic kernels that nothing launched: nothing to build
            continue
        for ptx in (False, True):
            wp.compile_aot_module(m, arch=90, use_ptx=ptx)
        done += 1
    print(
        f"part {part}: {done} modules compiled, {skipped} without launched kernels, {time.time() - t:.0f} s", flush=True
    )


def pack(cache: str, out: Path) -> list[Path]:
    """The sm_90 artifacts and .meta files of ``cache`` (Warp's version folder below it), packed by
    ``results/gpu_cache.sh save`` (the pieces its ``restore`` unpacks into /tmp/wc) and moved to ``out``."""
    stage = Path(tempfile.mkdtemp(prefix="gpu_precompile_pack_"))
    for p in Path(cache).rglob("*"):
        if p.is_file() and p.name.endswith((".sm90.ptx", ".sm90.cubin", ".meta")):
            q = stage / "wc" / p.relative_to(cache)
            q.parent.mkdir(parents=True, exist_ok=True)
            os.link(p, q)
    env = dict(os.environ, WC_ROOT=str(stage), OUT=str(stage))
    subprocess.run(
        ["bash", str(ROOT / "results" / "gpu_cache.sh"), "save"], env=env, check=True, stdout=subprocess.DEVNULL
    )
    out.mkdir(parents=True, exist_ok=True)
    for old in out.glob("wc.tgz.*"):
        old.unlink()
    pieces = [Path(shutil.move(str(p), str(out / p.name))) for p in sorted((stage / "wcache").glob("wc.tgz.*"))]
    shutil.rmtree(stage)
    return pieces


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--parts", type=int, default=2, help="processes compiling side by side (default 2)")
    ap.add_argument("--only", default=None, help="compile only modules whose name starts with this (a quick check)")
    ap.add_argument("--out", default=str(ROOT / ".gpuwheels" / "wc"), help="where the pieces go")
    ap.add_argument("--part", type=int, default=None, help=argparse.SUPPRESS)
    ap.add_argument("--work", default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.parts < 1:
        raise SystemExit(f"error: --parts={a.parts} is not allowed; it must be >= 1")
    if a.part is not None:
        part_main(a.part, a.parts, a.only, a.work)
        return
    work = tempfile.mkdtemp(prefix="gpu_precompile_")
    cache = os.path.join(work, "wc")
    env = dict(os.environ, WARP_CACHE_PATH=cache, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    cmd = [sys.executable, __file__, f"--parts={a.parts}", f"--work={work}"]
    if a.only:
        cmd.append(f"--only={a.only}")
    # One CPU sweep first, so that the parts find its CPU kernels in the cache instead of all compiling them at once.
    if subprocess.call(cmd + ["--part=-1"], env=env):
        raise SystemExit("error: the CPU sweep process failed; see its output above")
    procs = [subprocess.Popen(cmd + [f"--part={k}"], env=env) for k in range(a.parts)]
    rcs = [p.wait() for p in procs]
    if any(rcs):
        raise SystemExit(f"error: a compile process failed (exit codes {rcs}); see its output above")
    pieces = pack(cache, Path(a.out))
    print(
        f"{len(pieces)} pieces in {a.out}: {', '.join(p.name for p in pieces)} "
        f"({sum(p.stat().st_size for p in pieces) / 2**20:.1f} MiB); kernel cache kept in {cache}"
    )


if __name__ == "__main__":
    main()
