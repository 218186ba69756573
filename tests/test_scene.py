"""The Newton scene on Warp's CPU device: structure, standing, kinematics, roller and board, capacities."""

import math
import warnings

import numpy as np
import pytest

from balance import robot_spec as spec
from balance.scene import CapacityError, Scene, SceneConfig

HELD = (np.full(23, spec.GAINS.kp_held), np.full(23, spec.GAINS.kd_held))


def _quat_angle(q1, q2):
    d = abs(float(np.dot(q1, q2)))
    return 2 * math.acos(min(1.0, d))


@pytest.fixture(scope="module")
def full_scene(cpu):
    return Scene(SceneConfig(), num_worlds=3, device=cpu)


def test_worlds_identical_in_structure_and_step_without_nan(full_scene):
    sc = full_scene
    m = sc.model
    lay = sc.layout
    n = sc.num_worlds
    assert m.body_count == n * lay.bodies_per_world
    assert m.joint_coord_count == n * lay.coords_per_world
    assert m.joint_dof_count == n * lay.dofs_per_world
    bw = m.body_world.numpy().reshape(n, -1)
    assert (bw == np.arange(n)[:, None]).all()
    mass = m.body_mass.numpy().reshape(n, -1)
    assert (mass == mass[0]).all()
    jt = m.joint_type.numpy().reshape(n, -1)
    assert (jt == jt[0]).all()
    assert (m.shape_world.numpy() == -1).sum() == 1  # one global ground plane
    assert len(lay.joint_dof) == 23 and len(set(lay.joint_dof)) == 23
    # total mass per world = robot + board + roller
    assert mass[0].sum() == pytest.approx(spec.ROBOT_MASS + 2.3 + 1.5, rel=1e-5)
    sc.set_gains(*HELD)
    for _ in range(30):
        sc.step()
    q = sc.joint_q()
    assert np.isfinite(q).all()
    np.testing.assert_allclose(q[1], q[0], atol=1e-6)
    np.testing.assert_allclose(q[2], q[0], atol=1e-6)
    sc.check_capacity()


def test_robot_stands_on_flat_ground_for_2s(cpu):
    sc = Scene(SceneConfig(contents="robot"), num_worlds=2, device=cpu)
    sc.set_gains(*HELD)
    torso = sc.layout.body["torso_link"]
    z0 = sc.body_q()[0, torso, 2]
    assert z0 == pytest.approx(spec.standing_height(), abs=0.002)
    sc.capture()
    zs = []
    for _ in range(120):  # 2 s at 60 Hz
        sc.step()
        zs.append(sc.body_q()[:, torso, 2])
    zs = np.array(zs)
    assert np.isfinite(zs).all()
    assert np.abs(zs - z0).max() < 0.02
    up = sc.body_q()[:, torso, 3:]
    assert all(_quat_angle(u, (0, 0, 0, 1)) < math.radians(5) for u in up)


@pytest.mark.parametrize("theta", np.linspace(0.0, math.pi / 4, 5))
def test_parallel_posture_keeps_soles_parallel_to_torso(cpu, theta, request):
    sc = request.getfixturevalue("full_scene")
    lay = sc.layout
    q = sc.model.joint_q.numpy().reshape(sc.num_worlds, -1).copy()
    rng = np.random.default_rng(0)
    for side in "lr":
        for name, value in (("hip_pitch", theta), ("knee_pitch", -2 * theta), ("ankle_pitch", theta)):
            q[:, lay.joint_coord[spec.JOINT_NAMES.index(f"{side}_{name}_joint")]] = value
    # a random torso orientation must not matter
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = 0.3
    q[:, lay.robot_root_coord + 3 : lay.robot_root_coord + 7] = (*(axis * math.sin(ang / 2)), math.cos(ang / 2))
    sc.write_state(q)
    bq = sc.body_q()[0]
    torso_q = bq[lay.body["torso_link"], 3:]
    for foot in lay.foot_bodies:
        np.testing.assert_allclose(
            spec.rot_from_quat(bq[foot, 3:].astype(np.float64)),
            spec.rot_from_quat(torso_q.astype(np.float64)),
            atol=2e-5,
        )
    # and the numpy forward kinematics of the spec agrees
    f = spec.forward_kinematics(
        {
            f"{s}_{n}_joint": v
            for s in "lr"
            for n, v in (("hip_pitch", theta), ("knee_pitch", -2 * theta), ("ankle_pitch", theta))
        }
    )
    for foot in spec.FOOT_LINKS:
        np.testing.assert_allclose(f[foot][0], np.eye(3), atol=1e-9)
    sc.write_state(sc.model.joint_q.numpy())


