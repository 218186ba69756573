"""Sim-to-sim (balance.sim2sim, balance.mjcf) on the CPU: the MJCF model against the MuJoCo model Newton compiles
from the USD assets; the numpy observation, action mapping, terminations and reward against the env's Warp kernels
(all six modes, both observation variants); early-step agreement of MuJoCo C and Newton from the same state under
the same open-loop actions; the CLI end to end on a tiny exported policy, and its errors."""

import json
import math
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from _tiny_run import tiny_run

from balance import deploy, mjcf, task
from balance import robot_spec as spec
from balance import sim2sim as S
from balance.evaluation import PushSchedule
from balance.modes import MODES, get_mode
from balance.outputs import sha256

ROOT = Path(__file__).resolve().parents[1]


def _env(mode="PLS-R", board_attach="right_foot", roller_shape="cylinder", robot_contacts="all", randomize=False, **kw):
    import balance

    return balance.make_env(
        mode,
        1,
        device="cpu",
        randomize=randomize,
        capture=False,
        seed=1,
        scene={"board_attach": board_attach, "roller_shape": roller_shape, "robot_contacts": robot_contacts},
        **kw,
    )


def _mirror(env):
    """A MuJoCo env in the Newton env's current state (after its reset)."""
    mj = S.MujocoBalanceEnv(env.cfg.to_dict())
    qpos, qvel = mjcf.state_from_newton(mj.model, mj.ids, env.scene)
    obs = mj.set_state(qpos, qvel, env.prev_target.numpy()[0])
    return mj, obs


def _newton_name(name: str) -> str:
    name = name.rsplit("_Robinion2_joints_", 1)[-1].rsplit("_Robinion2_", 1)[-1]
    return {"_Board": "board", "_Roller": "roller"}.get(name, name)


# ---------------------------------------------------------------------------------------------------- the model
@pytest.mark.parametrize(
    "board_attach,roller_shape,robot_contacts",
    [
        ("right_foot", "cylinder", "all"),
        ("none", "cylinder", "all"),
        ("right_foot", "capsule", "all"),
        ("right_foot", "capsule", "feet"),
    ],
)
def test_mjcf_matches_the_model_newton_compiles(board_attach, roller_shape, robot_contacts, cpu):
    """Body tree, inertia, joints, limits, PD, effort limits, geoms, contact filters and options of the MJCF equal
    those of the MuJoCo model SolverMuJoCo builds from the USD assets (both from robot_spec). With
    ``robot_contacts=feet`` Newton leaves the shapes that collide with nothing out of its model; the MJCF keeps them
    for the viewer, with contype = conaffinity = 0, and only its colliding geoms are compared."""
    import mujoco

    env = _env("PLS-R", board_attach, roller_shape, robot_contacts)
    nm, nw = env.scene.solver.mj_model, env.scene.solver.mjw_model
    m = S.MujocoBalanceEnv(env.cfg.to_dict()).model
    name = lambda mod, obj, i: mujoco.mj_id2name(mod, obj, i)  # noqa: E731
    nbody = {_newton_name(name(nm, mujoco.mjtObj.mjOBJ_BODY, i)): i for i in range(nm.nbody)}
    collides = [bool(m.geom_contype[g] or m.geom_conaffinity[g]) for g in range(m.ngeom)]
    assert m.nbody == nm.nbody and m.njnt == nm.njnt and m.nv == nm.nv and m.nu == nm.nu
    assert sum(collides) == nm.ngeom == (5 if robot_contacts == "feet" else m.ngeom)

    def full_inertia(mod, b):
        r = np.zeros(9)
        mujoco.mju_quat2Mat(r, mod.body_iquat[b])
        r = r.reshape(3, 3)
        return r @ np.diag(mod.body_inertia[b]) @ r.T

    contact = {
        f: np.asarray(getattr(nw, f).numpy()).reshape(nm.ngeom, -1)
        for f in ("geom_friction", "geom_solref", "geom_solimp", "geom_margin", "geom_gap")
    }
    contact["geom_condim"] = nm.geom_condim.reshape(nm.ngeom, -1)
    for b in range(m.nbody):
        n = name(m, mujoco.mjtObj.mjOBJ_BODY, b)
        k = nbody[n]
        if b:
            assert _newton_name(name(nm, 1, nm.body_parentid[k])) == name(m, 1, m.body_parentid[b])
            np.testing.assert_allclose(m.body_mass[b], nm.body_mass[k], rtol=1e-6, err_msg=n)
            np.testing.assert_allclose(m.body_ipos[b], nm.body_ipos[k], atol=1e-7, err_msg=n)
            np.testing.assert_allclose(full_inertia(m, b), full_inertia(nm, k), atol=1e-9, err_msg=n)
            np.testing.assert_allclose(m.body_pos[b], nm.body_pos[k], atol=1e-6, err_msg=n)
            assert abs(abs(np.dot(m.body_quat[b], nm.body_quat[k])) - 1) < 1e-6, n
        gm = [g for g in range(m.ngeom) if m.geom_bodyid[g] == b and collides[g]]
        gn = [g for g in range(nm.ngeom) if nm.geom_bodyid[g] == k]
        assert len(gm) == len(gn), n
        for g, h in zip(gm, gn):
            assert m.geom_type[g] == nm.geom_type[h], n
            used = {int(mujoco.mjtGeom.mjGEOM_BOX): 3, int(mujoco.mjtGeom.mjGEOM_PLANE): 0}.get(int(m.geom_type[g]), 2)
            np.testing.assert_allclose(m.geom_size[g][:used], nm.geom_size[h][:used], atol=1e-6, err_msg=n)
            np.testing.assert_allclose(m.geom_pos[g], nm.geom_pos[h], atol=1e-6, err_msg=n)
            assert abs(abs(np.dot(m.geom_quat[g], nm.geom_quat[h])) - 1) < 1e-6, n
            for f, ref in contact.items():  # friction, softness, margin / gap, condim
                np.testing.assert_allclose(np.ravel(getattr(m, f)[g]), ref[h], rtol=1e-6, err_msg=f"{n} {f}")
    # which geom pairs may touch: contype / conaffinity and MuJoCo's own filters, less Newton's excluded pairs

    def pairs(mod, rename):
        out = set()
        for a in range(mod.ngeom):
            for b in range(a + 1, mod.ngeom):
                ba, bb = mod.geom_bodyid[a], mod.geom_bodyid[b]
                ct, ca = mod.geom_contype, mod.geom_conaffinity
                if not ((ct[a] & ca[b]) or (ct[b] & ca[a])):
                    continue
                par = mod.body_parentid
                if mod.body_weldid[ba] == mod.body_weldid[bb] or par[ba] == bb or par[bb] == ba:
                    continue  # MuJoCo's own filters (same weld, parent-child)
                out.add(frozenset((rename(name(mod, 1, ba)), rename(name(mod, 1, bb)))))
        return out

    excluded = {
        frozenset((_newton_name(name(nm, 1, s >> 16)), _newton_name(name(nm, 1, s & 0xFFFF))))
        for s in nm.exclude_signature
    }
    assert pairs(m, lambda s: s) == pairs(nm, _newton_name) - excluded
    # joints, limits, armature, effort limits; actuators with the mode's gains
    kp, kd = env.mode.gains()
    gain, bias = nw.actuator_gainprm.numpy().reshape(nm.nu, -1), nw.actuator_biasprm.numpy().reshape(nm.nu, -1)
    for j in range(1, m.njnt):
        n = name(m, mujoco.mjtObj.mjOBJ_JOINT, j)
        if m.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        k = [i for i in range(nm.njnt) if _newton_name(name(nm, 3, i)) == n][0]
        np.testing.assert_allclose(m.jnt_axis[j], nm.jnt_axis[k], atol=1e-7, err_msg=n)
        np.testing.assert_allclose(m.jnt_range[j], nm.jnt_range[k], atol=1e-6, err_msg=n)
        np.testing.assert_allclose(m.jnt_solref[j], nm.jnt_solref[k], rtol=1e-4, err_msg=n)
        np.testing.assert_allclose(m.jnt_actfrcrange[j], nm.jnt_actfrcrange[k], rtol=1e-6, err_msg=n)
        assert m.jnt_actfrclimited[j] and nm.jnt_actfrclimited[k]
        assert m.dof_armature[m.jnt_dofadr[j]] == pytest.approx(nm.dof_armature[nm.jnt_dofadr[k]])
        c = spec.JOINT_NAMES.index(n)
        assert m.actuator_trnid[c][0] == j  # actuator i drives canonical joint i
        a = [i for i in range(nm.nu) if nm.actuator_trnid[i][0] == k][0]
        np.testing.assert_allclose([m.actuator_gainprm[c][0], *m.actuator_biasprm[c][:3]], [kp[c], 0, -kp[c], -kd[c]])
        np.testing.assert_allclose([gain[a][0], *bias[a][:3]], [kp[c], 0, -kp[c], -kd[c]], rtol=1e-6)
    o = nw.opt
    assert m.opt.timestep == pytest.approx(env.scene.physics_dt)
    assert (m.opt.integrator, m.opt.cone, m.opt.solver) == (int(o.integrator), int(o.cone), int(o.solver))
    assert (m.opt.iterations, m.opt.ls_iterations) == (int(o.iterations), int(o.ls_iterations))
    assert m.opt.tolerance == pytest.approx(float(o.tolerance.numpy()[0]))
    assert not m.opt.disableflags & mujoco.mjtDisableBit.mjDSBL_MULTICCD


