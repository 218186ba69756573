"""Each env kernel against an independent numpy reference on random inputs (Warp CPU device)."""

import math

import _kernel_calls as calls
import numpy as np
import pytest
import warp as wp

from balance import kernels as K
from balance import make_env
from balance import robot_spec as spec
from balance.modes import MODES, get_mode

LIMITS = {j.name: (j.lower, j.upper) for j in spec.REVOLUTE_JOINTS}


# ------------------------------------------------------------------ independent numpy references
def np_rot(q):
    """(.., 4) quaternions (x, y, z, w) -> (.., 3, 3)."""
    x, y, z, w = np.moveaxis(np.asarray(q, dtype=np.float64), -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


def np_euler(q):
    """roll, pitch, yaw of R = Rz(yaw) Ry(pitch) Rx(roll), read off the rotation matrix."""
    r = np_rot(q)
    return np.stack(
        [
            np.arctan2(r[..., 2, 1], r[..., 2, 2]),
            -np.arcsin(np.clip(r[..., 2, 0], -1, 1)),
            np.arctan2(r[..., 1, 0], r[..., 0, 0]),
        ],
        -1,
    )


def np_apply(tf, p):
    return tf[..., :3] + np.einsum("...ij,...j->...i", np_rot(tf[..., 3:]), p)


def ref_targets(mode_name, actions):
    """Paper §II-C: free joints span their limits, parallel legs hip = ankle = theta, knee = -2 theta."""
    mode = get_mode(mode_name)
    scheme, names = mode.scheme, mode.controlled
    a = np.clip(actions, -1, 1)
    out = np.zeros((len(a), len(names)))
    act_names = [n for n in names if not (scheme == "parallel" and ("knee" in n or "ankle_pitch" in n))]
    for i, n in enumerate(names):
        if scheme == "parallel" and ("knee" in n or "ankle_pitch" in n):
            theta = math.pi / 8 * (1 + a[:, act_names.index(n[0] + "_hip_pitch_joint")])
            out[:, i] = -2 * theta if "knee" in n else theta
        else:
            lo, hi = LIMITS[n]
            out[:, i] = (lo + hi) / 2 + a[:, act_names.index(n)] * (hi - lo) / 2
    return out, act_names


@pytest.fixture(scope="module")
def env(cpu):
    return make_env("PLS-RP", num_envs=3, device=cpu, capture=False)


def random_quats(rng, n):
    q = rng.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


# ------------------------------------------------------------------ action mapping
@pytest.mark.parametrize("mode_name", MODES)
def test_map_actions_matches_reference(cpu, mode_name):
    mode = get_mode(mode_name)
    rng = np.random.default_rng(1)
    n, coords = 5, 40
    joint_coord = rng.permutation(np.arange(3, coords))[:23].astype(np.int32)  # any layout
    acts = rng.uniform(-1.5, 1.5, size=(n, mode.num_actions)).astype(np.float32)
    lower = np.array([j.lower for j in spec.REVOLUTE_JOINTS], dtype=np.float32)
    upper = np.array([j.upper for j in spec.REVOLUTE_JOINTS], dtype=np.float32)
    tqn, prev = calls.map_actions(cpu, acts, mode, joint_coord, lower, upper, coords)
    expect, act_names = ref_targets(mode_name, acts)
    assert tuple(act_names) == mode.actions
    np.testing.assert_allclose(prev, expect, atol=1e-5)
    for i, name in enumerate(mode.controlled):
        j = spec.JOINT_NAMES.index(name)
        np.testing.assert_allclose(tqn[:, joint_coord[j]], np.clip(expect[:, i], *LIMITS[name]), atol=1e-5)
    for name in set(spec.JOINT_NAMES) - set(mode.controlled):
        np.testing.assert_allclose(tqn[:, joint_coord[spec.JOINT_NAMES.index(name)]], 0.0)


def test_action_noise_statistics(cpu):
    mode = get_mode("FA")
    n = 4000
    big = np.full(23, 1e3, dtype=np.float32)
    one, zero = np.ones(23), np.zeros(23)
    _, noise = calls.map_actions(
        cpu,
        np.zeros((n, 23)),
        mode,
        np.arange(23),
        -big,
        big,
        23,
        noise_std=0.003,
        ctrl_weight=one,
        ctrl_scale=one,
        ctrl_mid=zero,
        held_joint=[],
        held_target=[],
    )  # targets = the noise alone
    assert abs(noise.mean()) < 2e-4
    assert noise.std() == pytest.approx(0.003, rel=0.05)


# ------------------------------------------------------------------ randomization
def test_scale_inertia_matches_reference(cpu):
    """One body's inertia per world times U[lo, hi] (the factor written out), its inverse recomputed, every other
    body and the draws' spread as a uniform's."""
    rng = np.random.default_rng(7)
    n, per, body, lo, hi = 2000, 5, 3, 0.5, 4.0
    a = rng.normal(size=(n * per, 3, 3))
    inertia = (a @ np.swapaxes(a, 1, 2) + 0.1 * np.eye(3)).astype(np.float32)  # symmetric positive definite
    ine = wp.array(inertia, dtype=wp.mat33, device=cpu)
    inv = wp.array(np.zeros_like(inertia), dtype=wp.mat33, device=cpu)
    scale = wp.zeros(n, dtype=float, device=cpu)
    seeds = wp.array(np.arange(1, n + 1, dtype=np.uint32), dtype=wp.uint32, device=cpu)
    wp.launch(K.scale_inertia, dim=n, device=cpu, inputs=[seeds, body, lo, hi, per], outputs=[ine, inv, scale])
    s = scale.numpy()
    assert ((s >= lo) & (s <= hi)).all() and s.mean() == pytest.approx((lo + hi) / 2, rel=0.03)
    ref = inertia.reshape(n, per, 3, 3).astype(np.float64)
    ref[:, body] *= s[:, None, None]
    out = ine.numpy().reshape(n, per, 3, 3)
    np.testing.assert_allclose(out, ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(inv.numpy().reshape(n, per, 3, 3)[:, body], np.linalg.inv(ref[:, body]), rtol=2e-4)
    assert not inv.numpy().reshape(n, per, 3, 3)[:, [0, 1, 2, 4]].any()  # only the scaled body's inverse is written
    assert (seeds.numpy() != np.arange(1, n + 1)).all()  # the streams advanced


# ------------------------------------------------------------------ a random but valid state
def random_state(env, seed):
    rng = np.random.default_rng(seed)
    lay, n = env.scene.layout, env.num_envs
    bq = np.zeros((n, lay.bodies_per_world, 7), np.float32)
    bq[..., :3] = rng.uniform(-0.5, 0.8, size=(n, lay.bodies_per_world, 3))
    bq[..., 3:] = random_quats(rng, n * lay.bodies_per_world).reshape(n, -1, 4)
    bqd = rng.normal(size=(n, lay.bodies_per_world, 6)).astype(np.float32)
    jq = rng.normal(size=(n, lay.coords_per_world)).astype(np.float32)
    jqd = rng.normal(size=(n, lay.dofs_per_world)).astype(np.float32)
    prev = rng.normal(size=(n, env.mode.num_controlled)).astype(np.float32)
    return bq, bqd, jq, jqd, prev


def test_observations_match_reference(env, cpu):
    bq, bqd, jq, jqd, prev = random_state(env, 2)
    lay, b = env.scene.layout, env.scene.layout.body
    o = calls.paper_observations(env, cpu, (bq, bqd, jq, jqd, prev))
    L = env.obs_layout
    ctrl = env.mode.ctrl_joint
    np.testing.assert_allclose(o[:, L["joint_pos"]], jq[:, lay.joint_coord[ctrl]], atol=1e-6)
    np.testing.assert_allclose(o[:, L["joint_vel"]], jqd[:, lay.joint_dof[ctrl]], atol=1e-6)
    np.testing.assert_allclose(o[:, L["prev_target"]], prev, atol=1e-6)
    torso, lf, rf, board, roller = (
        bq[:, b[k]] for k in ("torso_link", "l_foot_link", "r_foot_link", "board", "roller")
    )
    np.testing.assert_allclose(o[:, L["root_ang_vel"]], bqd[:, b["torso_link"], 3:], atol=1e-6)
    e = np_euler(torso[:, 3:])
    d = np.angle(np.exp(1j * (o[:, L["root_euler"]] - e)))  # equal modulo 2 pi
    np.testing.assert_allclose(d, 0, atol=2e-4)
    assert (np.abs(o[:, L["root_euler"]]) <= math.pi + 1e-6).all()
    np.testing.assert_allclose(o[:, L["root_pos"]], torso[:, :3], atol=1e-6)
    np.testing.assert_allclose(o[:, L["l_foot_rel"]], lf[:, :3] - torso[:, :3], atol=1e-6)
    np.testing.assert_allclose(o[:, L["r_foot_rel"]], rf[:, :3] - torso[:, :3], atol=1e-6)
    ideal = np_apply(board, np.array(spec.IDEAL_LEFT_FOOT_IN_BOARD))
    np.testing.assert_allclose(o[:, L["l_foot_dist"]][:, 0], np.linalg.norm(lf[:, :3] - ideal, axis=1), atol=1e-5)
    np.testing.assert_allclose(o[:, L["up_proj"]][:, 0], np_rot(torso[:, 3:])[:, 2, 2], atol=1e-5)
    np.testing.assert_allclose(o[:, L["board_pos"]], board[:, :3], atol=1e-6)
    np.testing.assert_allclose(o[:, L["board_angle"]][:, 0], np_euler(board[:, 3:])[:, 0], atol=2e-4)
    np.testing.assert_allclose(o[:, L["roller_pos"]], roller[:, :3], atol=1e-6)


@pytest.mark.parametrize("mode_name", ["PLS-R", "FA"])
def test_paper_actor_latency_matches_reference(cpu, mode_name):
    """One step of latency on the Table III state (obs=paper env.obs_latency=1), random observations, held rows
    and resets, no noise: the entries of the step before but the previous targets; a reset world's own; held <-
    current."""
    n = get_mode(mode_name).num_controlled
    rng = np.random.default_rng(11)
    worlds, size = 64, 3 * n + 24
    obs, held = rng.normal(size=(2, worlds, size)).astype(np.float32)
    reset = rng.integers(0, 2, worlds)
    targets = K.obs_layout(n)["prev_target"]
    late, held2 = calls.paper_actor_observations(cpu, obs, held, reset, targets)
    current = np.zeros(size, bool)
    current[targets] = True
    want = np.where(current[None, :] | (reset[:, None] == 1), obs, held)
    np.testing.assert_array_equal(late, want)
    np.testing.assert_array_equal(held2, obs)
    assert 0 < reset.sum() < worlds and not np.array_equal(late, obs)
    now, _ = calls.paper_actor_observations(cpu, obs, held, reset, targets, latency=0)
    np.testing.assert_array_equal(now, obs)  # neither latency nor noise: the state itself


@pytest.mark.parametrize("latency", [0, 1])
def test_paper_actor_noise_statistics(cpu, latency):
    """obs=paper env.sensor_noise=true: one state in 4000 worlds, each with its own board pose. The entries
    balance.task.PAPER_SENSORS names carry noise of their sensor's std (mean ~0, std within 6 %; 4000 draws give
    ~1.1 % of sampling error), the roller position's one draw along the board's long (y) axis, every other entry
    none; with latency the actor reads the held (noisy) reading of the step before and holds the new one."""
    from balance import task

    n, worlds = 12, 4000
    terms = task.frame_terms(n)
    lay = K.obs_layout(n)
    std = np.array(task.noise_vector(terms, "paper"))
    rng = np.random.default_rng(5)
    obs = np.repeat(rng.normal(size=(1, 3 * n + 24)), worlds, axis=0).astype(np.float32)
    held = rng.normal(size=obs.shape).astype(np.float32)
    board_q = np.concatenate([rng.normal(size=(worlds, 3)), random_quats(rng, worlds)], axis=1)
    roller = lay["roller_pos"]
    args = dict(noise=std, board_q=board_q, roller_begin=roller.start, latency=latency)
    actor, held2 = calls.paper_actor_observations(cpu, obs, held, np.zeros(worlds), lay["prev_target"], **args)
    d = held2 - obs  # the noise of this step's reading
    if latency:
        keep = np.ones(obs.shape[1], bool)
        keep[lay["prev_target"]] = False
        np.testing.assert_array_equal(actor[:, keep], held[:, keep])  # the step before's reading
        np.testing.assert_array_equal(actor[:, ~keep], obs[:, ~keep])  # its own previous targets, current
    else:
        np.testing.assert_array_equal(actor, held2)
    noisy = std > 0
    noisy[roller] = False
    assert set(task.PAPER_SENSORS) == {k for k, sl in lay.items() if std[sl].any()}
    np.testing.assert_array_equal(d[:, std == 0], 0.0)  # the terms no sensor reads stay exact
    np.testing.assert_allclose(d[:, noisy].std(0), std[noisy], rtol=0.06)
    assert (np.abs(d[:, noisy].mean(0)) < 0.1 * std[noisy]).all()  # ~6 standard errors
    axis = np.einsum("nij,j->ni", np_rot(board_q[:, 3:]), [0.0, 1.0, 0.0])  # the board's long axis, world frame
    along = np.einsum("ni,ni->n", d[:, roller], axis)
    np.testing.assert_allclose(d[:, roller], along[:, None] * axis, atol=1e-6)  # along that axis only
    assert along.std() == pytest.approx(task.SENSOR_NOISE_STD["roller_offset"], rel=0.06)
    assert abs(along.mean()) < 0.1 * along.std()


@pytest.mark.parametrize("foot_penalty", [0.0, 3.5])
@pytest.mark.parametrize("variant", ["paper", "reference"])
def test_rewards_match_reference(env, cpu, variant, foot_penalty):
    """compute_rewards against numpy on random states: the four terms of either variant (with env.foot_penalty's
    -k D in the foot term), a failure step's reward replaced, a non-finite world's zeroed."""
    bq, bqd, *_ = random_state(env, 3)
    n, lay = env.num_envs, env.scene.layout
    b = lay.body
    bq[:, b["torso_link"], 3:] = random_quats(np.random.default_rng(4), n) * [0.3, 0.3, 0.3, 1]
    bq[:, b["torso_link"], 3:] /= np.linalg.norm(bq[:, b["torso_link"], 3:], axis=1, keepdims=True)
    failed = np.array([0, 1, 0], np.int32)
    reason = np.array([0, 1, 64], np.int32)
    rew, terms = wp.zeros(n, dtype=float, device=cpu), wp.zeros((n, 4), dtype=float, device=cpu)
    wp.launch(
        K.compute_rewards,
        dim=n,
        device=cpu,
        inputs=[
            wp.array(bq.reshape(-1, 7), dtype=wp.transform, device=cpu),
            wp.array(bqd.reshape(-1, 6), dtype=wp.spatial_vector, device=cpu),
            wp.array(failed, dtype=int, device=cpu),
            wp.array(reason, dtype=int, device=cpu),
            lay.bodies_per_world,
            b["torso_link"],
            b["l_foot_link"],
            b["board"],
            env._ideal,
            K.REFERENCE if variant == "reference" else K.PAPER,
            20.0,
            20.0,
            foot_penalty,
            -1.0,
        ],
        outputs=[rew, terms],
    )
    board, torso, lf = bq[:, b["board"]], bq[:, b["torso_link"]], bq[:, b["l_foot_link"]]
    theta = np_euler(board[:, 3:])[:, 0]
    proj = np.clip(np_rot(torso[:, 3:])[:, 2, 2], 0, 1)
    dist = np.linalg.norm(lf[:, :3] - np_apply(board, np.array(spec.IDEAL_LEFT_FOOT_IN_BOARD)), axis=1)
    lin, ang = bqd[:, b["board"], :3], bqd[:, b["board"], 3:]
    t = np.stack(
        [
            1 - 20 * theta**2,
            -(1 - proj),
            -np.linalg.norm(lin if variant == "reference" else ang, axis=1),
            (dist if variant == "reference" else 1 - 20 * dist**2) - foot_penalty * dist,
        ],
        1,
    )
    got = terms.numpy()
    np.testing.assert_allclose(got[0], t[0], atol=1e-4)
    np.testing.assert_allclose(got[1], t[1], atol=1e-4)
    np.testing.assert_allclose(got[2], 0.0)  # non-finite world: nothing
    r = rew.numpy()
    assert r[0] == pytest.approx(t[0].sum(), abs=1e-4)
    assert r[1] == -1.0  # a failure step's reward is replaced
    assert r[2] == 0.0


# ------------------------------------------------------------------ terminations
def _terminate(env, cpu, bq, jq=None, ep_len=None, time_out=True):
    lay, n = env.scene.layout, env.num_envs
    s = env.scene.state_0
    jq = s.joint_q.numpy() if jq is None else jq
    out = [wp.zeros(n, dtype=int, device=cpu) for _ in range(4)]
    c, b = env.cfg, lay.body
    wp.launch(
        K.compute_terminations,
        dim=n,
        device=cpu,
        inputs=[
            wp.array(jq.reshape(-1), dtype=float, device=cpu),
            s.joint_qd,
            wp.array(bq.reshape(-1, 7), dtype=wp.transform, device=cpu),
            wp.array(np.full(n, 5) if ep_len is None else ep_len, dtype=int, device=cpu),
            c.max_episode_length,
            lay.coords_per_world,
            lay.dofs_per_world,
            lay.bodies_per_world,
            b["torso_link"],
            b["l_foot_link"],
            b["board"],
            env._ideal,
            env._board_center,
            env._board_half,
            env._shapes["body"],
            env._shapes["kind"],
            env._shapes["pos"],
            env._shapes["size"],
            c.torso_min_z,
            c.foot_max_dist,
            math.radians(c.board_max_yaw_deg),
            c.ground_eps,
            int(time_out),
        ],
        outputs=out,
    )
    return [o.numpy() for o in out]


def _rotz(tf, angle, axis=(0, 0, 1)):
    half = angle / 2
    q = np.array([*np.asarray(axis) * math.sin(half), math.cos(half)])
    x1, y1, z1, w1 = q
    x2, y2, z2, w2 = tf[3:]
    tf[3:] = [
        w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
        w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
        w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
    ]


def test_terminations_each_condition(env, cpu):
    env.reset_all()
    lay = env.scene.layout
    b = lay.body
    bq0 = env.scene.body_q().astype(np.float32)
    reason, failed, done, tout = _terminate(env, cpu, bq0)
    assert (reason == 0).all() and (done == 0).all()  # the initial state ends nothing

    def case(mutate, bit, **kw):
        bq = bq0.copy()
        mutate(bq)
        reason, failed, done, tout = _terminate(env, cpu, bq, **kw)
        assert reason[1] & bit, (bit, reason)
        assert reason[0] == 0 and reason[2] == 0
        assert done[1] == 1 and failed[1] == (bit not in (K.terminations.TIME_OUT, K.terminations.NON_FINITE))

    def put(body, axis, value=None, add=0.0):
        def f(bq):
            bq[1, b[body], axis] = (bq[1, b[body], axis] if value is None else value) + add

        return f

    case(put("torso_link", 2, 0.34), 1)
    # board tipped 15 deg about the roller axis: its end reaches the ground
    case(lambda bq: _rotz(bq[1, b["board"]], math.radians(-25), (1, 0, 0)), 2)
    case(put("l_foot_link", 1, add=0.09), 4)
    case(lambda bq: _rotz(bq[1, b["board"]], math.radians(8)), 8)
    case(put("l_gripper", 2, 0.01), 16)  # a hand on the ground
    # a foot on the ground is allowed
    bq = bq0.copy()
    bq[1, b["r_foot_link"], 2] = 0.04
    reason, *_ = _terminate(env, cpu, bq)
    assert not reason[1] & 16
    # time-out is a truncation, not a failure; off when time_out=False
    reason, failed, done, tout = _terminate(env, cpu, bq0, ep_len=np.array([5, 1000, 5]))
    assert reason[1] == 32 and failed[1] == 0 and done[1] == 1 and tout[1] == 1
    reason, *_ = _terminate(env, cpu, bq0, ep_len=np.array([5, 1000, 5]), time_out=False)
    assert reason[1] == 0
    jq = env.scene.state_0.joint_q.numpy().reshape(env.num_envs, -1).copy()
    jq[1, 9] = np.nan
    reason, failed, done, tout = _terminate(env, cpu, bq0, jq=jq)
    assert reason[1] == 64 and failed[1] == 0 and done[1] == 1 and tout[1] == 1 and reason[0] == 0


def test_wrap_angle_range(cpu):
    @wp.kernel
    def k(x: wp.array(dtype=float), y: wp.array(dtype=float)):
        i = wp.tid()
        y[i] = K.common.wrap_angle(x[i])

    x = np.array([-7.0, -math.pi, -1.0, 0.0, 1.0, math.pi, 4.0, 10.0], np.float32)
    y = wp.zeros(len(x), dtype=float, device=cpu)
    wp.launch(k, dim=len(x), inputs=[wp.array(x, dtype=float, device=cpu)], outputs=[y], device=cpu)
    got = y.numpy()
    assert (got > -math.pi - 1e-6).all() and (got <= math.pi + 1e-6).all()
    np.testing.assert_allclose(np.cos(got), np.cos(x), atol=1e-5)
    np.testing.assert_allclose(np.sin(got), np.sin(x), atol=1e-5)
