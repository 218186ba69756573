"""The deployable observation (obs=deployable): on-board sensors for the actor, the full state for the critic."""

import numpy as np
import pytest
import torch
import warp as wp

from balance import kernels as K
from balance import make_env
from balance.env import SENSOR_NOISE

from test_kernels import np_euler, np_rot, random_state


@pytest.fixture(scope="module")
def env(cpu):
    return make_env("PLS-R", num_envs=3, device=cpu, capture=False, obs="deployable")


def _launch(env, cpu, state, noise=(0.0,) * 6, latency=0, reset=(1, 1, 1), held=None, board_imu=1):
    bq, bqd, jq, jqd, prev = state
    lay, m, n = env.scene.layout, env._m, env.num_envs
    b = lay.body
    dim = 3 * env.mode.num_controlled + 6 + 2 * board_imu
    held = wp.array(np.zeros((n, dim), np.float32) if held is None else held, dtype=float, device=cpu)
    out = wp.zeros((n, dim), dtype=float, device=cpu)
    rng = wp.array(np.arange(1, n + 1, dtype=np.uint32), dtype=wp.uint32, device=cpu)
    wp.launch(K.compute_deployable_observations, dim=n, device=cpu,
              inputs=[wp.array(jq.reshape(-1), dtype=float, device=cpu), wp.array(jqd.reshape(-1), dtype=float, device=cpu),
                      wp.array(bq.reshape(-1, 7), dtype=wp.transform, device=cpu),
                      wp.array(bqd.reshape(-1, 6), dtype=wp.spatial_vector, device=cpu),
                      wp.array(prev, dtype=float, device=cpu), m["ctrl_coord"], m["ctrl_dof"], lay.coords_per_world,
                      lay.dofs_per_world, lay.bodies_per_world, b["torso_link"], b["board"], board_imu,
                      wp.array(np.asarray(noise, np.float32), dtype=float, device=cpu), rng, latency,
                      wp.array(np.asarray(reset, np.int32), dtype=int, device=cpu), held],
              outputs=[out])
    return out.numpy(), held.numpy()


def test_deployable_observation_matches_reference(env, cpu):
    state = random_state(env, 7)
    bq, bqd, jq, jqd, prev = state
    o, _ = _launch(env, cpu, state)
    lay, b = env.scene.layout, env.scene.layout.body
    L = K.deployable_layout(env.mode.num_controlled, True)
    ctrl = env.mode.ctrl_joint
    np.testing.assert_allclose(o[:, L["joint_pos"]], jq[:, lay.joint_coord[ctrl]], atol=1e-6)
    np.testing.assert_allclose(o[:, L["joint_vel"]], jqd[:, lay.joint_dof[ctrl]], atol=1e-6)
    np.testing.assert_allclose(o[:, L["prev_target"]], prev, atol=1e-6)
    r = np_rot(bq[:, b["torso_link"], 3:])
    w = bqd[:, b["torso_link"], 3:]
    np.testing.assert_allclose(o[:, L["imu_ang_vel"]], np.einsum("nji,nj->ni", r, w), atol=1e-5)
    np.testing.assert_allclose(o[:, L["imu_gravity"]], np.einsum("nji,j->ni", r, [0, 0, -1.0]), atol=1e-5)
    rb = np_rot(bq[:, b["board"], 3:])
    np.testing.assert_allclose(o[:, L["board_imu_angle"]][:, 0], np_euler(bq[:, b["board"], 3:])[:, 0], atol=2e-4)
    np.testing.assert_allclose(o[:, L["board_imu_rate"]][:, 0],
                               np.einsum("nji,nj->ni", rb, bqd[:, b["board"], 3:])[:, 0], atol=1e-5)
    # nothing the real robot cannot sense: no world positions, no board or roller position, no ideal-foot distance
    assert o.shape[1] == 3 * 12 + 8


def test_latency_one_step_and_no_leak_across_reset(env, cpu):
    s1, s2 = random_state(env, 8), random_state(env, 9)
    cur1, held = _launch(env, cpu, s1)  # first reading (all worlds "reset")
    out, held2 = _launch(env, cpu, s2, latency=1, reset=(0, 1, 0), held=held)
    cur2, _ = _launch(env, cpu, s2)
    np.testing.assert_allclose(out[[0, 2]], cur1[[0, 2]])  # one step old
    np.testing.assert_allclose(out[1], cur2[1])  # just reset: the current reading
    np.testing.assert_allclose(held2, cur2)


def test_sensor_noise_statistics(env, cpu):
    state = random_state(env, 10)
    clean, _ = _launch(env, cpu, state)
    draws = np.stack([_launch(env, cpu, state, noise=SENSOR_NOISE)[0] for _ in range(1)])
    d = draws[0] - clean
    L = K.deployable_layout(env.mode.num_controlled, True)
    np.testing.assert_allclose(d[:, L["prev_target"]], 0.0)  # the robot knows its own commands exactly
    assert np.abs(d[:, L["joint_pos"]]).max() > 0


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


def test_train_and_play_with_deployable_actor(tmp_path):
    from balance import training

    run = training.main(["obs=deployable", "num_envs=4", "max_iterations=1", "num_steps_per_env=4", "device=cpu",
                         f"run_dir={tmp_path / 'run'}"])
    ckpt = torch.load(run / "model_0.pt", weights_only=False)
    first = lambda sd: next(v for k, v in sd.items() if k.endswith("weight") and v.dim() == 2)  # noqa: E731
    assert first(ckpt["actor_state_dict"]).shape[1] == 44  # PLS-R: 3 * 12 + 8
    assert first(ckpt["critic_state_dict"]).shape[1] == 60  # the full state
    from balance import player

    player.main([str(run / "model_0.pt"), "episodes=2", "tolerance_episodes=1", "num_envs=2"])
    assert (run / "eval.json").exists()