def test_randomized_model_matches_newtons_randomized_model(cpu):
    """Domain randomization in MuJoCo C (:class:`balance.sim2sim.Randomization`) given the mass and gain factors
    the Newton env drew gives the model Newton's SolverMuJoCo holds after its randomization: masses, inertias,
    subtree masses, inverse weights, the joint limits' solref (from those weights), the actuators' gains and the
    roller's inertia (env.roller_inertia_range)."""
    import mujoco

    env = _env("PLS-RP", randomize=True, roller_inertia_range=(0.5, 2.0))
    nw, nm, lay = env.scene.solver.mjw_model, env.scene.solver.mj_model, env.scene.layout
    mj = S.MujocoBalanceEnv(env.cfg.to_dict())
    r, m = mj.randomization, mj.model
    scale = env.mass_scale.numpy()[0]
    mass_scale = np.array([scale[lay.body[n]] for n in (*spec.LINK_NAMES, "board")])
    assert (mass_scale != 1).all() and ((mass_scale >= 0.85) & (mass_scale <= 1.15)).all()
    kp_base, kd_base = env.mode.gains()
    dof = lay.joint_dof
    kp_scale = env.scene.model.joint_target_ke.numpy()[dof] / kp_base
    kd_scale = env.scene.model.joint_target_kd.numpy()[dof] / kd_base
    roller = float(env.roller_inertia_scale.numpy()[0])
    assert roller != 1.0 and 0.5 <= roller <= 2.0
    r.apply(mass_scale, kp_scale, kd_scale, mj.data, roller)
    name = lambda mod, obj, i: mujoco.mj_id2name(mod, obj, i)  # noqa: E731
    nbody = {_newton_name(name(nm, mujoco.mjtObj.mjOBJ_BODY, i)): i for i in range(nm.nbody)}
    fields = {f: getattr(nw, f).numpy()[0] for f in ("body_mass", "body_subtreemass", "body_invweight0")}
    iner = nw.body_inertia.numpy()[0]
    for b in range(1, m.nbody):
        n, k = name(m, mujoco.mjtObj.mjOBJ_BODY, b), nbody[name(m, mujoco.mjtObj.mjOBJ_BODY, b)]
        for f, ref in fields.items():
            np.testing.assert_allclose(getattr(m, f)[b], ref[k], rtol=2e-5, atol=1e-9, err_msg=f"{n} {f}")
        np.testing.assert_allclose(np.sort(m.body_inertia[b]), np.sort(iner[k]), rtol=1e-5, atol=1e-10, err_msg=n)
    solref, gain, bias = nw.jnt_solref.numpy()[0], nw.actuator_gainprm.numpy()[0], nw.actuator_biasprm.numpy()[0]
    invw = nw.dof_invweight0.numpy()[0]
    for c, n in enumerate(spec.JOINT_NAMES):
        j = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n)
        k = [i for i in range(nm.njnt) if _newton_name(name(nm, 3, i)) == n][0]
        np.testing.assert_allclose(m.dof_invweight0[m.jnt_dofadr[j]], invw[nm.jnt_dofadr[k]], rtol=1e-4, err_msg=n)
        np.testing.assert_allclose(m.jnt_solref[j], solref[k], rtol=1e-4, err_msg=n)
        a = [i for i in range(nm.nu) if nm.actuator_trnid[i][0] == k][0]
        np.testing.assert_allclose(
            [m.actuator_gainprm[c][0], *m.actuator_biasprm[c][1:3]], [gain[a][0], *bias[a][1:3]], rtol=1e-5
        )
    assert not np.allclose(kp_scale, 1) and not np.allclose(kd_scale, 1)