def test_roller_rests_at_its_radius_and_does_not_drift(cpu):
    sc = Scene(SceneConfig(contents="roller"), num_worlds=2, device=cpu)
    r = sc.layout.body["roller"]
    sc.capture()
    for _ in range(120):
        sc.step()
    p = sc.body_q()[:, r, :3]
    assert np.abs(p[:, 2] - spec.ROLLER.radius).max() < 0.002
    assert np.abs(p[:, :2]).max() < 0.002


def _tilted_board(cpu, roller_fixed, roller_shape="cylinder", **scene):
    sc = Scene(
        SceneConfig(contents="board_roller", roller_fixed=roller_fixed, roller_shape=roller_shape, **scene),
        num_worlds=2,
        device=cpu,
    )
    lay = sc.layout
    q = sc.joint_q().copy()
    # tilted by 5 deg about the roller axis as if rolled there from level: the contact point has moved by the
    # arc r*theta along both the roller and the board's underside
    tilt = math.radians(5)
    r, t = spec.ROLLER.radius, spec.BOARD.thickness
    rot = spec.rot_axis_angle((1, 0, 0), tilt)
    contact = np.array([0.0, -r * math.sin(tilt), r + r * math.cos(tilt)])
    origin = contact - rot @ np.array([0.0, -r * tilt, -t])
    q[:, lay.board_root_coord : lay.board_root_coord + 3] = origin
    q[:, lay.board_root_coord + 3 : lay.board_root_coord + 7] = (math.sin(tilt / 2), 0, 0, math.cos(tilt / 2))
    sc.write_state(q)
    sc.capture()
    angles, lowest = [], []
    hx, hy, hz = spec.BOARD.half_extents
    corners = np.array([[sx * hx, sy * hy, -2 * hz] for sx in (-1, 1) for sy in (-1, 1)])
    for _ in range(180):  # 3 s
        sc.step()
        bq = sc.body_q()[0]
        r = spec.rot_from_quat(bq[lay.body["board"], 3:].astype(np.float64))
        angles.append(math.atan2(r[2, 1], r[2, 2]))  # roll about x: the rocking angle
        lowest.append((bq[lay.body["board"], :3] + corners @ r.T)[:, 2].min())
    return sc, np.array(angles), np.array(lowest)


def test_board_on_fixed_roller_rocks_and_stays_for_3s(cpu):
    """A plank whose centre of mass lies less than the roller's radius above its underside is a stable
    rocker on a fixed cylinder: tilted 5 deg it rocks through level and never touches the ground."""
    sc, angles, lowest = _tilted_board(cpu, roller_fixed=True)
    assert np.isfinite(angles).all()
    # it rocks through level to the other side: from 5 deg to -3.96 deg at 3 substeps, -4.18 at 4 (both printed
    # with pytest -s, the 4-substep one by the capsule test below); contact and solver damping take the rest
    print(f"fixed-roller rocker: from {math.degrees(angles[0]):.2f} deg to {math.degrees(angles.min()):.2f} deg")
    assert angles.min() < math.radians(-3.5) and angles.max() > 0
    assert np.abs(angles).max() < math.radians(5.5)  # bounded: no energy gained
    assert lowest.min() > 0.0
    bq = sc.body_q()[0]
    assert abs(bq[sc.layout.body["board"], 1]) < 0.05  # still centred on the roller


def test_board_on_free_roller_stays_on_it_for_3s(cpu):
    """On a free roller the same plank is a saddle (the roller rolls out from under it): it tips until one end
    rests on the ground, and stays lying on the roller, which stays under it, for 3 s."""
    sc, angles, lowest = _tilted_board(cpu, roller_fixed=False)
    lay = sc.layout
    assert np.isfinite(angles).all()
    bq = sc.body_q()[0]
    board, roller = bq[lay.body["board"]], bq[lay.body["roller"]]
    assert abs(board[1] - roller[1]) < spec.BOARD.length / 2  # the roller is still under the board
    assert abs(roller[2] - spec.ROLLER.radius) < 0.002  # on the ground, not thrown
    assert lowest.min() > -0.005  # resting on its end at worst, never through the ground
    # the plank rests on the roller: it is higher than the roller's top at the roller's position
    assert board[2] > spec.ROLLER.radius


