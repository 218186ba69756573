"""BalanceEnv through make_env on Warp's CPU device: sizes, resets, randomization, seeds, NaN guard, capture."""

import numpy as np
import pytest
import torch
from test_kernels import np_rot

from balance import make_env
from balance.modes import MODES

TABLE_V = {"FA": (93, 23), "FL": (54, 10), "PA": (93, 19), "PL": (54, 6), "PLS-R": (60, 8), "PLS-RP": (66, 10)}


@pytest.mark.parametrize("mode", MODES)
def test_table_v_sizes(cpu, mode):
    env = make_env(mode, num_envs=2, device=cpu, capture=False)
    obs = env.get_observations()
    assert (env.num_obs, env.num_actions) == TABLE_V[mode]
    assert obs["policy"].shape == (2, TABLE_V[mode][0])
    o, r, d, ex = env.step(torch.zeros(2, env.num_actions))
    assert o["policy"].shape == (2, TABLE_V[mode][0]) and r.shape == (2,) and d.shape == (2,)
    assert ex["time_outs"].shape == (2,) and torch.isfinite(o["policy"]).all()


def test_bad_mode_and_option_are_one_clear_error(cpu):
    with pytest.raises(ValueError, match="unknown control mode 'XX'; allowed: FA, FL, PA, PL, PLS-R, PLS-RP"):
        make_env("XX", num_envs=2, device=cpu)
    with pytest.raises(ValueError, match="unknown env setting"):
        make_env("FA", num_envs=2, device=cpu, rewrd="paper")
    with pytest.raises(ValueError, match="reward='x' is not allowed"):
        make_env("FA", num_envs=2, device=cpu, reward="x")


@pytest.fixture(scope="module")
def env4(cpu):
    return make_env("PLS-R", num_envs=4, device=cpu)


def test_step_returns_fresh_tensors_and_rsl_rl_shapes(env4):
    env = env4
    o1, r1, d1, ex1 = env.step(torch.zeros(4, env.num_actions))
    keep = o1["policy"].clone()
    o2, *_ = env.step(torch.ones(4, env.num_actions) * 0.5)
    assert torch.equal(o1["policy"], keep)  # the first step's tensors were not overwritten
    assert o2["policy"].data_ptr() != o1["policy"].data_ptr()
    assert d1.dtype == torch.long and ex1["time_outs"].dtype == torch.bool
    for k, v in ex1["log"].items():
        assert v.dim() == 0, k
    # rsl-rl may rebind episode_length_buf; the env must follow the new tensor
    env.episode_length_buf = torch.full((4,), 500, dtype=torch.long)
    env.step(torch.zeros(4, env.num_actions))
    lens = env.episode_length_buf
    assert ((lens == 501) | (lens == 0)).all()


def test_paper_latency_the_actor_reads_the_state_of_the_step_before(cpu):
    """obs=paper env.obs_latency=1: the actor's observation is the critic's of the step before, but for its own
    previous targets (current) and in a world just reset (its fresh state); the critic's is current."""
    env = make_env("PLS-RP", 4, device=cpu, seed=3, obs_latency=1)
    gen = torch.Generator().manual_seed(1)
    o = env.get_observations()
    assert torch.equal(o["policy"], o["critic"])  # every world just reset
    targets = torch.zeros(env.num_obs, dtype=torch.bool)
    targets[env.obs_layout["prev_target"]] = True
    resets = 0
    for _ in range(80):
        before = o["critic"]
        o, _, done, _ = env.step(2 * torch.rand(4, env.num_actions, generator=gen) - 1)
        now = targets[None, :] | (done[:, None] == 1)
        torch.testing.assert_close(o["policy"], torch.where(now, o["critic"], before), rtol=0, atol=0)
        resets += int(done.sum())
    assert resets > 0 and not torch.equal(o["policy"], o["critic"])