def test_randomization_draws_from_the_nominal_model_each_episode(cpu):
    """Each reset draws masses and gains within their ranges from the nominal values (no compounding), the roller
    and the ground keep theirs, and randomize=false leaves the model alone; actions get N(0, action_noise) after
    the clip, not clipped again."""
    from balance.env import EnvConfig

    cfg = {"mode": "PLS-R", "randomize": True, "kp_range": [0.5, 0.6], "roller_inertia_range": [2.0, 3.0]}
    cfg = EnvConfig.from_dict(cfg).to_dict()
    env = S.MujocoBalanceEnv(cfg)
    nominal = S.MujocoBalanceEnv({**cfg, "randomize": False}).model
    r, rng = env.randomization, np.random.default_rng(3)
    roller = env.ids.roller
    seen = []
    for _ in range(3):
        env.reset(rng)
        f = env.model.body_mass[r.bodies] / nominal.body_mass[r.bodies]
        np.testing.assert_allclose(f, r.mass_scale)
        assert ((f >= 0.85) & (f <= 1.15)).all()
        kp = env.model.actuator_gainprm[:, 0] / nominal.actuator_gainprm[:, 0]
        kd = env.model.actuator_biasprm[:, 2] / nominal.actuator_biasprm[:, 2]
        assert ((kp >= 0.5) & (kp <= 0.6)).all() and ((kd >= 0.9) & (kd <= 1.1)).all()
        np.testing.assert_allclose(env.model.actuator_biasprm[:, 1], -env.model.actuator_gainprm[:, 0])
        assert env.model.body_mass[roller] == nominal.body_mass[roller] and env.model.body_mass[0] == 0
        ri = env.model.body_inertia[roller] / nominal.body_inertia[roller]
        np.testing.assert_allclose(ri, r.roller_inertia_scale)
        assert 2.0 <= r.roller_inertia_scale <= 3.0
        seen.append(f)
    assert not np.allclose(seen[0], seen[1])
    plain = S.MujocoBalanceEnv({**cfg, "randomize": False})
    plain.reset(np.random.default_rng(0))
    assert plain.randomization is None and (plain.model.body_mass == nominal.body_mass).all()
    amap = deploy.ActionMap("PLS-R")
    m = amap.mode
    a, noise = rng.uniform(-0.9, 0.9, m.num_actions), rng.normal(0.0, 0.05, m.num_actions)
    a[0], noise[0] = 1.0, 0.04  # beyond +1 after the noise: kept
    _, prev = amap.targets(np.where(np.arange(m.num_actions) == 0, 3.0, a), noise)
    ref = m.ctrl_mid + m.ctrl_weight * (a + noise)[m.ctrl_action] * m.ctrl_scale
    np.testing.assert_allclose(prev, ref)


# ---------------------------------------------------------------------------------------------------- kernels vs numpy
@pytest.mark.parametrize("mode", MODES)
def test_observation_matches_the_env_for_every_mode(mode, cpu):
    """Size, named slices and values of the numpy observation equal the env's (Table III; kinematics only, so the
    two simulators agree to float32 precision on the same state)."""
    from balance import kernels as K

    env = _env(mode)
    n = get_mode(mode).num_controlled
    mj, obs = _mirror(env)
    assert task.TAIL_TERMS == K.TAIL_TERMS
    assert mj.layout.slices == task.layout(n) == env.obs_layout
    assert obs.shape == (env.num_obs,) == (mj.num_obs,) == (get_mode(mode).num_obs,)
    ref = env.get_observations()["policy"][0].numpy()
    for term, sl in env.obs_layout.items():
        np.testing.assert_allclose(obs[sl], ref[sl], atol=2e-6, err_msg=term)


@pytest.mark.parametrize(
    "mode,board_imu,roller_sensor,history",
    [("PLS-R", True, False, 1), ("FL", False, False, 1), ("PLS-R", True, True, 3), ("FL", False, True, 2)],
)
def test_deployable_observation_matches_the_env(mode, board_imu, roller_sensor, history, cpu):
    from balance import kernels as K

    env = _env(mode, obs="deployable", board_imu=board_imu, roller_sensor=roller_sensor, obs_history=history)
    n = get_mode(mode).num_controlled
    mj, obs = _mirror(env)
    assert (
        mj.layout.slices
        == task.layout(n, "deployable", board_imu, roller_sensor, history)
        == env.obs_layout
        == K.deployable_layout(n, board_imu, roller_sensor, history)
    )
    assert obs.shape == (env.num_obs,) == (mj.num_obs,)
    np.testing.assert_allclose(obs, env.get_observations()["policy"][0].numpy(), atol=2e-6)
    if history > 1:  # MuJoCo's history ages like the kernel's: the reading of the step before moves to slot 1
        frame = mj.num_obs // history
        obs2, _, _ = mj.step(np.zeros(mj.num_actions))
        np.testing.assert_array_equal(obs2[frame:], obs[:-frame])
        assert not np.array_equal(obs2[:frame], obs[:frame])


