"""The committed USD assets: joints, masses, board and roller, and regeneration from the spec."""

import math

import numpy as np
import pytest
from pxr import Usd, UsdGeom, UsdPhysics

from balance import assets
from balance import robot_spec as spec

DEG = 180 / math.pi


def _stage(name):
    return Usd.Stage.Open(assets.asset_path(name))


@pytest.mark.parametrize("name", assets.FILES)
def test_regenerated_assets_identical(name):
    on_disk = (assets.ASSET_DIR / name).read_text()
    assert assets.render(name) == on_disk, f"{name} is stale: run `python -m balance.assets`"


def test_robot_joints_names_axes_limits():
    stage = _stage("robinion2.usda")
    revs = [p for p in stage.Traverse() if p.IsA(UsdPhysics.RevoluteJoint)]
    assert len(revs) == 23
    by_name = {p.GetName(): UsdPhysics.RevoluteJoint(p) for p in revs}
    assert sorted(by_name) == sorted(spec.JOINT_NAMES)
    for j in spec.REVOLUTE_JOINTS:
        rj = by_name[j.name]
        assert rj.GetLowerLimitAttr().Get() == pytest.approx(j.lower * DEG, abs=1e-4)
        assert rj.GetUpperLimitAttr().Get() == pytest.approx(j.upper * DEG, abs=1e-4)
        # the signed axis in the child frame: localRot1 applied to the axis token
        token = rj.GetAxisAttr().Get()
        q = rj.GetLocalRot1Attr().Get()
        r = spec.rot_from_quat((*q.GetImaginary(), q.GetReal()))
        axis = r @ np.eye(3)["XYZ".index(token)]
        np.testing.assert_allclose(axis, j.axis, atol=1e-6)
        drive = UsdPhysics.DriveAPI(rj.GetPrim(), "angular")
        assert drive.GetMaxForceAttr().Get() == pytest.approx(j.effort, rel=1e-6)
        assert str(rj.GetBody0Rel().GetTargets()[0]).endswith(j.parent)
        assert str(rj.GetBody1Rel().GetTargets()[0]).endswith(j.child)
    assert stage.GetDefaultPrim().HasAPI(UsdPhysics.ArticulationRootAPI)


def test_robot_link_masses():
    stage = _stage("robinion2.usda")
    masses = {}
    for p in stage.Traverse():
        if p.HasAPI(UsdPhysics.RigidBodyAPI):
            masses[p.GetName()] = UsdPhysics.MassAPI(p).GetMassAttr().Get()
    assert set(masses) == set(spec.LINK_NAMES)
    for lk in spec.LINKS:
        assert masses[lk.name] == pytest.approx(lk.mass, rel=1e-6)
    total = sum(masses.values())
    assert total == pytest.approx(7.64, abs=0.02)  # paper: 7.5 kg; the uncorrected description: 8.41 kg
    # the two copy-paste errors are fixed with the mirror link's values
    assert masses["r_hip_yaw_link"] == pytest.approx(masses["l_hip_yaw_link"])
    assert masses["l_hip_pitch_link"] == pytest.approx(masses["r_hip_pitch_link"])


def test_every_leg_link_between_hip_and_foot_collides():
    stage = _stage("robinion2.usda")
    for side in "lr":
        for name in ("hip_pitch_link", "knee_pitch_link", "foot_link"):
            prim = stage.GetPrimAtPath(f"/Robinion2/{side}_{name}")
            assert any(c.HasAPI(UsdPhysics.CollisionAPI) for c in prim.GetChildren()), name


def test_inertia_principal_axes_reproduce_tensor():
    for lk in spec.LINKS:
        diag, q = assets.principal_inertia(lk.inertia_matrix())
        r = spec.rot_from_quat(q)
        np.testing.assert_allclose(r @ np.diag(diag) @ r.T, lk.inertia_matrix(), atol=1e-12)


def test_board_and_roller():
    board = _stage("board.usda")
    cube = UsdGeom.Cube(board.GetPrimAtPath("/Board/collision_0"))
    scale = [op for op in cube.GetOrderedXformOps() if op.GetOpType() == UsdGeom.XformOp.TypeScale][0].Get()
    np.testing.assert_allclose(np.array(scale) * cube.GetSizeAttr().Get(), (0.280, 0.730, 0.037), atol=1e-7)
    assert UsdPhysics.MassAPI(board.GetPrimAtPath("/Board")).GetMassAttr().Get() == pytest.approx(2.3)

    roller = _stage("roller.usda")
    cyl = UsdGeom.Cylinder(roller.GetPrimAtPath("/Roller/collision_0"))
    assert cyl.GetRadiusAttr().Get() == pytest.approx(0.0565)
    assert cyl.GetHeightAttr().Get() == pytest.approx(0.430)
    assert cyl.GetAxisAttr().Get() == "X"  # perpendicular to the board's long axis (y)
    m = UsdPhysics.MassAPI(roller.GetPrimAtPath("/Roller"))
    assert m.GetMassAttr().Get() == pytest.approx(1.5)
    inertia = np.array(m.GetDiagonalInertiaAttr().Get())
    # solid cylinder: 1/2 m r^2 about its own axis (x), m (3 r^2 + h^2) / 12 across it
    np.testing.assert_allclose(
        inertia, (0.5 * 1.5 * 0.0565**2,) + (1.5 * (3 * 0.0565**2 + 0.43**2) / 12,) * 2, rtol=1e-6
    )
    assert int(np.argmin(inertia)) == 0  # the small moment is about the geometric axis


def test_check_mode_reports_stale(tmp_path):
    for p in assets.write(tmp_path):
        assert p.exists()
    assert assets.main(["--check", "--out", str(tmp_path)]) == 0
    (tmp_path / "board.usda").write_text("#usda 1.0\n")
    assert assets.main(["--check", "--out", str(tmp_path)]) == 1