def test_paper_sensor_noise_the_actor_reads_its_sensed_terms_noisy(cpu):
    """obs=paper env.sensor_noise=true: the actor's Table III state differs from the critic's (exact) in the terms
    an on-board sensor reads (balance.task.PAPER_SENSORS) and nowhere else, the roller position along the board's
    long axis; a fresh draw every step. Without noise or latency the actor reads the critic's tensor."""
    from balance import task

    assert not make_env("PLS-R", 2, device=cpu).paper_actor
    env = make_env("PLS-R", 8, device=cpu, seed=3, sensor_noise=True, sensor_noise_std={"roller_offset": 0.01})
    assert env.paper_actor
    lay, b = env.obs_layout, env.scene.layout.body
    sensed = torch.zeros(env.num_obs, dtype=torch.bool)
    for name in task.PAPER_SENSORS:
        sensed[lay[name]] = True
    o = env.get_observations()
    previous = None
    for _ in range(3):
        d = o["policy"] - o["critic"]
        assert (d[:, ~sensed] == 0).all() and (d[:, sensed] != 0).all()
        q = env.scene.state_0.body_q.numpy().reshape(8, -1, 7)[:, b["board"], 3:]
        axis = torch.from_numpy(np_rot(q)[:, :, 1]).float()
        along = (d[:, lay["roller_pos"]] * axis).sum(1)
        torch.testing.assert_close(d[:, lay["roller_pos"]], along[:, None] * axis, atol=1e-5, rtol=0)
        assert 0.001 < along.abs().max() < 0.06  # std 0.01 m
        assert previous is None or not torch.equal(d, previous)
        previous = d
        o, *_ = env.step(torch.zeros(8, env.num_actions))


def test_masked_reset_changes_exactly_the_masked_worlds(cpu):
    env = make_env("PLS-R", num_envs=4, device=cpu, capture=False)
    for _ in range(10):
        env.step(torch.zeros(4, env.num_actions))
    sc = env.scene
    q_before = sc.joint_q().copy()
    ke_before = sc.model.joint_target_ke.numpy().copy()
    mask = np.array([0, 1, 0, 1], np.int32)
    import warp as wp

    env._launch_reset(wp.array(mask, dtype=int, device=cpu))
    q_after = sc.joint_q()
    np.testing.assert_array_equal(q_after[[0, 2]], q_before[[0, 2]])
    assert not np.allclose(q_after[[1, 3]], q_before[[1, 3]])
    lay = sc.layout
    # reset worlds: initial root poses, joints = 0 + U(+-0.03) clamped to the limits, velocities U(+-0.1)
    default = env.default_q.numpy()
    for w in (1, 3):
        joints = q_after[w, lay.joint_coord]
        assert np.abs(joints - default[lay.joint_coord]).max() <= 0.03 + 1e-6
        other = np.setdiff1d(np.arange(lay.coords_per_world), lay.joint_coord)
        np.testing.assert_allclose(q_after[w, other], default[other], atol=1e-6)
    qd = sc.state_0.joint_qd.numpy().reshape(4, -1)
    assert np.abs(qd[[1, 3]][:, lay.joint_dof]).max() <= 0.1 + 1e-6
    assert np.abs(qd[[1, 3]][:, lay.joint_dof]).max() > 0.0
    ke = sc.model.joint_target_ke.numpy().reshape(4, -1)
    np.testing.assert_array_equal(ke[[0, 2]], ke_before.reshape(4, -1)[[0, 2]])
    assert not np.allclose(ke[[1, 3]], ke_before.reshape(4, -1)[[1, 3]])


def test_randomized_masses_and_gains_in_range_and_per_world(cpu):
    env = make_env("PLS-R", num_envs=6, device=cpu, capture=False)
    sc, lay = env.scene, env.scene.layout
    s = env.mass_scale.numpy()
    rand = np.zeros(lay.bodies_per_world, bool)
    rand[lay.robot_bodies] = True
    rand[lay.body["board"]] = True
    assert (s[:, rand] >= 0.85).all() and (s[:, rand] <= 1.15).all()
    assert (s[:, ~rand] == 1.0).all()  # the roller is not randomized
    assert len(np.unique(s[:, lay.body["torso_link"]])) == 6
    mass = sc.model.body_mass.numpy().reshape(6, -1)
    base = make_env("PLS-R", num_envs=1, device=cpu, capture=False, randomize=False).scene.model.body_mass.numpy()
    np.testing.assert_allclose(mass, base[None] * s, rtol=1e-5)
    kp, kd = env.mode.gains()
    ke = sc.model.joint_target_ke.numpy().reshape(6, -1)[:, lay.joint_dof] / kp
    kdv = sc.model.joint_target_kd.numpy().reshape(6, -1)[:, lay.joint_dof] / kd
    assert (ke >= 0.75 - 1e-6).all() and (ke <= 1.25 + 1e-6).all() and ke.std() > 0.05
    assert (kdv >= 0.9 - 1e-6).all() and (kdv <= 1.1 + 1e-6).all()
    assert len(np.unique(ke[:, 0])) == 6