@pytest.mark.parametrize(
    "obs", [{"obs": "deployable", "roller_sensor": True}, {"obs": "paper"}], ids=["deployable", "paper"]
)
def test_latency_delays_the_sensors_not_the_targets(cpu, obs):
    """obs_latency=1, one step from the same state under the same action in both simulators: the sensors (obs=paper:
    the Table III state) read as at the reset (one step late), the previous targets are the step's own (the
    controller holds them, never late)."""
    env = _env("PLS-R", obs_latency=1, **obs)
    mj, obs0 = _mirror(env)
    a = np.linspace(-0.5, 0.5, mj.num_actions)
    obs1, _, _ = mj.step(a)
    new = env.step(torch.as_tensor(a, dtype=torch.float32)[None])[0]["policy"][0].numpy()
    pt = env.obs_layout["prev_target"]
    sensors = np.ones(len(obs0), bool)
    sensors[pt] = False
    np.testing.assert_allclose(obs1[sensors], obs0[sensors], atol=1e-12)
    np.testing.assert_allclose(obs1[pt], mj.prev_target, atol=1e-12)
    assert np.abs(obs1[pt] - obs0[pt]).max() > 0.01
    np.testing.assert_allclose(new, obs1, atol=2e-6)  # the Newton env's kernel: the same reading


@pytest.mark.parametrize("foot_penalty", [0.0, 2.5])
def test_terminations_and_reward_match_the_kernels(cpu, foot_penalty):
    """Reason bits and reward of set states (free board: any pose and velocity of robot, board and roller), with
    and without env.foot_penalty."""
    env = _env("PLS-R", "none", foot_penalty=foot_penalty)
    assert env.cfg.foot_penalty == foot_penalty
    sc, lay = env.scene, env.scene.layout
    mj = S.MujocoBalanceEnv(env.cfg.to_dict())
    rng = np.random.default_rng(3)
    q0 = sc.joint_q()[0].copy()

    def quat(axis, deg):
        a = math.radians(deg) / 2
        return [*(np.asarray(axis, float) * math.sin(a)), math.cos(a)]

    cases = {
        "start": {},
        "torso_low": {"robot_dz": -0.3},
        "board_yaw": {"board_quat": quat([0, 0, 1], 6.0)},
        "board_ground": {"board_quat": quat([1, 0, 0], 30.0)},
        "body_ground": {"robot_quat": quat([0, 1, 0], 85.0), "robot_dz": -0.58},
        "foot_far": {"robot_dx": 0.1},
        "time_out": {"ep_len": 1000},
    }
    seen = 0
    for case, c in cases.items():
        q = q0.copy()
        q[lay.robot_root_coord + 0] += c.get("robot_dx", 0.0)
        q[lay.robot_root_coord + 2] += c.get("robot_dz", 0.0)
        if "robot_quat" in c:
            q[lay.robot_root_coord + 3 : lay.robot_root_coord + 7] = c["robot_quat"]
        if "board_quat" in c:
            q[lay.board_root_coord + 3 : lay.board_root_coord + 7] = c["board_quat"]
        q[lay.joint_coord] += rng.uniform(-0.02, 0.02, 23)
        qd = rng.uniform(-0.5, 0.5, lay.dofs_per_world)  # every body moves (COM velocity conversion)
        sc.write_state(q[None], qd[None])
        ep = c.get("ep_len", 5)
        env.ep_len.assign(np.array([ep], dtype=np.int32))
        env._launch_post()
        qpos, qvel = mjcf.state_from_newton(mj.model, mj.ids, sc)
        mj.set_state(qpos, qvel, np.zeros(mj.mode.num_controlled))
        reason = S.terminations(mj.data, mj.ids, ep, mj.cfg)
        r, terms = S.reward(mj.model, mj.data, mj.ids, reason, mj.cfg)
        assert reason == int(env.reason.numpy()[0]), case
        np.testing.assert_allclose(terms, env.terms.numpy()[0], rtol=1e-4, atol=1e-5, err_msg=case)
        assert r == pytest.approx(float(env.reward.numpy()[0]), rel=1e-4, abs=1e-5), case
        seen |= reason
        if case != "start":
            assert (
                reason
                & {"torso_low": 1, "board_ground": 2, "foot_far": 4, "board_yaw": 8, "body_ground": 16, "time_out": 32}[
                    case
                ]
            ), case
    assert seen == 63


def test_action_mapping_matches_the_kernel(cpu):
    env = _env("PLS-RP")
    rng = np.random.default_rng(0)
    for _ in range(3):
        a = rng.uniform(-1.5, 1.5, env.num_actions)  # beyond [-1, 1]: clipped
        env.step(torch.tensor(a, dtype=torch.float32).reshape(1, -1))
        target, prev = deploy.ActionMap(env.mode).targets(a)
        np.testing.assert_allclose(
            target, env.scene.control.joint_target_q.numpy()[env.scene.layout.joint_coord], atol=1e-6
        )
        if not int(env.done.numpy()[0]):
            np.testing.assert_allclose(prev, env.prev_target.numpy()[0], atol=1e-6)


