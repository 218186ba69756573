"""Writes the scene's USD assets from :mod:`balance.robot_spec` with usd-core's UsdPhysics schemas.

``python -m balance.assets`` regenerates ``assets/usd/{robinion2,board,roller}.usda``. The files are committed;
``tests/test_assets.py`` regenerates them in memory and fails on any difference, so the spec and the assets
cannot drift apart.

Layout of ``robinion2.usda``: one ``Xform`` ``/Robinion2`` carrying ``PhysicsArticulationRootAPI``; every link a
direct child ``Xform`` with ``PhysicsRigidBodyAPI`` and ``PhysicsMassAPI`` (mass, centre of mass, principal
inertia and axes), placed at its zero-pose transform relative to the torso; collision primitives (``Cube`` and
``Capsule`` with ``PhysicsCollisionAPI``) under each link; joints under ``/Robinion2/joints``: ``PhysicsRevoluteJoint``
with limits [deg] and an angular ``PhysicsDriveAPI`` (stiffness and damping per degree, as UsdPhysics defines
them, ``maxForce`` = effort limit), and ``PhysicsFixedJoint`` for the grippers. A joint's axis token is the
unsigned axis; a negative axis is expressed by a 180-degree turn of the joint frame.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from . import robot_spec as spec

ASSET_DIR = Path(__file__).resolve().parent.parent / "assets" / "usd"
FILES = ("robinion2.usda", "board.usda", "roller.usda")
DEG = 180.0 / math.pi


def _pxr():
    try:
        from pxr import Gf, Sdf, Usd, UsdGeom, UsdPhysics
    except ImportError as e:  # pragma: no cover - install problem
        raise SystemExit(
            f"usd-core is required to write the assets ({e}); pip install 'usd-core>=25.5,<26.9'"
        ) from None
    return Gf, Sdf, Usd, UsdGeom, UsdPhysics


def _quat_wxyz(q_xyzw) -> tuple[float, float, float, float]:
    x, y, z, w = (float(v) for v in q_xyzw)
    return (w, x, y, z)


def _quat_mul(a, b):
    """Hamilton product of (x, y, z, w) quaternions."""
    ax, ay, az, aw = a
    bx, by, bz, bw = b
    return np.array(
        [
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
            aw * bw - ax * bx - ay * by - az * bz,
        ]
    )


def _quat_from_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix -> unit quaternion (x, y, z, w) with w >= 0."""
    m = r
    t = np.trace(m)
    if t > 0:
        s = math.sqrt(t + 1.0) * 2
        q = np.array([(m[2, 1] - m[1, 2]) / s, (m[0, 2] - m[2, 0]) / s, (m[1, 0] - m[0, 1]) / s, 0.25 * s])
    else:
        i = int(np.argmax(np.diag(m)))
        j, k = (i + 1) % 3, (i + 2) % 3
        s = math.sqrt(1.0 + m[i, i] - m[j, j] - m[k, k]) * 2
        q = np.zeros(4)
        q[i] = 0.25 * s
        q[j] = (m[j, i] + m[i, j]) / s
        q[k] = (m[k, i] + m[i, k]) / s
        q[3] = (m[k, j] - m[j, k]) / s
    q /= np.linalg.norm(q)
    return q if q[3] >= 0 else -q