def test_capsule_roller_collides_as_a_capsule_and_rocks_the_board_like_the_cylinder(cpu):
    """scene.roller_shape=capsule: the roller's collision shape (Newton and the MuJoCo model it compiles) is a
    capsule of the same radius and overall length, mass and inertia unchanged; under the board (contact in the
    roller's middle) the fixed-roller rocker moves as on the cylinder."""
    import mujoco
    import newton

    cyl, ang_cyl, _ = _tilted_board(cpu, roller_fixed=True)
    cap, ang_cap, low_cap = _tilted_board(cpu, roller_fixed=True, roller_shape="capsule")
    _, ang_cyl4, _ = _tilted_board(cpu, roller_fixed=True, substeps=4)
    _, ang_cap4, _ = _tilted_board(cpu, roller_fixed=True, roller_shape="capsule", substeps=4)
    r = spec.ROLLER
    k = [
        i
        for i in range(cap.layout.shapes_per_world)
        if int(cap.model.shape_body.numpy()[i]) == cap.layout.body["roller"]
    ]
    assert len(k) == 1
    assert int(cap.model.shape_type.numpy()[k[0]]) == int(newton.GeoType.CAPSULE)
    np.testing.assert_allclose(cap.model.shape_scale.numpy()[k[0]][:2], (r.radius, r.length / 2 - r.radius), rtol=1e-6)
    assert int(cyl.model.shape_type.numpy()[k[0]]) == int(newton.GeoType.CYLINDER)
    types = {int(t) for t in cap.solver.mj_model.geom_type}
    assert int(mujoco.mjtGeom.mjGEOM_CAPSULE) in types and int(mujoco.mjtGeom.mjGEOM_CYLINDER) not in types
    for f in ("body_mass", "body_inertia"):
        np.testing.assert_array_equal(getattr(cap.model, f).numpy(), getattr(cyl.model, f).numpy())
    assert low_cap.min() > 0.0 and ang_cap.min() < math.radians(-4)
    # the two collision paths (closed-form capsule-box, convex cylinder-box) agree to 0.045 deg over the 3 s at
    # 4 substeps; at the default 3 they part slowly (0.16 deg after 1 s, 0.41 deg after 3 s: the cylinder's path
    # loses more of the swing, -3.96 deg at its first extreme against the capsule's -4.13)
    d3, d4 = np.degrees(np.abs(ang_cap - ang_cyl)), np.degrees(np.abs(ang_cap4 - ang_cyl4))
    print(
        f"capsule vs cylinder rocker: max {d4.max():.3f} deg at 4 substeps; at 3: {d3[:60].max():.3f} after 1 s, "
        f"{d3.max():.3f} after 3 s; first extremes (cylinder / capsule) {np.degrees(ang_cyl.min()):.2f} / "
        f"{np.degrees(ang_cap.min()):.2f} deg, at 4 substeps {np.degrees(ang_cyl4.min()):.2f} / "
        f"{np.degrees(ang_cap4.min()):.2f} deg"
    )
    assert np.abs(ang_cap4 - ang_cyl4).max() < math.radians(0.1), np.degrees(np.abs(ang_cap4 - ang_cyl4).max())
    assert np.abs(ang_cap - ang_cyl)[:60].max() < math.radians(0.2)
    assert np.abs(ang_cap - ang_cyl).max() < math.radians(0.5), np.degrees(np.abs(ang_cap - ang_cyl).max())
    with pytest.raises(ValueError, match="roller_shape='box' is not allowed; allowed: cylinder, capsule"):
        SceneConfig(roller_shape="box")


@pytest.mark.parametrize("attach", ["right_foot", "none"])
def test_robot_on_board_1s_no_nan_no_deep_penetration(cpu, attach):
    sc = Scene(SceneConfig(board_attach=attach), num_worlds=2, device=cpu)
    sc.set_gains(*HELD)
    sc.capture()
    depth = 0.0
    for _ in range(60):
        sc.step()
        depth = max(depth, sc.contact_depth())
    assert np.isfinite(sc.joint_q()).all()
    assert depth < 0.005
    sc.check_capacity()
    if attach == "right_foot":  # the weld holds: the board stays at its spot under the right foot
        lay = sc.layout
        bq = sc.body_q()[0]
        rf = bq[lay.body["r_foot_link"]]
        expect = rf[:3] + spec.rot_from_quat(rf[3:]) @ np.array(spec.BOARD_IN_RIGHT_FOOT)
        np.testing.assert_allclose(bq[lay.body["board"], :3], expect, atol=2e-3)