def test_push_schedule_is_the_evaluation_one():
    """The one-episode (numpy) push this simulator uses equals the batched (torch) one of the Newton evaluation."""
    for kw in ({}, {"interval": 10, "duration": 3, "increment": 5.0}):
        p = PushSchedule(**kw)
        t = np.arange(0, 500)
        d = np.array([0.6, 0.8, 0.0])
        f = np.stack([p.force_at(int(k), d) for k in t])
        np.testing.assert_allclose(f, p.force(torch.tensor(t), torch.tensor(d).expand(len(t), 3)).numpy(), atol=1e-6)
        np.testing.assert_allclose([p.survived(int(k)) for k in t], p.survived(torch.tensor(t)).numpy())
    g = np.random.default_rng(0)
    h = np.stack([PushSchedule().draw(g) for _ in range(200)])
    assert np.allclose(np.linalg.norm(h, axis=1), 1) and (h[:, 2] == 0).all()


@pytest.mark.parametrize("duration_s", [1 / 60, 1 / 120, 0.004])
def test_push_acts_for_its_share_of_each_substep(duration_s, monkeypatch, cpu):
    """A push of ``duration_s`` from the start of the step (the reference protocol's 1/120 s is 1.5 of the 3
    substeps): the force in ``xfrc_applied`` per substep sums to the impulse F * duration_s, as in Newton's scene."""
    import mujoco

    mj, obs = _mirror(_env())
    seen = []
    real = mujoco.mj_step
    monkeypatch.setattr(
        mujoco, "mj_step", lambda m, d: (seen.append(d.xfrc_applied[mj.ids.torso, :3].copy()), real(m, d))
    )
    push = PushSchedule(protocol="reference", duration_s=duration_s)
    f = np.array([30.0, -60.0, 15.0])
    mj.step(np.zeros(mj.num_actions), f, push.coverage(0))
    dt = mj.opts.control_dt / mj.substeps
    assert len(seen) == mj.substeps
    np.testing.assert_allclose(np.sum(seen, 0) * dt, f * duration_s, atol=1e-9)
    assert (mj.data.xfrc_applied[mj.ids.torso] == 0).all()  # cleared after the step


# ---------------------------------------------------------------------------------------------------- two simulators
def _max_diff(a, b, layout):
    d = np.abs(a - b)
    return {k: float(d[s].max()) for k, s in layout.items()}


@pytest.mark.parametrize("board_attach", ["right_foot", "none"])
def test_early_steps_agree_with_newton(board_attach, cpu):
    """Same reset state, same open-loop actions: the observations of MuJoCo C and Newton (MuJoCo Warp) agree over the
    first steps (contacts between the foot, board and roller make them drift apart later; measured on this CPU:
    joint positions within ~4e-3 rad, body positions within ~1e-3 m, joint velocities within ~0.12 rad/s over
    5 steps)."""
    env = _env("PLS-R", board_attach)
    mj, obs = _mirror(env)
    lay = env.obs_layout
    d0 = _max_diff(obs, env.get_observations()["policy"][0].numpy(), lay)
    assert max(d0.values()) < 2e-6, d0
    vel = ("joint_vel", "root_ang_vel")
    for t in range(1, 6):
        a = 0.5 * np.sin(0.7 * t + np.arange(env.num_actions))
        on, rn, dn, _ = env.step(torch.tensor(a, dtype=torch.float32).reshape(1, -1))
        om, rm, reason = mj.step(a)
        assert not int(dn[0]) and not reason & (S.FAILURES | S.TIME_OUT)
        d = _max_diff(om, on["policy"][0].numpy(), lay)
        print(f"{board_attach} step {t}: " + ", ".join(f"{k} {v:.1e}" for k, v in d.items()))
        assert d["prev_target"] < 1e-6
        assert max(v for k, v in d.items() if k not in vel) < 1e-2, d
        assert d["joint_vel"] < 0.5 and d["root_ang_vel"] < 0.2, d
        assert abs(rm - float(rn[0])) < 0.3  # its board angular speed term follows the joint velocities


def test_robot_alone_on_the_ground_agrees_for_20_steps(cpu):
    """Without the board and roller (box and capsule contacts with the plane only) the two engines agree to float32
    precision under vigorous PD motion: same dynamics, PD, effort limits and contacts."""
    import mujoco

    from balance.mjcf import MjcfOptions, build_model
    from balance.scene import Scene, SceneConfig

    mode = get_mode("PLS-R")
    kp, kd = mode.gains()
    sc = Scene(SceneConfig(contents="robot"), 1, cpu)
    sc.set_gains(kp, kd)
    m = build_model(MjcfOptions.from_scene({"contents": "robot"}, kp, kd))
    d = mujoco.MjData(m)
    ids = mjcf.model_ids(m)
    lay = sc.layout
    rng = np.random.default_rng(0)
    q = sc.joint_q()[0].copy()
    q[lay.joint_coord] = np.clip(
        rng.uniform(-0.03, 0.03, 23), [j.lower for j in spec.REVOLUTE_JOINTS], [j.upper for j in spec.REVOLUTE_JOINTS]
    )
    qd = np.zeros(lay.dofs_per_world)
    qd[lay.joint_dof] = rng.uniform(-0.1, 0.1, 23)
    sc.write_state(q[None], qd[None])
    d.qpos[:], d.qvel[:] = mjcf.state_from_newton(m, ids, sc)
    tq = sc.control.joint_target_q.numpy()
    body = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, n) for n in spec.LINK_NAMES]
    worst = 0.0
    for t in range(1, 21):
        target, _ = deploy.ActionMap(mode).targets(0.6 * np.sin(0.3 * t + np.arange(mode.num_actions)))
        tq[lay.joint_coord] = target
        sc.control.joint_target_q.assign(tq.astype(np.float32))
        sc.step()
        d.ctrl[:] = target
        for _ in range(sc.cfg.substeps):
            mujoco.mj_step(m, d)
        S.refresh_kinematics(m, d)
        dq = np.abs(sc.joint_q()[0][lay.joint_coord] - d.qpos[ids.qadr]).max()
        dp = np.abs(sc.body_q()[0][[lay.body[n] for n in spec.LINK_NAMES], :3] - d.xpos[body]).max()
        worst = max(worst, dq, dp)
        assert dq < 1e-4 and dp < 1e-4, (t, dq, dp)
    print(f"robot alone, 20 steps: max joint / body position difference {worst:.1e}")


