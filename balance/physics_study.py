"""Physics-default study behind ``results/physics_choice.md``: stability vs substeps and armature.

    python -m balance.physics_study [--device cpu] [--worlds 2] [--steps 120]

For each scene (the robot alone on flat ground, and the full task with the robot welded on the board) and each
substep count x armature, all joints PD-held at the stiff held gains, it steps ``--steps`` control steps (captured
graph) and prints the torso height range and the deepest MuJoCo contact penetration.
"""

from __future__ import annotations

import argparse
import sys


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--worlds", type=int, default=2)
    ap.add_argument("--steps", type=int, default=120)
    ap.add_argument("--substeps", type=int, nargs="+", default=[2, 4, 8])
    ap.add_argument("--armature", type=float, nargs="+", default=[0.0, 0.005, 0.01, 0.02])
    args = ap.parse_args(argv)

    import numpy as np
    import warp as wp

    from . import robot_spec as spec
    from .scene import Scene, SceneConfig

    wp.config.log_level = wp.LOG_WARNING
    print("| scene | substeps | armature [kg m^2] | torso z min / max [m] | torso z end [m] | deepest penetration [mm] |")
    print("|---|---|---|---|---|---|")
    for contents in ("robot", "all"):
        for sub in args.substeps:
            for arm in args.armature:
                sc = Scene(SceneConfig(contents=contents, substeps=sub, armature=arm), num_worlds=args.worlds,
                           device=args.device)
                sc.set_gains(np.full(23, spec.GAINS.kp_held), np.full(23, spec.GAINS.kd_held))
                torso = sc.layout.body["torso_link"]
                sc.capture()
                zs, depth = [], 0.0
                for _ in range(args.steps):
                    sc.step()
                    zs.append(sc.body_q()[0, torso, 2])
                    depth = max(depth, sc.contact_depth())
                zs = np.array(zs)
                print(f"| {contents} | {sub} | {arm} | {np.nanmin(zs):.4f} / {np.nanmax(zs):.4f} | {zs[-1]:.4f} | "
                      f"{depth * 1000:.2f} |", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
