"""Physics-default study behind ``results/physics_choice.md``: stability vs substeps and armature.

    python -m balance.physics_study [device=cpu] [worlds=2] [steps=120] [substeps=[2,4,8]] [armature=[0,0.01]]

For each scene (the robot alone on flat ground, and the full task with the robot welded on the board) and each
substep count x armature, all joints PD-held at the stiff held gains, it steps ``steps`` control steps (captured
graph) and prints the torso height range and the deepest MuJoCo contact penetration. The options are
``key=value``, the fields of :class:`PhysicsStudyConfig` (``--help`` lists them).
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import List

from .config import ConfigError, Int, SceneConfig, Settings, parse_options, render, setting

USAGE = "usage: python -m balance.physics_study [key=value ...], e.g. substeps=[3,4] armature=[0.01]"


@dataclass
class PhysicsStudyConfig(Settings):
    """``python -m balance.physics_study`` options."""

    device: str = setting("cpu", "warp device")
    worlds: int = setting(2, "worlds per scene", Int(1))
    steps: int = setting(120, "control steps per row", Int(1))
    substeps: List[int] = setting([2, 4, 8], "substep counts, one row each (per scene and armature)")
    armature: List[float] = setting(
        [0.0, 0.005, 0.01, 0.02], "armatures [kg m^2], one row each (per scene and substep count)"
    )

    def rules(self) -> None:
        for name, lo, values in (("substeps", 1, self.substeps), ("armature", 0, self.armature)):
            if not values or min(values) < lo:
                raise ConfigError(
                    f"{name}={render(values)} is not allowed; it must be a non-empty list of "
                    f"{'integers >= 1' if lo else 'numbers >= 0'}"
                )


def main(argv=None) -> int:
    """``python -m balance.physics_study``: returns the exit code (2 with one ``error: ...`` line for bad input)."""
    from . import cli

    return cli.main(argv, USAGE, PhysicsStudyConfig, lambda args: run(parse_options(args, PhysicsStudyConfig)))


def run(args: PhysicsStudyConfig) -> None:
    """Print the table: one row per scene, substep count and armature."""
    import numpy as np
    import warp as wp

    from . import robot_spec as spec
    from .scene import Scene

    wp.config.log_level = wp.LOG_WARNING
    print(
        "| scene | substeps | armature [kg m^2] | torso z min / max [m] | torso z end [m] | deepest penetration [mm] |"
    )
    print("|---|---|---|---|---|---|")
    for contents in ("robot", "all"):
        for sub in args.substeps:
            for arm in args.armature:
                sc = Scene(
                    SceneConfig(contents=contents, substeps=sub, armature=arm),
                    num_worlds=args.worlds,
                    device=args.device,
                )
                sc.set_gains(np.full(23, spec.GAINS.kp_held), np.full(23, spec.GAINS.kd_held))
                torso = sc.layout.body["torso_link"]
                sc.capture()
                zs, depth = [], 0.0
                for _ in range(args.steps):
                    sc.step()
                    zs.append(sc.body_q()[0, torso, 2])
                    depth = max(depth, sc.contact_depth())
                zs = np.array(zs)
                print(
                    f"| {contents} | {sub} | {arm} | {np.nanmin(zs):.4f} / {np.nanmax(zs):.4f} | {zs[-1]:.4f} | "
                    f"{depth * 1000:.2f} |",
                    flush=True,
                )


if __name__ == "__main__":
    sys.exit(main())