# ---------------------------------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def exported(tmp_path_factory, cpu):
    """The shared tiny run, exported by play.py into a folder of its own (its manifest names the checkpoint)."""
    from balance import player

    ckpt = tiny_run(tmp_path_factory.getbasetemp()) / "model_1.pt"
    out = tmp_path_factory.mktemp("sim2sim")
    player.run(ckpt, player.PlayConfig(episodes=0, tolerance_episodes=0, export=True, out_dir=str(out)))
    return ckpt, out / "exported"


def test_cli_end_to_end_on_an_exported_policy(exported, tmp_path):
    ckpt, exp = exported
    env = dict(
        os.environ, PYTHONPATH=str(ROOT), WARP_CACHE_PATH=os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warpcache"))
    )
    r = subprocess.run(
        [sys.executable, "-m", "balance.sim2sim", str(exp), "episodes=2", "tolerance_episodes=1"],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    lines = r.stdout.strip().splitlines()
    assert len(lines) == 1 and re.search(
        r"steps alive \d+\.\d ± \d+\.\d over 2 episodes; "
        r"tolerance \d+\.\d ± \d+\.\d N over 1 episodes",
        lines[0],
    ), r.stdout
    where = ckpt.parent / "sim2sim" / "model_1-episodes=2,tolerance_episodes=1"  # the checkpoint's, by settings
    assert lines[0].endswith(f"-> {where / 'sim2sim.json'}")
    data = json.loads((where / "sim2sim.json").read_text())
    assert data["mode"] == "PLS-RP" and data["board_attach"] == "right_foot" and data["seed"] == 3
    assert (where / data["checkpoint"]).resolve() == ckpt.resolve() and data["checkpoint_sha256"] == sha256(ckpt)
    assert (where / data["policy"]).resolve() == (exp / "policy.onnx").resolve() and not _absolute_paths(data)
    v, t = data["validation"], data["tolerance"]
    assert v["episodes"] == 2 and t["episodes"] == 1
    for x in (v["steps_mean"], v["steps_std"], v["reward_mean"], t["tolerance_mean"], t["tolerance_std"]):
        assert math.isfinite(x)
    assert 1 <= v["steps_mean"] <= 1000 and v["failures"] + v["time_outs"] + v["non_finite"] == 2


def test_run_dir_input_and_deterministic_seed(exported, tmp_path, capsys):
    ckpt, exp = exported
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(ckpt, run / "model_1.pt")
    shutil.copytree(exp, run / "exported" / "model_1")
    args = ["episodes=2", "tolerance_episodes=0", "seed=5"]
    assert S.main([str(run), *args]) == 0
    out = run / "sim2sim" / "model_1-episodes=2,tolerance_episodes=0,seed=5"
    first = json.loads((out / "sim2sim.json").read_text())
    capsys.readouterr()
    assert S.main([str(run / "model_1.pt"), *args, "progress_s=1e-9"]) == 0  # a line after each episode
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split(",")[0] for ln in lines[:2]] == ["validation: 1 of 2 episodes", "validation: 2 of 2 episodes"]
    assert all(re.fullmatch(r"validation: \d of 2 episodes, 0:\d\d elapsed", ln) for ln in lines[:2]), lines
    assert [p.name for p in (run / "sim2sim").iterdir()] == [out.name]  # progress_s names no folder
    again = json.loads((out / "sim2sim.json").read_text())
    assert first["validation"]["steps"] == again["validation"]["steps"] and first["seed"] == 5
    assert first["tolerance"] is None


def test_randomize_and_scene_options(exported, tmp_path):
    """randomize=true runs the episodes with the env's randomization (recorded, in the folder's name, and not the
    deterministic numbers); scene.<key>= changes the physics of the MuJoCo model (here the true roller)."""
    ckpt, exp = exported
    run = tmp_path / "run"
    run.mkdir()
    shutil.copy(ckpt, run / "model_1.pt")
    shutil.copytree(exp, run / "exported" / "model_1")
    args = ["episodes=3", "tolerance_episodes=0"]
    plain = S.run(run / "model_1.pt", S.parse_args(["x", *args])[1])
    rand = S.run(run / "model_1.pt", S.parse_args(["x", *args, "randomize=true"])[1])
    assert Path(rand["path"]).parent.name == "model_1-episodes=3,tolerance_episodes=0,randomize=true"
    assert rand["randomize"] is True and plain["randomize"] is False
    assert rand["validation"]["reward_mean"] != plain["validation"]["reward_mean"]
    true_roller = ["scene.roller_inertia_scale=1", "scene.roller_shape=cylinder"]
    res = S.run(run / "model_1.pt", S.parse_args(["x", *args, *true_roller])[1])
    assert res["scene_overrides"] == {"roller_inertia_scale": 1.0, "roller_shape": "cylinder"}
    assert res["validation"]["reward_mean"] != plain["validation"]["reward_mean"]
    cfg = S.env_config(
        S._config_from(ckpt)[0], 1000, True, scene={"roller_inertia_scale": 1.0, "roller_shape": "cylinder"}
    )
    env, nominal = S.MujocoBalanceEnv(cfg), S.MujocoBalanceEnv(S.env_config(S._config_from(ckpt)[0], 1000, True))
    r = env.ids.roller
    np.testing.assert_allclose(env.model.body_inertia[r], nominal.model.body_inertia[r] / 12.0, rtol=1e-6)


