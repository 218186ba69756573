"""The deployable observation (obs=deployable): on-board sensors for the actor, the full state for the critic."""

import re

import _kernel_calls as calls
import numpy as np
import pytest
import torch
from test_kernels import np_euler, np_rot, random_state

from balance import kernels as K
from balance import make_env
from balance.env import SENSOR_NOISE


@pytest.fixture(scope="module")
def env(cpu):
    return make_env("PLS-R", num_envs=3, device=cpu, capture=False, obs="deployable")


def _launch(env, cpu, state, reset=(1, 1, 1), **kw):
    """One launch of the kernel on ``state`` (``kw``: :func:`_kernel_calls.deployable_observations`'s). Returns
    (obs, held) as numpy arrays."""
    return calls.deployable_observations(env, cpu, state, reset=reset, **kw)


@pytest.mark.parametrize("board_imu,roller_sensor", [(1, 0), (1, 1), (0, 1)])
def test_deployable_observation_matches_reference(env, cpu, board_imu, roller_sensor):
    state = random_state(env, 7)
    bq, bqd, jq, jqd, prev = state
    o, _ = _launch(env, cpu, state, board_imu=board_imu, roller_sensor=roller_sensor)
    lay, b = env.scene.layout, env.scene.layout.body
    L = K.deployable_layout(env.mode.num_controlled, bool(board_imu), bool(roller_sensor))
    ctrl = env.mode.ctrl_joint
    np.testing.assert_allclose(o[:, L["joint_pos"]], jq[:, lay.joint_coord[ctrl]], atol=1e-6)
    np.testing.assert_allclose(o[:, L["joint_vel"]], jqd[:, lay.joint_dof[ctrl]], atol=1e-6)
    np.testing.assert_allclose(o[:, L["prev_target"]], prev, atol=1e-6)
    r = np_rot(bq[:, b["torso_link"], 3:])
    w = bqd[:, b["torso_link"], 3:]
    np.testing.assert_allclose(o[:, L["imu_ang_vel"]], np.einsum("nji,nj->ni", r, w), atol=1e-5)
    np.testing.assert_allclose(o[:, L["imu_gravity"]], np.einsum("nji,j->ni", r, [0, 0, -1.0]), atol=1e-5)
    rb = np_rot(bq[:, b["board"], 3:])
    if board_imu:
        np.testing.assert_allclose(o[:, L["board_imu_angle"]][:, 0], np_euler(bq[:, b["board"], 3:])[:, 0], atol=2e-4)
        np.testing.assert_allclose(
            o[:, L["board_imu_rate"]][:, 0], np.einsum("nji,nj->ni", rb, bqd[:, b["board"], 3:])[:, 0], atol=1e-5
        )
    else:
        assert "board_imu_angle" not in L
    if roller_sensor:  # the roller centre in the board frame, along the board's long (y) axis
        rel = bq[:, b["roller"], :3] - bq[:, b["board"], :3]
        np.testing.assert_allclose(o[:, L["roller_offset"]][:, 0], np.einsum("nji,nj->ni", rb, rel)[:, 1], atol=1e-5)
    # nothing the real robot cannot sense: no world positions, no board or roller position, no ideal-foot distance
    assert o.shape[1] == 3 * 12 + 6 + 2 * board_imu + roller_sensor == max(sl.stop for sl in L.values())


def test_sensor_latency_one_step_own_targets_current_and_no_leak_across_reset(env, cpu):
    s1, s2 = random_state(env, 8), random_state(env, 9)
    cur1, held = _launch(env, cpu, s1)  # first reading (all worlds "reset")
    out, held2 = _launch(env, cpu, s2, latency=1, reset=(0, 1, 0), held=held)
    cur2, _ = _launch(env, cpu, s2)
    pt = K.deployable_layout(env.mode.num_controlled, True)["prev_target"]
    sensors = np.ones(out.shape[1], bool)
    sensors[pt] = False
    np.testing.assert_allclose(out[[0, 2]][:, sensors], cur1[[0, 2]][:, sensors])  # the sensors: one step old
    np.testing.assert_allclose(out[:, pt], cur2[:, pt])  # its own previous targets: the controller holds them
    assert not np.allclose(cur1[:, pt], cur2[:, pt])
    np.testing.assert_allclose(out[1], cur2[1])  # just reset: the current reading
    np.testing.assert_allclose(held2, cur2)