def principal_inertia(inertia: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Diagonal inertia and the rotation (x, y, z, w) of the principal axes of a symmetric inertia tensor."""
    vals, vecs = np.linalg.eigh(inertia)
    if abs(inertia[0, 1]) + abs(inertia[0, 2]) + abs(inertia[1, 2]) == 0.0:
        return np.diag(inertia).copy(), np.array([0.0, 0.0, 0.0, 1.0])
    if np.linalg.det(vecs) < 0:
        vecs[:, 2] *= -1
    return vals, _quat_from_matrix(vecs)


def _axis_token(axis) -> tuple[str, np.ndarray]:
    """UsdPhysics axis token and the joint-frame rotation (x, y, z, w) that realises a signed unit axis."""
    a = np.asarray(axis, dtype=float)
    i = int(np.argmax(np.abs(a)))
    token = "XYZ"[i]
    if a[i] > 0:
        return token, np.array([0.0, 0.0, 0.0, 1.0])
    # turn the frame 180 deg about an axis perpendicular to the joint axis: the axis flips sign
    perp = np.zeros(3)
    perp[(i + 1) % 3] = 1.0
    return token, np.array([*perp, 0.0])


def _set_xform(UsdGeom, Gf, prim, pos, quat_xyzw=None, scale=None):
    xf = UsdGeom.Xformable(prim)
    xf.AddTranslateOp().Set(Gf.Vec3d(*[float(v) for v in pos]))
    if quat_xyzw is not None:
        xf.AddOrientOp().Set(Gf.Quatf(*_quat_wxyz(quat_xyzw)))
    if scale is not None:
        xf.AddScaleOp().Set(Gf.Vec3f(*[float(v) for v in scale]))


def _mass(UsdPhysics, Gf, prim, mass, com, inertia_matrix):
    api = UsdPhysics.MassAPI.Apply(prim)
    diag, axes = principal_inertia(np.asarray(inertia_matrix, dtype=float))
    api.CreateMassAttr(float(mass))
    api.CreateCenterOfMassAttr(Gf.Vec3f(*[float(v) for v in com]))
    api.CreateDiagonalInertiaAttr(Gf.Vec3f(*[float(v) for v in diag]))
    api.CreatePrincipalAxesAttr(Gf.Quatf(*_quat_wxyz(axes)))


def _shape(UsdGeom, UsdPhysics, Gf, stage, path, shape: spec.Shape):
    if shape.kind == "box":
        geom = UsdGeom.Cube.Define(stage, path)
        geom.CreateSizeAttr(1.0)
        _set_xform(UsdGeom, Gf, geom.GetPrim(), shape.pos, scale=shape.size)
    elif shape.kind == "capsule":
        geom = UsdGeom.Capsule.Define(stage, path)
        geom.CreateRadiusAttr(float(shape.size[0]))
        geom.CreateHeightAttr(float(shape.size[1]))
        geom.CreateAxisAttr(shape.axis)
        _set_xform(UsdGeom, Gf, geom.GetPrim(), shape.pos)
    else:  # pragma: no cover - spec error
        raise ValueError(f"unknown shape kind {shape.kind!r}; allowed: box, capsule")
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
    return geom


def _new_stage(Usd, UsdGeom, Sdf, root: str, doc: str):
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 1.0)
    stage.SetMetadata("kilogramsPerUnit", 1.0)
    stage.GetRootLayer().documentation = doc
    prim = UsdGeom.Xform.Define(stage, root).GetPrim()
    stage.SetDefaultPrim(prim)
    return stage, prim


def robot_stage():
    Gf, Sdf, Usd, UsdGeom, UsdPhysics = _pxr()
    stage, root = _new_stage(
        Usd,
        UsdGeom,
        Sdf,
        "/Robinion2",
        "Robinion2 humanoid, 23 revolute DoF. Generated by balance/assets.py from "
        "balance/robot_spec.py; do not edit by hand.",
    )
    UsdPhysics.ArticulationRootAPI.Apply(root)
    frames = spec.forward_kinematics()
    for lk in spec.LINKS:
        r, p = frames[lk.name]
        prim = UsdGeom.Xform.Define(stage, f"/Robinion2/{lk.name}").GetPrim()
        _set_xform(UsdGeom, Gf, prim, p, _quat_from_matrix(r))
        UsdPhysics.RigidBodyAPI.Apply(prim)
        _mass(UsdPhysics, Gf, prim, lk.mass, lk.com, lk.inertia_matrix())
        for k, shape in enumerate(lk.shapes):
            _shape(UsdGeom, UsdPhysics, Gf, stage, f"/Robinion2/{lk.name}/collision_{k}", shape)
    UsdGeom.Scope.Define(stage, "/Robinion2/joints")
    for j in spec.JOINTS:
        path = f"/Robinion2/joints/{j.name}"
        q_origin = spec.quat_from_rpy(*j.rpy)
        if j.fixed:
            jt = UsdPhysics.FixedJoint.Define(stage, path)
            q_frame = np.array([0.0, 0.0, 0.0, 1.0])
        else:
            jt = UsdPhysics.RevoluteJoint.Define(stage, path)
            token, q_frame = _axis_token(j.axis)
            jt.CreateAxisAttr(token)
            jt.CreateLowerLimitAttr(float(j.lower * DEG))
            jt.CreateUpperLimitAttr(float(j.upper * DEG))
            drive = UsdPhysics.DriveAPI.Apply(jt.GetPrim(), "angular")
            drive.CreateTypeAttr("force")
            drive.CreateStiffnessAttr(float(spec.GAINS.kp_controlled / DEG))
            drive.CreateDampingAttr(float(spec.GAINS.kd_controlled / DEG))
            drive.CreateMaxForceAttr(float(j.effort))
            drive.CreateTargetPositionAttr(0.0)
            jt.GetPrim().CreateAttribute("newton:velocityLimit", Sdf.ValueTypeNames.Float).Set(float(j.velocity * DEG))
        jt.CreateBody0Rel().SetTargets([f"/Robinion2/{j.parent}"])
        jt.CreateBody1Rel().SetTargets([f"/Robinion2/{j.child}"])
        jt.CreateLocalPos0Attr(Gf.Vec3f(*[float(v) for v in j.xyz]))
        jt.CreateLocalRot0Attr(Gf.Quatf(*_quat_wxyz(_quat_mul(q_origin, q_frame))))
        jt.CreateLocalPos1Attr(Gf.Vec3f(0.0, 0.0, 0.0))
        jt.CreateLocalRot1Attr(Gf.Quatf(*_quat_wxyz(q_frame)))
    return stage


def board_stage():
    Gf, Sdf, Usd, UsdGeom, UsdPhysics = _pxr()
    b = spec.BOARD
    stage, root = _new_stage(
        Usd,
        UsdGeom,
        Sdf,
        "/Board",
        "Balance board: 730 x 280 x 37 mm solid box, 2.3 kg; frame origin at the centre "
        "of its top face, long axis y. Generated by balance/assets.py.",
    )
    UsdPhysics.RigidBodyAPI.Apply(root)
    _mass(UsdPhysics, Gf, root, b.mass, b.com, np.diag(b.inertia))
    _shape(
        UsdGeom, UsdPhysics, Gf, stage, "/Board/collision_0", spec.Shape("box", b.com, (b.width, b.length, b.thickness))
    )
    return stage


def roller_stage():
    Gf, Sdf, Usd, UsdGeom, UsdPhysics = _pxr()
    r = spec.ROLLER
    stage, root = _new_stage(
        Usd,
        UsdGeom,
        Sdf,
        "/Roller",
        "Roller: solid cylinder, 113 mm diameter x 430 mm, 1.5 kg, axis x. Generated by balance/assets.py.",
    )
    UsdPhysics.RigidBodyAPI.Apply(root)
    _mass(UsdPhysics, Gf, root, r.mass, (0.0, 0.0, 0.0), np.diag(r.inertia))
    geom = UsdGeom.Cylinder.Define(stage, "/Roller/collision_0")
    geom.CreateRadiusAttr(float(r.radius))
    geom.CreateHeightAttr(float(r.length))
    geom.CreateAxisAttr("X")
    UsdPhysics.CollisionAPI.Apply(geom.GetPrim())
    return stage


STAGES = {"robinion2.usda": robot_stage, "board.usda": board_stage, "roller.usda": roller_stage}


def render(name: str) -> str:
    """The text of one generated asset."""
    stage = STAGES[name]()  # keep the stage alive while its layer is read
    return stage.GetRootLayer().ExportToString()


def write(out_dir: Path = ASSET_DIR) -> list[Path]:
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = []
    for name in FILES:
        path = out_dir / name
        path.write_text(render(name))
        paths.append(path)
    return paths


def asset_path(name: str) -> str:
    path = ASSET_DIR / name
    if not path.exists():
        raise FileNotFoundError(f"missing asset {path}; run `python -m balance.assets` to generate it")
    return str(path)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=ASSET_DIR, help="output folder (default: assets/usd)")
    ap.add_argument("--check", action="store_true", help="only compare with the files on disk; exit 1 on a difference")
    args = ap.parse_args(argv)
    if args.check:
        stale = [n for n in FILES if not (args.out / n).exists() or (args.out / n).read_text() != render(n)]
        if stale:
            print(f"assets out of date: {', '.join(stale)}; run `python -m balance.assets`", file=sys.stderr)
            return 1
        print("assets up to date")
        return 0
    for p in write(args.out):
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