def test_what_git_keeps_of_an_export_runs_in_numpy(exported, tmp_path):
    """An export as git keeps it (manifest.json and policy.npz; git ignores *.onnx and *.pt) runs through the numpy
    runtime, with the episodes of the ONNX file's run; backend= picks the runtime (the file run, checked by its sha256
    when an output folder is written again)."""
    ckpt, exp = exported
    runs = {}
    for name, files in (
        ("full", ("manifest.json", "policy.npz", "policy.onnx")),
        ("kept", ("manifest.json", "policy.npz")),
    ):
        run = tmp_path / name
        (run / "exported" / "model_1").mkdir(parents=True)
        shutil.copy(ckpt, run / "model_1.pt")
        for f in files:
            shutil.copy(exp / f, run / "exported" / "model_1" / f)
        runs[name] = run
    args = ["episodes=3", "tolerance_episodes=1"]
    onnx = S.run(runs["full"] / "model_1.pt", S.parse_args(["x", *args])[1])
    npz = S.run(runs["kept"] / "model_1.pt", S.parse_args(["x", *args])[1])
    assert (onnx["backend"], npz["backend"]) == ("onnx", "numpy")
    assert npz["policy"] == "../../exported/model_1/policy.npz" and npz["policy_sha256"] == sha256(exp / "policy.npz")
    assert Path(npz["path"]).parent.name == "model_1-episodes=3,tolerance_episodes=1"  # auto: the default
    assert npz["validation"]["steps"] == onnx["validation"]["steps"]
    np.testing.assert_allclose(npz["validation"]["reward_mean"], onnx["validation"]["reward_mean"], rtol=1e-4)
    assert npz["tolerance"]["tolerances"] == onnx["tolerance"]["tolerances"]
    # backend= names the file, not the folder: numpy over the ONNX file's results is refused by the file's sha256
    with pytest.raises(S.UsageError, match=r"sim2sim.json holds the results of .*policy_sha256"):
        S.run(runs["full"] / "model_1.pt", S.parse_args(["x", *args, "backend=numpy"])[1])
    chosen = S.run(
        runs["full"] / "model_1.pt", S.parse_args(["x", *args, "backend=numpy", f"out_dir={tmp_path / 'n'}"])[1]
    )
    assert chosen["backend"] == "numpy" and chosen["policy"].endswith("policy.npz")
    assert chosen["validation"]["steps"] == npz["validation"]["steps"]
    assert S.run(runs["kept"] / "model_1.pt", S.parse_args(["x", *args, "backend=numpy"])[1])["backend"] == "numpy"


@pytest.mark.parametrize(
    "case",
    [
        "none",
        "missing",
        "no_policy",
        "unknown",
        "value",
        "protocol",
        "mode",
        "scene_key",
        "scene_value",
        "range_alone",
        "obs",
        "corrupt",
        "no_config",
        "bad_config",
        "tampered",
        "not_exported",
        "onnx_changed",
        "backend",
        "no_onnx",
    ],
)
def test_cli_bad_input(case, exported, tmp_path, capsys):
    ckpt, exp = exported
    lone = tmp_path / "lone"
    lone.mkdir()
    (lone / "policy.onnx").write_bytes((exp / "policy.onnx").read_bytes())
    npz_only = tmp_path / "npz_only"
    npz_only.mkdir()
    (npz_only / "policy.npz").write_bytes((exp / "policy.npz").read_bytes())
    bad = tmp_path / "bad"
    bad.mkdir()
    (bad / "policy.onnx").write_bytes(b"not onnx")
    (tmp_path / "other.yaml").write_text(
        "mode: PLS-R\nseed: 1\nboard_attach: right_foot\nreward: paper\n"
        "randomize: true\nmax_episode_length: 1000\ntime_out: true\n"
    )
    (tmp_path / "partial.yaml").write_text("mode: PLS-RP\n")
    run = tmp_path / "run"  # a run whose export's manifest lists another checkpoint's sha256
    (run / "exported").mkdir(parents=True)
    shutil.copy(ckpt, run / "model_1.pt")
    shutil.copytree(exp, run / "exported" / "model_1")
    man = json.loads((exp / "manifest.json").read_text())
    (run / "exported" / "model_1" / "manifest.json").write_text(json.dumps(dict(man, checkpoint_sha256="0" * 64)))
    shutil.copy(ckpt, run / "model_2.pt")  # a checkpoint of the run that was never exported
    changed = tmp_path / "changed"
    shutil.copytree(exp, changed)
    (changed / "policy.onnx").write_bytes((changed / "policy.onnx").read_bytes() + b"\0")
    args, pattern = {
        "none": ([], r"missing checkpoint"),
        "missing": ([tmp_path / "nope"], r"does not exist"),
        "no_policy": ([tmp_path], r"neither an exported policy"),
        "unknown": ([exp, "episods=3"], r"^error: unknown key 'episods'; did you mean episodes\?$"),
        "value": ([exp, "push_dir=up"], r"push_dir='up' is not allowed"),
        "protocol": ([exp, "push_protocol=isaac"], r"push_protocol='isaac' is not allowed; allowed: ours, reference"),
        "mode": ([exp, "mode=FA"], r"mode=FA does not match the run's mode PLS-RP"),
        "scene_key": ([exp, "scene.roller_mass=2"], r"unknown key 'scene.roller_mass'"),
        "scene_value": ([exp, "scene.roller_shape=ball"], r"roller_shape='ball' is not allowed"),
        "range_alone": (
            [exp, "roller_inertia_range=[1,12]"],
            r"roller_inertia_range=\[1.0, 12.0\] needs randomize=true",
        ),
        "obs": ([exp, f"config={tmp_path / 'other.yaml'}"], r"takes 66 observations but .* gives 60"),
        "corrupt": ([bad, f"config={tmp_path / 'other.yaml'}"], r"not a loadable ONNX model"),
        "no_config": ([lone], r"no run config found"),
        "bad_config": ([lone, f"config={tmp_path / 'partial.yaml'}"], r"not a training config.yaml"),
        "tampered": (
            [run / "model_1.pt"],
            r"the export .*model_1 is not of checkpoint .*model_1.pt \(its manifest "
            r"lists sha256 000000000000…, the checkpoint has [0-9a-f]{12}…\); export it again",
        ),
        "not_exported": (
            [run / "model_2.pt"],
            r"no exported policy of model_2.pt at .*exported/model_2 \(policy.onnx or policy.npz\); "
            r"export it first: python play.py .*model_2.pt export=true",
        ),
        "onnx_changed": ([changed], r"policy.onnx does not match its manifest"),
        "backend": ([exp, "backend=tflite"], r"backend='tflite' is not allowed; allowed: auto, onnx, numpy$"),
        "no_onnx": (
            [npz_only, "backend=onnx"],
            r"no policy.onnx at .*npz_only \(run its policy.npz with backend=numpy\)$",
        ),
    }[case]
    capsys.readouterr()
    assert S.main([str(a) for a in args]) == 2
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and re.search(pattern, errors[0]), err
    assert not list(tmp_path.rglob("sim2sim.json"))