def test_history_ages_readings_and_a_reset_fills_it(env, cpu):
    """history 3: slot 0 the newest reading, slot k the one k steps before; a world just reset holds its current
    reading in every slot (nothing of the episode before); with latency the newest slot is one step old."""
    h, kw = 3, dict(board_imu=1, roller_sensor=1)
    states = [random_state(env, s) for s in (21, 22, 23, 24)]
    cur = [_launch(env, cpu, s, **kw)[0] for s in states]  # the plain readings, one frame each
    f = cur[0].shape[1]
    obs, held = _launch(env, cpu, states[0], history=h, **kw)
    for k in range(h):
        np.testing.assert_allclose(obs[:, k * f : (k + 1) * f], cur[0])  # the first reading fills the history
    obs, held = _launch(env, cpu, states[1], history=h, reset=(0, 0, 0), held=held, obs=obs, **kw)
    obs, held = _launch(env, cpu, states[2], history=h, reset=(0, 1, 0), held=held, obs=obs, **kw)
    for w, want in ((0, [cur[2], cur[1], cur[0]]), (2, [cur[2], cur[1], cur[0]]), (1, [cur[2]] * 3)):
        np.testing.assert_allclose(obs[w], np.concatenate([x[w] for x in want]), err_msg=f"world {w}")
    L = K.deployable_layout(env.mode.num_controlled, True, True, h)
    np.testing.assert_allclose(obs[0, L["roller_offset[t-2]"]], cur[0][0, L["roller_offset"]])
    assert len(L) == 3 * len(K.deployable_layout(env.mode.num_controlled, True, True))
    # latency 1 with history: the newest slot holds the sensors' reading of the step before and the current targets
    obs, held = _launch(env, cpu, states[3], history=h, latency=1, reset=(0, 0, 0), held=held, obs=obs, **kw)
    newest = cur[2][0].copy()
    pt = K.deployable_layout(env.mode.num_controlled, True, True)["prev_target"]
    newest[pt] = cur[3][0][pt]
    np.testing.assert_allclose(obs[0], np.concatenate([newest, cur[2][0], cur[1][0]]))
    np.testing.assert_allclose(held, cur[3])


def test_sensor_noise_statistics(env, cpu):
    state = random_state(env, 10)
    clean, _ = _launch(env, cpu, state)
    draws = np.stack([_launch(env, cpu, state, noise=SENSOR_NOISE)[0] for _ in range(1)])
    d = draws[0] - clean
    L = K.deployable_layout(env.mode.num_controlled, True)
    np.testing.assert_allclose(d[:, L["prev_target"]], 0.0)  # the robot knows its own commands exactly
    assert np.abs(d[:, L["joint_pos"]]).max() > 0
    clean, _ = _launch(env, cpu, state, roller_sensor=1)
    noisy, _ = _launch(env, cpu, state, roller_sensor=1, noise=SENSOR_NOISE)
    L = K.deployable_layout(env.mode.num_controlled, True, True)
    assert np.abs(noisy - clean)[:, L["roller_offset"]].min() > 0  # the range finder is noisy too
    assert np.abs(noisy - clean)[:, L["roller_offset"]].max() < 6 * SENSOR_NOISE[6]


def test_the_env_draws_the_configured_sensor_noise(cpu):
    """env.sensor_noise_std reaches the kernel's noise vector (in balance.task.SENSOR_NOISE's order); without
    sensor_noise every std is 0; the schema's sensors are the table's (one source for both)."""
    from balance.config import SensorNoiseStd
    from balance.task import SENSOR_NOISE_STD

    assert list(SensorNoiseStd().to_dict()) == list(SENSOR_NOISE_STD)
    assert SensorNoiseStd().vector() == SENSOR_NOISE
    kw = dict(num_envs=2, device=cpu, capture=False, obs="deployable", roller_sensor=True)
    std = {"joint_vel": 0.2, "roller_offset": 0.0}
    env = make_env("PLS-R", sensor_noise=True, sensor_noise_std=std, **kw)
    want = [std.get(k, v) for k, v in SENSOR_NOISE_STD.items()]
    np.testing.assert_allclose(env.sensor_noise.numpy(), want)
    assert env.cfg.to_dict()["sensor_noise_std"]["joint_vel"] == 0.2  # the dict a saved config carries
    off = make_env("PLS-R", sensor_noise_std=std, **kw)
    assert not off.sensor_noise.numpy().any()
    with pytest.raises(ValueError, match="unknown sensor.s. gps; allowed: board_imu_angle, board_imu_rate"):
        make_env("PLS-R", sensor_noise=True, sensor_noise_std={"gps": 1.0}, **kw)