def test_eager_and_captured_steps_identical(cpu):
    a = Scene(SceneConfig(), num_worlds=2, device=cpu)
    b = Scene(SceneConfig(), num_worlds=2, device=cpu)
    b.capture()
    b.write_state(a.joint_q())  # capture advanced b by two steps: restart both from the same state
    a.write_state(a.joint_q())
    for _ in range(10):
        a.step()
        b.step()
    np.testing.assert_array_equal(a.joint_q(), b.joint_q())


# the smallest sizes MuJoCo Warp accepts for the default scene (its initial contacts; no constraint rows): both
# overflow within a few steps
@pytest.mark.parametrize("setting,size", [("nconmax", 8), ("njmax", 1)])
def test_buffer_overflow_raises_naming_the_setting(cpu, setting, size):
    sc = Scene(SceneConfig(**{setting: size}), num_worlds=2, device=cpu)
    for _ in range(3):
        sc.step()
    with pytest.raises(CapacityError, match=f"raise scene.{setting}"):
        sc.check_capacity()
    sc.check_capacity()  # the flags were cleared by the report


def test_capacity_below_the_solvers_minimum_is_refused_naming_it(cpu):
    """Newton would raise nconmax=1 to the initial state's 8 contacts: refused, so config.yaml holds what ran."""
    from balance.config import ConfigError

    with warnings.catch_warnings():
        warnings.filterwarnings("error", message=".*Value for nconmax")  # Newton does not change it either
        with pytest.raises(
            ConfigError, match=r"scene.nconmax=1 is below .* 8 contacts per world; use scene.nconmax>=8"
        ):
            Scene(SceneConfig(nconmax=1), num_worlds=2, device=cpu)


def test_bad_config_is_one_clear_error():
    with pytest.raises(ValueError, match="board_attach='left'.*allowed: right_foot, none"):
        SceneConfig(board_attach="left")
    with pytest.raises(ValueError, match="substeps=0"):
        SceneConfig(substeps=0)
    with pytest.raises(ValueError, match="unknown scene setting"):
        SceneConfig.from_dict({"substep": 2})


def test_roller_inertia_scale(cpu):
    """scene.roller_inertia_scale multiplies the roller's inertia (and divides its inverse) in every world,
    leaving the other bodies alone (12, the reference's roller, is the default); a scale <= 0 is refused with one
    line."""
    assert SceneConfig().roller_inertia_scale == 12.0
    base = Scene(SceneConfig(roller_inertia_scale=1.0), num_worlds=2, device="cpu")
    heavy = Scene(SceneConfig(), num_worlds=2, device="cpu")
    lay = base.layout
    I0 = base.model.body_inertia.numpy().reshape(2, lay.bodies_per_world, 3, 3)
    I1 = heavy.model.body_inertia.numpy().reshape(2, lay.bodies_per_world, 3, 3)
    r = lay.body["roller"]
    np.testing.assert_allclose(I1[:, r], 12.0 * I0[:, r], rtol=1e-6)
    np.testing.assert_allclose(np.delete(I1, r, axis=1), np.delete(I0, r, axis=1))
    inv = heavy.model.body_inv_inertia.numpy().reshape(2, lay.bodies_per_world, 3, 3)[:, r]
    np.testing.assert_allclose(inv @ I1[:, r], np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-4)
    with pytest.raises(ValueError, match="roller_inertia_scale=0.0 is not allowed"):
        SceneConfig(roller_inertia_scale=0.0)


def test_solver_warnings_switch(cpu, capfd):
    """MuJoCo Warp's 'iteration limit reached' console notes are off by default and on with
    scene.solver_warnings=true (starved solver: 2 iterations, 1 line-search step, so the limits are hit)."""
    import warp as wp

    for on in (False, True):
        sc = Scene(SceneConfig(iterations=2, ls_iterations=1, solver_warnings=on), num_worlds=2, device="cpu")
        capfd.readouterr()
        for _ in range(5):
            sc.step()
        wp.synchronize_device("cpu")
        out = capfd.readouterr().out
        assert ("limit reached" in out) == on, out[:300]