def _absolute_paths(data) -> list:
    """Every string in a JSON value that starts with ``/``."""
    if isinstance(data, dict):
        return [p for v in data.values() for p in _absolute_paths(v)]
    if isinstance(data, list):
        return [p for v in data for p in _absolute_paths(v)]
    return [data] if isinstance(data, str) and data.startswith("/") else []


@pytest.fixture(scope="module")
def two_exports(tmp_path_factory, cpu):
    """A copy of the tiny run with both checkpoints exported by play.py's default layout, model_1 last."""
    from balance import player

    src = tiny_run(tmp_path_factory.getbasetemp())
    run = tmp_path_factory.mktemp("two") / "run"
    run.mkdir()
    for name in ("model_0.pt", "model_1.pt", "config.yaml"):
        shutil.copy(src / name, run / name)
    for name in ("model_0.pt", "model_1.pt"):
        res = player.run(run / name, player.PlayConfig(episodes=0, tolerance_episodes=0, export=True))
        assert res["path"] is None and res["export_dir"] == str(run / "exported" / name[:-3])
    return run


def test_each_checkpoint_has_its_own_export_and_manifest(two_exports):
    run = two_exports
    assert sorted(p.name for p in (run / "exported").iterdir()) == ["model_0", "model_1"]
    assert not (run / "eval").exists()  # an export alone evaluates nothing
    for it in (0, 1):
        folder = run / "exported" / f"model_{it}"
        man = json.loads((folder / "manifest.json").read_text())
        assert man["checkpoint"] == f"model_{it}.pt" and man["run_dir"] == "../.." and man["iteration"] == it
        assert man["checkpoint_sha256"] == sha256(run / f"model_{it}.pt")
        assert {k: v["sha256"] for k, v in man["files"].items()} == {
            n: sha256(folder / n) for n in ("policy.onnx", "policy.pt", "policy.npz")
        }
        assert man["observation"]["size"] == man["num_obs"] == 66 and not _absolute_paths(man)
        # the runtime reads it: the layout without a config.yaml, and the same layout as the run's config gives
        ctl = deploy.Controller.load(folder, backend="numpy")
        assert ctl.layout == deploy.ObservationLayout.from_config(
            torch.load(run / f"model_{it}.pt", weights_only=False)["infos"]["config"]
        )
    assert sha256(run / "model_0.pt") != sha256(run / "model_1.pt")


def test_sim2sim_runs_the_export_of_the_checkpoint_it_is_given(two_exports):
    """After model_1 was exported last, sim2sim of model_0 runs model_0's policy (its outputs are model_0's torch
    policy's, not model_1's) and says so; its Newton comparison is model_0's default-settings evaluation only."""
    from tensordict import TensorDict

    from balance import player

    run = two_exports
    opts = S.Sim2SimConfig(episodes=1, tolerance_episodes=0)
    r = S.resolve(run / "model_0.pt", opts)
    assert r["policy"] == run / "exported" / "model_0" / "policy.onnx" and r["backend"] == "onnx"
    assert r["newton_eval"] == run / "eval" / "model_0" / "eval.json"
    x = np.random.default_rng(0).normal(size=(4, 66)).astype(np.float32)
    onnx = deploy.OnnxPolicy(r["policy"])
    got = np.stack([onnx(row) for row in x])
    want = {}
    for it in (0, 1):
        ck = torch.load(run / f"model_{it}.pt", weights_only=False)
        actor = player.build_actor(ck["infos"]["config"], "cpu")
        actor.load_state_dict(ck["actor_state_dict"])
        with torch.inference_mode():
            want[it] = actor(TensorDict({"policy": torch.from_numpy(x)}, batch_size=[4])).numpy()
    np.testing.assert_allclose(got, want[0], atol=1e-4)
    assert np.abs(want[0] - want[1]).max() > 1e-3  # the two checkpoints' policies differ
    res = S.run(run / "model_0.pt", opts)
    out = run / "sim2sim" / "model_0-episodes=1,tolerance_episodes=0"
    data = json.loads((out / "sim2sim.json").read_text())
    assert res["path"] == str(out / "sim2sim.json") and data["checkpoint"] == "../../model_0.pt"
    assert data["policy"] == "../../exported/model_0/policy.onnx" and data["iteration"] == 0
    assert data["checkpoint_sha256"] == sha256(run / "model_0.pt") and not _absolute_paths(data)
    assert "newton_eval" not in data
    # the Newton numbers: the default-settings eval.json of the same checkpoint, never another checkpoint's
    ev = {
        "checkpoint_sha256": sha256(run / "model_0.pt"),
        "validation": {"episodes": 2048, "steps_mean": 990.0},
        "tolerance": {"episodes": 2048, "tolerance_mean": 80.0},
    }
    (run / "eval" / "model_0").mkdir(parents=True)
    (run / "eval" / "model_0" / "eval.json").write_text(json.dumps(ev))
    got = S.newton_eval(r["newton_eval"], sha256(run / "model_0.pt"), out)
    assert got["file"] == "../../eval/model_0/eval.json" and got["steps_mean"] == 990.0
    assert S.newton_eval(r["newton_eval"], sha256(run / "model_1.pt"), out) is None