def test_roller_inertia_range_scales_the_roller_per_world(cpu):
    """env.roller_inertia_range: the roller's inertia (not its mass) at U[lo, hi] x the scene's, one draw per world
    at start-up, in MuJoCo Warp's model too; the masses drawn before it are the default range's (the gains, drawn
    after, are not)."""
    kw = dict(num_envs=6, device=cpu, capture=False, scene={"roller_inertia_scale": 1.0})
    env = make_env("PLS-R", roller_inertia_range=(1.0, 12.0), **kw)
    plain = make_env("PLS-R", **kw)
    lay, r = env.scene.layout, env.scene.layout.body["roller"]
    s = env.roller_inertia_scale.numpy()
    assert ((s >= 1.0) & (s <= 12.0)).all() and len(np.unique(s)) == 6
    assert (plain.roller_inertia_scale.numpy() == 1.0).all()
    ine = env.scene.model.body_inertia.numpy().reshape(6, lay.bodies_per_world, 3, 3)[:, r]
    base = plain.scene.model.body_inertia.numpy().reshape(6, lay.bodies_per_world, 3, 3)[:, r]
    np.testing.assert_allclose(ine, base * s[:, None, None], rtol=1e-5)
    import mujoco

    nm = env.scene.solver.mj_model
    k = [i for i in range(nm.nbody) if mujoco.mj_id2name(nm, mujoco.mjtObj.mjOBJ_BODY, i).endswith("Roller")]
    mjw = env.scene.solver.mjw_model.body_inertia.numpy()[:, k[0]]  # (worlds, 3): principal moments
    assert len(k) == 1
    np.testing.assert_allclose(np.sort(mjw, axis=1), np.sort(np.linalg.eigvalsh(ine), axis=1), rtol=1e-4)
    np.testing.assert_array_equal(env.mass_scale.numpy(), plain.mass_scale.numpy())
    np.testing.assert_array_equal(env.scene.model.body_mass.numpy(), plain.scene.model.body_mass.numpy())
    off = make_env("PLS-R", roller_inertia_range=(1.0, 12.0), randomize=False, **kw)
    assert (off.roller_inertia_scale.numpy() == 1.0).all()


def test_randomization_off_gives_identical_worlds(cpu):
    env = make_env("PLS-R", num_envs=3, device=cpu, randomize=False, joint_pos_noise=0.0, joint_vel_noise=0.0)
    sc = env.scene
    for arr in (sc.model.body_mass, sc.model.joint_target_ke, sc.model.joint_target_kd):
        a = arr.numpy().reshape(3, -1)
        assert (a == a[0]).all()
    for _ in range(20):
        o, *_ = env.step(torch.full((3, env.num_actions), 0.2))
    q = sc.joint_q()
    np.testing.assert_array_equal(q, np.broadcast_to(q[0], q.shape))
    assert torch.equal(o["policy"], o["policy"][:1].expand(3, -1))


def _rollout(cpu, seed, steps=50, capture=True):
    env = make_env("PLS-R", num_envs=3, device=cpu, seed=seed, capture=capture)
    g = torch.Generator().manual_seed(0)
    out = []
    for _ in range(steps):
        o, r, d, _ = env.step(torch.rand(3, env.num_actions, generator=g) * 2 - 1)
        out.append(torch.cat([o["policy"].flatten(), r, d.float()]))
    return torch.stack(out)


def test_same_seed_same_rollout_different_seed_different(cpu):
    a, b, c = _rollout(cpu, 1), _rollout(cpu, 1), _rollout(cpu, 2)
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)