def test_env_groups_and_sizes(cpu):
    for board_imu, size in ((True, 44), (False, 42)):
        env = make_env("PLS-R", num_envs=2, device=cpu, capture=False, obs="deployable", board_imu=board_imu)
        o = env.get_observations()
        assert o["policy"].shape == (2, size) and o["critic"].shape == (2, 60)
        assert env.num_obs == size and env.num_privileged_obs == 60
        o2, *_ = env.step(torch.zeros(2, env.num_actions))
        assert o2["policy"].shape == (2, size) and torch.isfinite(o2["policy"]).all()
        # the critic group is the full Table III state of the paper env
        assert max(s.stop for s in env.critic_obs_layout.values()) == 60
    paper = make_env("PLS-R", num_envs=2, device=cpu, capture=False)
    o = paper.get_observations()
    assert torch.equal(o["policy"], o["critic"])
    env = make_env("PLS-R", num_envs=2, device=cpu, capture=False, obs="deployable", roller_sensor=True, obs_history=4)
    assert env.num_obs == 4 * 45 == max(s.stop for s in env.obs_layout.values())
    o, *_ = env.step(torch.zeros(2, env.num_actions))
    assert o["policy"].shape == (2, 180) and o["critic"].shape == (2, 60) and torch.isfinite(o["policy"]).all()


@pytest.mark.parametrize(
    "over,msg",
    [
        ({"obs_history": 0}, "obs_history=0 is not allowed; it must be an integer from 1"),
        ({"obs_history": 17}, "obs_history=17 is not allowed"),
        ({"obs_history": 2.5}, "obs_history=2.5 is not allowed"),
        ({"roller_sensor": "yes"}, "roller_sensor='yes' is not allowed; allowed: true"),
    ],
)
def test_bad_deployable_options(over, msg):
    from balance.env import EnvConfig

    with pytest.raises(ValueError, match=re.escape(msg)):
        EnvConfig(obs="deployable", **over)


def test_train_and_play_with_deployable_actor(tmp_path):
    from balance import training

    run = training.main(
        [
            "obs=deployable",
            "num_envs=4",
            "max_iterations=1",
            "num_steps_per_env=4",
            "device=cpu",
            f"run_dir={tmp_path / 'run'}",
        ]
    )
    ckpt = torch.load(run / "model_0.pt", weights_only=False)
    first = lambda sd: next(v for k, v in sd.items() if k.endswith("weight") and v.dim() == 2)  # noqa: E731
    assert first(ckpt["actor_state_dict"]).shape[1] == 44  # PLS-R: 3 * 12 + 8
    assert first(ckpt["critic_state_dict"]).shape[1] == 60  # the full state
    from balance import player

    player.main([str(run / "model_0.pt"), "episodes=2", "tolerance_episodes=1", "num_envs=2"])
    assert (run / "eval" / "model_0-episodes=2,tolerance_episodes=1,num_envs=2" / "eval.json").exists()


def test_history_and_range_finder_train_export_and_run_in_mujoco(tmp_path):
    """env.obs_history=2 with env.roller_sensor=true through the whole chain: train.py, play.py's export and the
    exported policy in MuJoCo C (balance.sim2sim), all with the 2 x 45 actor observation."""
    from balance import player, sim2sim, training

    run = training.main(
        [
            "obs=deployable",
            "env.obs_history=2",
            "env.roller_sensor=true",
            "num_envs=4",
            "max_iterations=1",
            "num_steps_per_env=4",
            "device=cpu",
            f"run_dir={tmp_path / 'run'}",
        ]
    )
    ckpt = torch.load(run / "model_0.pt", weights_only=False)
    first = next(v for k, v in ckpt["actor_state_dict"].items() if k.endswith("weight") and v.dim() == 2)
    assert first.shape[1] == 2 * 45  # PLS-R: (3 * 12 + 6 + 2 + 1) x 2
    res = player.run(
        run / "model_0.pt",
        player.PlayConfig(episodes=2, tolerance_episodes=0, num_envs=2, export=True, out_dir=str(tmp_path / "play")),
    )
    assert res["export"]["num_obs"] == 90 and res["validation"]["episodes"] == 2
    out = sim2sim.run(
        tmp_path / "play" / "exported",
        sim2sim.Sim2SimConfig(episodes=1, tolerance_episodes=0, config=str(run / "config.yaml")),
    )
    assert out["obs"] == "deployable" and out["validation"]["episodes"] == 1