def test_mujoco_and_newton_kinematics_agree(cpu):
    """Newton warns that our joint order is not depth-first (the board weld comes after the arms). Check that this
    is harmless: after random PD motion, MuJoCo Warp's own forward kinematics of the current joint state puts every
    body where Newton's eval_fk (which feeds observations, rewards and terminations) puts it."""
    import mujoco_warp as mjw

    sc = Scene(SceneConfig(), num_worlds=2, device="cpu")
    rng = np.random.default_rng(0)
    lay = sc.layout
    q = sc.joint_q().copy()
    q[:, lay.joint_coord] += rng.uniform(-0.3, 0.3, (2, len(lay.joint_coord)))
    sc.write_state(q)
    for _ in range(10):
        sc.step()
    sol = sc.solver
    sol._update_mjc_data(sol.mjw_data, sc.model, sc.state_0)
    mjw.kinematics(sol.mjw_model, sol.mjw_data)
    m2n = sol.mjc_body_to_newton.numpy()
    xpos, bq = sol.mjw_data.xpos.numpy(), sc.state_0.body_q.numpy()
    pairs = [(w, b) for w in range(2) for b in range(xpos.shape[1]) if m2n[w, b] >= 0]
    assert len(pairs) == 2 * lay.bodies_per_world
    err = max(np.abs(xpos[w, b] - bq[m2n[w, b], :3]).max() for w, b in pairs)
    assert err < 1e-5, err


def _robot_in_the_air(cpu):
    """Two worlds of the robot alone, 2 m up (no contacts for a few steps); returns the scene, its total linear
    momentum per world (``momentum()``; body_qd's linear part is the COM velocity) and gravity's impulse over one
    control step."""
    sc = Scene(SceneConfig(contents="robot"), num_worlds=2, device=cpu)
    sc.set_gains(*HELD)
    lay = sc.layout
    q = sc.joint_q().copy()
    q[:, lay.robot_root_coord + 2] += 2.0
    sc.write_state(q)
    mass = sc.model.body_mass.numpy().reshape(2, lay.bodies_per_world)

    def momentum():
        qd = sc.state_0.body_qd.numpy().reshape(2, lay.bodies_per_world, 6)
        return (mass[..., None] * qd[..., :3]).sum(1)

    weight = 9.81 * mass.sum(1)
    return sc, momentum, np.c_[0 * weight, 0 * weight, -weight * sc.cfg.control_dt]


def test_push_gives_the_robot_force_times_one_control_step(cpu):
    """The disturbance test's push (``push_force``, world frame, at the torso COM, re-applied every substep): on
    the robot in the air its linear momentum changes by F * control_dt on top of gravity's, and by gravity's
    alone once the push is cleared."""
    sc, momentum, gravity = _robot_in_the_air(cpu)
    force = np.array([[100.0, 0.0, 0.0], [0.0, -60.0, 30.0]], np.float32)
    sc.step()
    p0 = momentum()
    sc.push_force.assign(force)
    sc.step()
    p1 = momentum()
    sc.push_force.zero_()
    sc.step()
    p2 = momentum()
    np.testing.assert_allclose(p1 - p0, force * sc.cfg.control_dt + gravity, atol=2e-4)
    np.testing.assert_allclose(p2 - p1, gravity, atol=2e-4)


@pytest.mark.parametrize("duration_s", [1 / 60, 1 / 120, 0.004])
def test_push_coverage_gives_the_exact_impulse_of_a_push_of_any_length(cpu, duration_s):
    """A push that lasts ``duration_s`` from the start of a control step (``push_coverage = duration_s /
    control_dt``), also when that is not a whole number of 1/180 s substeps (1/120 s is 1.5 substeps, 4 ms
    0.72): the robot's linear momentum changes by exactly F * duration_s on top of gravity's; the other world,
    pushed for the whole step, by F * control_dt."""
    sc, momentum, gravity = _robot_in_the_air(cpu)
    dt = sc.cfg.control_dt
    force = np.array([[120.0, -40.0, 20.0], [0.0, 90.0, 0.0]], np.float32)
    sc.step()
    p0 = momentum()
    sc.push_force.assign(force)
    sc.push_coverage.assign(np.array([duration_s / dt, 1.0], np.float32))
    sc.step()
    p1 = momentum()
    expected = force * np.array([[duration_s], [dt]]) + gravity
    np.testing.assert_allclose(p1 - p0, expected, atol=2e-4)