def test_eager_and_captured_steps_identical(cpu):
    assert torch.equal(_rollout(cpu, 3, steps=30, capture=True), _rollout(cpu, 3, steps=30, capture=False))


def test_nan_world_is_reset_and_counted_others_untouched(cpu):
    a = make_env("PLS-R", num_envs=3, device=cpu, seed=5)
    b = make_env("PLS-R", num_envs=3, device=cpu, seed=5)
    act = torch.zeros(3, a.num_actions)
    for _ in range(5):
        a.step(act)
        b.step(act)
    q = b.scene.state_0.joint_q.numpy().reshape(3, -1)
    q[1, 10] = np.nan
    b.scene.state_0.joint_q.assign(q.reshape(-1))
    oa, ra, da, _ = a.step(act)
    ob, rb, db, exb = b.step(act)
    assert torch.isfinite(ob["policy"]).all() and torch.isfinite(rb).all()
    assert db[1] == 1 and exb["time_outs"][1]  # ended as a truncation, not a failure
    assert exb["log"]["Episode_Termination/non_finite"] == 1
    assert b.termination_counts()["non_finite"] == 1
    assert b.episode_length_buf[1] == 0
    b.scene.check_capacity()  # the non-finite step flagged no buffer overflow (its world had no contacts)
    for w in (0, 2):
        assert torch.equal(oa["policy"][w], ob["policy"][w])
    assert np.isfinite(b.scene.joint_q()).all()
    for _ in range(3):
        ob, rb, *_ = b.step(act)
    assert torch.isfinite(ob["policy"]).all()


def test_time_out_after_1000_steps_is_reported_as_time_out(cpu):
    env = make_env("PLS-R", num_envs=2, device=cpu, max_episode_length=3, randomize=False)
    act = torch.zeros(2, env.num_actions)
    for _ in range(2):
        _, _, d, ex = env.step(act)
        assert not d.any()
    _, r, d, ex = env.step(act)
    assert d.all() and ex["time_outs"].all() and (r > -1).all()
    assert env.termination_counts()["time_out"] == 2


_PRELOAD_PROBE = """
import sys, json, torch, warp as wp
wp.config.log_level = wp.LOG_WARNING
from balance import make_env
env = make_env("PLS-R", num_envs=2, device="cpu")
for _ in range(3):
    env.step(torch.zeros(2, env.num_actions))
from warp._src.context import user_modules
dev = wp.get_device("cpu").context
loaded = {n: [e.module_hash.hex() for (ctx, _), e in m.execs.items() if ctx == dev] for n, m in user_modules.items()}
named = sorted(n for n, e in loaded.items() if e and n in sys.modules)
pre = {n: [h.hex() for h in hs] for n, hs in env.scene.preloaded.items()}
print(json.dumps({"named": named, "preloaded": pre, "execs": {n: loaded[n] for n in pre}}))
"""


def test_preload_compiles_exactly_the_named_modules_a_step_loads(cpu):
    """Scene.preload's list is the set of named (non-procedural) Warp modules an env step runs, each compiled
    once, before the first launch: a module missing from the list compiles serially again, one too many is
    compiled for nothing, a hash that changes after the preload would compile it twice. In a fresh process, so
    that the other tests' modules do not count."""
    import json
    import os
    import subprocess
    import sys

    from balance.env import TASK_MODULES
    from balance.scene import PHYSICS_MODULES

    out = subprocess.run(
        [sys.executable, "-c", _PRELOAD_PROBE], capture_output=True, text=True, env=os.environ, timeout=900
    )
    assert out.returncode == 0, out.stderr[-2000:]
    r = json.loads(out.stdout.strip().splitlines()[-1])
    assert r["named"] == sorted(PHYSICS_MODULES + TASK_MODULES)
    assert set(r["preloaded"]) == set(PHYSICS_MODULES + TASK_MODULES)
    for name, h in r["preloaded"].items():
        assert len(h) == 1 and r["execs"][name] == h, name  # one variant on the device, the one preloaded


@pytest.mark.parametrize(
    "overrides",
    [
        {},
        {"obs_latency": 1},
        {"sensor_noise": True, "obs_latency": 1},
        {"mode": "PLS-R", "obs": "deployable", "sensor_noise": True, "obs_latency": 1, "roller_sensor": True},
    ],
    ids=["paper", "paper-late", "paper-noisy-late", "deployable-noisy-late"],
)
def test_a_loaded_world_state_continues_exactly(cpu, overrides):
    """world_state after 50 steps (resets, randomized gains, noisy late sensors included), loaded into a fresh env of
    the same config that took other steps before: the next 50 steps are those of the original env. Without the load
    they are not (the control)."""
    kw = {"mode": "PLS-RP", "num_envs": 4, "device": cpu, "seed": 7, **overrides}
    gen = torch.Generator().manual_seed(0)
    a = make_env(**kw)
    actions = [2 * torch.rand(4, a.num_actions, generator=gen) - 1 for _ in range(100)]

    def run(env, steps):
        out = []
        for t in steps:
            o, r, d, _ = env.step(actions[t])
            out.append(torch.cat([o["policy"].flatten(), o["critic"].flatten(), r, d.float()]))
        return torch.stack(out)

    run(a, range(50))
    assert a.termination_counts() != dict.fromkeys(a.termination_counts(), 0)  # resets happened
    state = a.world_state()
    for rows in (slice(1, 3), slice(0, 4, 2)):  # a block of worlds (a seed's) is those rows of the whole
        part = a.world_state(rows)
        assert set(part) == set(state) and all(np.array_equal(part[k], state[k][rows]) for k in state)
    expected = run(a, range(50, 100))
    b = make_env(**kw)
    run(b, range(7))
    control = run(b, range(50, 100))
    assert not torch.equal(control, expected)
    b = make_env(**kw)
    run(b, range(7))
    b.load_world_state(state)
    assert torch.equal(run(b, range(50, 100)), expected)


def test_a_world_state_of_another_config_is_refused_whole(cpu):
    a = make_env("PLS-RP", num_envs=4, device=cpu)
    b = make_env("PLS-RP", num_envs=2, device=cpu)
    before = b.world_state()
    with pytest.raises(ValueError, match=r"the saved world state's joint_q is \[4, 37\], this env's \[2, 37\]"):
        b.load_world_state(a.world_state())
    after = b.world_state()
    assert all(np.array_equal(before[k], after[k]) for k in before)  # nothing was changed
    with pytest.raises(ValueError, match="lacks"):
        b.load_world_state({k: v for k, v in before.items() if k != "rng"})


def test_feet_only_contacts_leave_a_1000_step_rollout_identical(cpu):
    """``scene.robot_contacts=feet`` drops the contact pairs of every robot shape but the feet (71 -> 8 per world);
    none of them ever touches before its episode ends, so 1000 steps of random actions, with the falls and resets
    they bring, are the same to the bit (control: the pairs are gone, and the rollout ends episodes)."""
    envs = {
        rc: make_env("PLS-R", num_envs=8, device=cpu, seed=11, scene={"robot_contacts": rc}) for rc in ("all", "feet")
    }

    def pairs(env):
        m, mw = env.scene.solver.mj_model, env.scene.solver.mjw_model
        gp = mw.nxn_geom_pair_filtered
        gp = gp.numpy() if hasattr(gp, "numpy") else gp
        link = [n.split("/")[-2] if "/" in n else "ground" for n in (m.geom(g).name for g in range(m.ngeom))]
        return {tuple(sorted((link[a], link[b]))) for a, b in gp}

    feet_pairs = pairs(envs["feet"])
    assert len(pairs(envs["all"])) == 71 and len(feet_pairs) == 8
    assert all({"l_foot_link", "r_foot_link", "Board", "Roller"} & set(p) for p in feet_pairs)
    gen = torch.Generator().manual_seed(0)
    dones = 0
    for step in range(1000):
        a = torch.rand(8, envs["all"].num_actions, generator=gen) * 2 - 1
        (oa, ra, da, _), (of, rf, df, _) = (envs[rc].step(a) for rc in ("all", "feet"))
        assert torch.equal(oa["policy"], of["policy"]) and torch.equal(ra, rf) and torch.equal(da, df), step
        dones += int(da.sum())
    assert dones >= 50, dones
    assert np.array_equal(envs["all"].scene.joint_q(), envs["feet"].scene.joint_q())
