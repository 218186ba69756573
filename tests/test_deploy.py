"""balance.deploy, the robot's numpy runtime, against the env's Warp kernels (CPU): the observation of every mode in
every variant (Table III; the deployable set with and without the board IMU and the range finder, with history and
latency, over resets) on random states, the sensor noise's stds, the action -> joint target mapping of every mode;
the exported policy in numpy, the controller loop, bad input, and that the runtime imports without warp or torch."""

import json
import math
from pathlib import Path

import _kernel_calls as calls
import numpy as np
import pytest
from _numpy_only import run_numpy_only
from test_kernels import random_quats

from balance import deploy, make_env, task
from balance import kernels as K
from balance import robot_spec as spec
from balance.config import PolicyBackend
from balance.config.fields import values
from balance.modes import MODES, get_mode

ROOT = Path(__file__).resolve().parents[1]
ANGLES = ("root_euler", "board_angle", "board_imu_angle")  # compared modulo 2 pi (float32 vs float64 wrapping)


@pytest.fixture(scope="module")
def env(cpu):
    """Only for its scene layout (body and joint indices) and the kernels' compiled modules."""
    return make_env("PLS-RP", num_envs=2, device=cpu, capture=False)


def _state(env, mode, seed, worlds=4):
    """A random but valid state of ``worlds`` worlds (unit quaternions) and previous targets for ``mode``."""
    rng = np.random.default_rng(seed)
    lay = env.scene.layout
    nb = lay.bodies_per_world
    bq = np.zeros((worlds, nb, 7), np.float32)
    bq[..., :3] = rng.uniform(-0.5, 0.8, size=(worlds, nb, 3))
    bq[..., 3:] = random_quats(rng, worlds * nb).reshape(worlds, nb, 4)
    bqd = rng.normal(size=(worlds, nb, 6)).astype(np.float32)
    jq = rng.normal(size=(worlds, lay.coords_per_world)).astype(np.float32)
    jqd = rng.normal(size=(worlds, lay.dofs_per_world)).astype(np.float32)
    prev = rng.normal(size=(worlds, mode.num_controlled)).astype(np.float32)
    return bq, bqd, jq, jqd, prev


def _readings(env, mode, state, w) -> deploy.Readings:
    """What the robot's sensors read in world ``w`` of ``state`` (float64, as a simulator would hand them over)."""
    bq, bqd, jq, jqd, _ = (np.asarray(a, dtype=np.float64) for a in state)
    lay, b = env.scene.layout, env.scene.layout.body

    def pose(name):
        return deploy.BodyPose(bq[w, b[name], :3], bq[w, b[name], 3:])

    s = deploy.PrivilegedState(
        torso=pose("torso_link"),
        torso_ang_vel=bqd[w, b["torso_link"], 3:],
        l_foot_pos=bq[w, b["l_foot_link"], :3],
        r_foot_pos=bq[w, b["r_foot_link"], :3],
        board=pose("board"),
        board_ang_vel=bqd[w, b["board"], 3:],
        roller_pos=bq[w, b["roller"], :3],
    )
    ctrl = mode.ctrl_joint
    return deploy.simulated_readings(jq[w, lay.joint_coord[ctrl]], jqd[w, lay.joint_dof[ctrl]], s)


def _paper_kernel(env, cpu, mode, state):
    return calls.paper_observations(env, cpu, state, mode=mode)


def _deployable_kernel(env, cpu, mode, state, layout, reset, held=None, obs=None, noise=(0.0,) * 7, latency=0):
    """One launch; ``held`` / ``obs``: the step before's buffers. Returns (obs, held)."""
    return calls.deployable_observations(
        env,
        cpu,
        state,
        board_imu=layout.board_imu,
        roller_sensor=layout.roller_sensor,
        history=layout.history,
        noise=noise,
        latency=latency,
        reset=reset,
        held=held,
        obs=obs,
        mode=mode,
    )


def _assert_close(got, ref, layout, what=""):
    """Angles modulo 2 pi within 2e-4 rad (asin near +-1 in float32), everything else within 2e-5."""
    assert got.shape == ref.shape == (layout.size,), what
    covered = np.zeros(layout.size, bool)
    for name, sl in layout.slices.items():
        d = got[sl] - ref[sl]
        if name.split("[")[0] in ANGLES:
            np.testing.assert_allclose(np.angle(np.exp(1j * d)), 0.0, atol=2e-4, err_msg=f"{what} {name}")
        else:
            np.testing.assert_allclose(got[sl], ref[sl], atol=2e-5, err_msg=f"{what} {name}")
        covered[sl] = True
    assert covered.all()


# ---------------------------------------------------------------------------------------------------- the layout
def test_one_layout_for_env_kernels_and_runtime():
    """Sizes and slices of every mode and variant: the runtime's layout, the env's policy_obs_size and the kernels'
    re-exported layout functions are the one of balance.task; every term has a place, none overlap."""
    from balance.env import EnvConfig, policy_obs_size

    assert K.TAIL_TERMS is task.TAIL_TERMS and K.REASONS is task.REASONS and K.TERMS is task.REWARD_TERMS
    for mode in MODES:
        n = get_mode(mode).num_controlled
        for obs, imu, roller, h in [("paper", True, False, 1), ("paper", False, True, 4)] + [
            ("deployable", i, r, h) for i in (True, False) for r in (True, False) for h in (1, 3)
        ]:
            cfg = EnvConfig(mode=mode, obs=obs, board_imu=imu, roller_sensor=roller, obs_history=h, num_envs=1)
            lay = deploy.ObservationLayout.from_config(cfg.to_dict())
            assert lay.size == policy_obs_size(cfg) == max(s.stop for s in lay.slices.values())
            assert sum(s.stop - s.start for s in lay.slices.values()) == lay.size  # no overlap, no gap
            want = 3 * n + 24 if obs == "paper" else (3 * n + 6 + 2 * imu + roller) * h
            assert lay.size == want
            if obs == "paper":
                assert lay.slices == K.obs_layout(n) and lay.history == 1
            else:
                assert lay.slices == K.deployable_layout(n, imu, roller, h)
                assert ("board_imu_rate" in lay.slices) == imu
                assert ("roller_offset[t-2]" in lay.slices) == (roller and h == 3)
    run_cfg = {"mode": "FL", "obs": "deployable", "env": {"board_imu": False, "roller_sensor": True, "obs_history": 2}}
    assert deploy.ObservationLayout.from_config(run_cfg) == deploy.ObservationLayout("FL", "deployable", False, True, 2)


# ---------------------------------------------------------------------------------------------------- observations
@pytest.mark.parametrize("mode_name", MODES)
def test_paper_observation_matches_the_kernel(env, cpu, mode_name):
    mode = get_mode(mode_name)
    state = _state(env, mode, seed=10 + MODES.index(mode_name))
    ref = _paper_kernel(env, cpu, mode, state)
    layout = deploy.ObservationLayout(mode_name)
    for w in range(len(ref)):
        got = deploy.Observation(layout)(_readings(env, mode, state, w), state[4][w])
        _assert_close(got, ref[w], layout, f"world {w}")


VARIANTS = [
    (imu, roller, h, lat)
    for imu in (True, False)
    for roller in (True, False)
    for h, lat in ((1, 0), (1, 1), (3, 0), (3, 1))
]


@pytest.mark.parametrize("mode_name", MODES)
@pytest.mark.parametrize("board_imu,roller_sensor,history,latency", VARIANTS)
def test_deployable_observation_matches_the_kernel(env, cpu, mode_name, board_imu, roller_sensor, history, latency):
    """Four control steps of four worlds on fresh random states: all reset, none, world 1 reset, none. The kernel's
    buffers and the runtime's per-world state carry the history and the delayed reading from step to step."""
    mode = get_mode(mode_name)
    layout = deploy.ObservationLayout(mode_name, "deployable", board_imu, roller_sensor, history)
    worlds = 4
    ref = held = None
    runtime = [deploy.Observation(layout, latency=latency) for _ in range(worlds)]
    seed = 100 * MODES.index(mode_name) + VARIANTS.index((board_imu, roller_sensor, history, latency))
    for step, reset in enumerate([(1, 1, 1, 1), (0, 0, 0, 0), (0, 1, 0, 0), (0, 0, 0, 0)]):
        state = _state(env, mode, seed=1000 + 10 * seed + step, worlds=worlds)
        ref, held = _deployable_kernel(env, cpu, mode, state, layout, reset, held, ref, latency=latency)
        for w in range(worlds):
            got = runtime[w](_readings(env, mode, state, w), state[4][w], reset=bool(reset[w]))
            _assert_close(got, ref[w], layout, f"step {step} world {w}")
    assert history == 1 or not np.allclose(
        ref[0, : layout.frame_size], ref[0, layout.frame_size : 2 * layout.frame_size]
    )


@pytest.mark.parametrize("custom", [None, {"joint_vel": 0.2, "roller_offset": 0.0}])
def test_sensor_noise_stds(env, cpu, custom):
    """One state in 4000 worlds (kernel) and 4000 readings (runtime): the noise of each entry has mean ~0 and the
    std of balance.task.SENSOR_NOISE_STD, or of ``env.sensor_noise_std`` where it sets one (within 6 %; 4000 draws
    give ~1.1 % of sampling error); the previous targets and a sensor of std 0 carry none."""
    from balance.config import SensorNoiseStd

    mode = get_mode("PLS-R")
    layout = deploy.ObservationLayout("PLS-R", "deployable", True, True)
    one = _state(env, mode, seed=5, worlds=1)
    n = 4000
    many = tuple(np.repeat(a, n, axis=0) for a in one)

    def kernel(noise):
        return _deployable_kernel(env, cpu, mode, many, layout, np.ones(n), noise=noise)[0]

    readings = _readings(env, mode, one, 0)
    clean = deploy.Observation(layout)(readings, one[4][0])
    noisy = deploy.Observation(layout, sensor_noise=True, rng=np.random.default_rng(0), noise_std=custom)
    draws = {
        "kernel": kernel(SensorNoiseStd.from_dict(custom).vector()) - kernel((0.0,) * 7),
        "runtime": np.stack([noisy(readings, one[4][0], reset=True) for _ in range(n)]) - clean,
    }
    std = layout.noise_vector(custom)
    pt = layout.slices["prev_target"]
    exact = mode.num_controlled + (1 if custom else 0)  # the previous targets (and the range finder at std 0)
    assert (std[pt] == 0).all() and (std > 0).sum() == layout.frame_size - exact
    for who, d in draws.items():
        np.testing.assert_array_equal(d[:, std == 0], 0.0, err_msg=who)
        on = std > 0
        assert (np.abs(d[:, on].mean(0)) < 4 * std[on] / math.sqrt(n)).all(), who
        np.testing.assert_allclose(d[:, on].std(0), std[on], rtol=0.06, err_msg=who)
    for name, sl in layout.slices.items():  # each term's std is the table's, or the one set
        assert np.allclose(std[sl], {**task.SENSOR_NOISE_STD, **(custom or {})}.get(name, 0.0))


@pytest.mark.parametrize("custom", [None, {"joint_vel": 0.0, "roller_offset": 0.001}])
def test_paper_sensor_noise_matches_the_kernel(env, cpu, custom):
    """obs=paper with sensor noise (a privileged actor that reads its sensed terms as noisily as the robot would):
    one state in 4000 worlds (kernel) and 4000 readings (runtime). Each entry that balance.task.PAPER_SENSORS
    names has its sensor's std (within 6 %) and mean ~0; the roller position's noise is one draw along the board's
    long axis; every other entry is exact."""
    mode = get_mode("PLS-R")
    layout = deploy.ObservationLayout("PLS-R")
    one = _state(env, mode, seed=6, worlds=1)
    n = 4000
    readings = _readings(env, mode, one, 0)
    clean = deploy.Observation(layout)(readings, one[4][0])
    noisy = deploy.Observation(layout, sensor_noise=True, rng=np.random.default_rng(1), noise_std=custom)
    std = layout.noise_vector(custom)
    sl = layout.slices
    board_q = np.repeat(one[0][:, env.scene.layout.body["board"]], n, axis=0)
    exact = np.repeat(_paper_kernel(env, cpu, mode, one), n, axis=0)
    actor, _ = calls.paper_actor_observations(
        cpu, exact, exact, np.ones(n), sl["prev_target"], latency=0, noise=std, board_q=board_q,
        roller_begin=sl["roller_pos"].start,
    )  # fmt: skip
    draws = {
        "kernel": actor - exact,
        "runtime": np.stack([noisy(readings, one[4][0], reset=True) for _ in range(n)]) - clean,
    }
    axis = readings.state.board.rot[:, 1]  # the board's long axis, world frame
    roller = sl["roller_pos"]
    on = std > 0
    on[roller] = False
    stds = {**task.SENSOR_NOISE_STD, **(custom or {})}
    for who, d in draws.items():
        np.testing.assert_allclose(d[:, std == 0], 0.0, atol=1e-6, err_msg=who)
        assert (np.abs(d[:, on].mean(0)) < 4 * std[on] / math.sqrt(n)).all(), who
        np.testing.assert_allclose(d[:, on].std(0), std[on], rtol=0.06, err_msg=who)
        along = d[:, roller] @ axis
        np.testing.assert_allclose(d[:, roller], np.outer(along, axis), atol=1e-6, err_msg=who)
        assert along.std() == pytest.approx(stds["roller_offset"], rel=0.06), who
    for name, sensor in task.PAPER_SENSORS.items():
        assert np.allclose(std[sl[name]], stds[sensor])
    assert (std[sl["prev_target"]] == 0).all() and (std[sl["root_pos"]] == 0).all()
    assert (std[sl["joint_vel"]] > 0).all() == (custom is None)


# ---------------------------------------------------------------------------------------------------- actions
@pytest.mark.parametrize("mode_name", MODES)
def test_action_map_matches_the_kernel(cpu, mode_name):
    mode = get_mode(mode_name)
    rng = np.random.default_rng(MODES.index(mode_name))
    n, coords = 6, 40
    joint_coord = rng.permutation(np.arange(3, coords))[:23].astype(np.int32)
    acts = rng.uniform(-1.5, 1.5, size=(n, mode.num_actions)).astype(np.float32)
    acts[0] = 0.0
    acts[1] = 1.0  # the limits' ends: parallel knees clamp there
    am = deploy.ActionMap(mode_name)
    tqn, prev = calls.map_actions(cpu, acts, mode, joint_coord, am.lower, am.upper, coords)
    for w in range(n):
        target, commanded = am.targets(acts[w])
        np.testing.assert_allclose(target, tqn[w, joint_coord], atol=1e-6, err_msg=f"world {w}")
        np.testing.assert_allclose(commanded, prev[w], atol=1e-6, err_msg=f"world {w}")
        assert target.shape == (23,) and commanded.shape == (mode.num_controlled,)
        assert (target >= am.lower).all() and (target <= am.upper).all()
        np.testing.assert_array_equal(target[mode.held_joint], 0.0)


# ---------------------------------------------------------------------------------------------------- policy, loop
@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """A randomly initialised FL actor with obs=deployable (range finder, history 2), its normalizer's statistics
    made non-trivial, exported as play.py exports; returns (folder, the run config, the actor)."""
    import torch
    from omegaconf import OmegaConf

    from balance import player, training
    from balance.export import export_policy

    cfg = OmegaConf.to_container(
        training.compose(["mode=FL", "obs=deployable", "env.roller_sensor=true", "env.obs_history=2"]), resolve=True
    )
    actor = player.build_actor(cfg, "cpu")
    g = torch.Generator().manual_seed(0)
    with torch.no_grad():
        actor.obs_normalizer._mean.copy_(torch.randn(actor.obs_normalizer._mean.shape, generator=g))
        actor.obs_normalizer._std.copy_(0.5 + torch.rand(actor.obs_normalizer._std.shape, generator=g))
    out = tmp_path_factory.mktemp("deploy") / "exported"
    info = export_policy(actor, out)
    assert info["numpy"] == str(out / "policy.npz") and info["max_abs_error"]["numpy"] < 1e-4
    return out, cfg, actor


def test_the_export_is_checked_on_inputs_of_the_trained_sizes(tmp_path):
    """A trained policy (PLS-R at 3e-5, 295 M steps; its normalizer's smallest std 1.4e-4): the check's random
    inputs are N(0, scale^2) in the normalized space, so its export passes within 1e-4 on every file. Raw N(0, 9)
    inputs, ~7e4 stds out there, gave outputs of ~1.3e3 that float32 matched to 5e-4 only, and the export failed."""
    import torch

    from balance import player
    from balance.export import export_policy, random_obs

    ck = torch.load(ROOT / "results/paper_budget_lr3e-5/records/PLS-R/s2/model_2249.pt", weights_only=False)
    actor = player.build_actor(ck["infos"]["config"], "cpu")
    actor.load_state_dict(ck["actor_state_dict"])
    norm = actor.obs_normalizer
    assert float(norm._std.min()) < 1e-3  # the case: an observation of tiny spread
    x = random_obs(actor, 4096, actor.obs_dim, generator=torch.Generator().manual_seed(2), scale=3.0)
    z = (x - norm._mean) / norm._std
    assert abs(float(z.mean())) < 0.05 and abs(float(z.std()) - 3.0) < 0.05
    info = export_policy(actor, tmp_path / "exported")
    assert max(info["max_abs_error"].values()) <= 1e-4, info["max_abs_error"]


def test_numpy_policy_matches_onnx_and_torch(exported):
    import torch
    from tensordict import TensorDict

    out, cfg, actor = exported
    mlp, onnx = deploy.Policy.load(out, "numpy"), deploy.Policy.load(out / "policy.onnx", "onnx")
    assert deploy.Policy.load(out).backend == "onnx" and mlp.backend == "numpy"
    layout = deploy.ObservationLayout.from_config(cfg)
    assert mlp.num_obs == onnx.num_obs == layout.size == 2 * (3 * 10 + 6 + 2 + 1)
    assert mlp.num_actions == onnx.num_actions == get_mode("FL").num_actions
    x = np.random.default_rng(1).normal(size=(5, layout.size)) * 2
    with torch.inference_mode():
        ref = actor(TensorDict({"policy": torch.tensor(x, dtype=torch.float32)}, batch_size=[5])).numpy()
    for row, want in zip(x, ref):
        np.testing.assert_allclose(mlp(row), want, atol=2e-5)
        np.testing.assert_allclose(onnx(row), want, atol=2e-5)


def test_the_export_writes_the_files_the_runtime_looks_for(exported, tmp_path):
    """Each backend's file of ``POLICY_FILES`` is what export_policy writes and what ``policy_file`` picks;
    ``has_policy`` sees a folder with either file and not one with neither."""
    out, _, _ = exported
    for backend, name in deploy.POLICY_FILES.items():
        assert (out / name).is_file() and deploy.policy_file(out, backend) == (out / name, backend)
        alone = tmp_path / backend
        alone.mkdir()
        assert not deploy.has_policy(alone)
        (alone / name).write_bytes((out / name).read_bytes())
        assert deploy.has_policy(alone) and deploy.policy_file(alone)[0] == alone / name
    assert set(deploy.POLICY_FILES) == set(values(PolicyBackend)) - {"auto"}


def test_controller_runs_the_loop(exported):
    """step(): observation with the measured joint positions as the first previous targets, then the policy, then
    the action map, whose commanded targets are the next step's previous targets; reset() starts over."""
    out, cfg, _ = exported
    ctl = deploy.Controller.load(out, config=cfg, backend="numpy")
    layout = ctl.layout
    policy, am = deploy.Policy.load(out, "numpy"), deploy.ActionMap("FL")
    manual = deploy.Observation(layout)
    rng = np.random.default_rng(2)
    n = layout.num_controlled

    def readings():
        return deploy.Readings(
            joint_pos=rng.normal(size=n) * 0.1,
            joint_vel=rng.normal(size=n),
            gyro=rng.normal(size=3),
            gravity=np.array([0.0, 0.0, -1.0]),
            board_angle=0.05,
            board_rate=-0.2,
            roller_offset=0.01,
        )

    for _episode in range(2):
        prev = None
        for t in range(3):
            r = readings()
            targets = ctl.step(r)
            prev = r.joint_pos.copy() if prev is None else prev
            obs = manual(r, prev, reset=t == 0)
            np.testing.assert_array_equal(ctl.obs, obs)
            want, prev = am.targets(policy(obs))
            np.testing.assert_array_equal(targets, want)
        ctl.reset()
    (out.parent / "config.yaml").write_text(json.dumps(cfg))  # JSON is YAML: the default config beside the folder
    assert deploy.Controller.load(out).layout == layout


@pytest.mark.parametrize(
    "case",
    ["obs", "history", "latency", "missing", "size", "state", "actions", "backend", "npz", "onnx", "policy_size"],
)
def test_bad_input(case, exported, tmp_path):
    out, cfg, _ = exported
    lay = deploy.ObservationLayout("FL", "deployable", board_imu=True)
    ok = deploy.Readings(
        joint_pos=np.zeros(10),
        joint_vel=np.zeros(10),
        gyro=np.zeros(3),
        gravity=np.zeros(3),
        board_angle=0.0,
        board_rate=0.0,
    )
    calls, pattern = {
        "obs": (lambda: deploy.ObservationLayout("FL", "camera"), r"obs='camera' is not allowed"),
        "history": (lambda: deploy.ObservationLayout("FL", "deployable", history=17), r"obs_history=17 is not"),
        "latency": (lambda: deploy.Observation(lay, latency=2), r"obs_latency=2 is not allowed"),
        "missing": (
            lambda: deploy.Observation(lay)(
                deploy.Readings(np.zeros(10), np.zeros(10), np.zeros(3), np.zeros(3)), np.zeros(10)
            ),
            r"has board_imu_angle but the readings give none",
        ),
        "size": (lambda: deploy.Observation(lay)(ok, np.zeros(9)), r"prev_target: expected 10 values, got 9"),
        "state": (
            lambda: deploy.Observation(deploy.ObservationLayout("FL"))(ok, np.zeros(10)),
            r"needs readings.state",
        ),
        "actions": (lambda: deploy.ActionMap("PL").targets(np.zeros(10)), r"expected 6 actions for mode PL, got 10"),
        "backend": (lambda: deploy.Policy.load(out, "tflite"), r"backend='tflite' is not allowed"),
        "npz": (lambda: deploy.Policy.load(tmp_path, "numpy"), r"no policy.npz at"),
        "onnx": (lambda: deploy.Policy.load(tmp_path, "onnx"), r"no policy.onnx at .* with backend=numpy\)$"),
        "policy_size": (
            lambda: deploy.Controller(lay, deploy.Policy.load(out, "numpy")),
            r"takes 78 observations and gives 10 actions; the layout .* has 38",
        ),
    }[case]
    with pytest.raises(ValueError, match=pattern):
        calls()


# ---------------------------------------------------------------------------------------------------- imports
def test_runtime_runs_without_warp_torch_mujoco_or_onnxruntime(tmp_path):
    """A fresh interpreter that cannot import warp, torch, newton, mujoco or onnxruntime imports balance.deploy,
    builds both observation variants, runs a numpy policy.npz in the controller and maps actions to targets."""
    rng = np.random.default_rng(0)
    n_obs, n_act = 2 * (3 * 12 + 6 + 2), get_mode("PLS-R").num_actions
    np.savez(
        tmp_path / "policy.npz",
        layers=np.array(["linear", "elu", "linear"]),
        weight_0=rng.normal(size=(16, n_obs)).astype(np.float32),
        bias_0=np.zeros(16, np.float32),
        param_1=np.float32(1.0),
        weight_2=rng.normal(size=(n_act, 16)).astype(np.float32),
        bias_2=np.zeros(n_act, np.float32),
    )
    out = run_numpy_only(
        f"""
        import numpy as np
        from balance import deploy

        lay = deploy.ObservationLayout("PLS-R", "deployable", board_imu=True, history=2)
        ctl = deploy.Controller(lay, deploy.Policy.load({str(tmp_path)!r}))
        n = lay.num_controlled
        r = deploy.Readings(joint_pos=np.full(n, 0.1), joint_vel=np.zeros(n), gyro=np.zeros(3),
                            gravity=np.array([0.0, 0.0, -1.0]), board_angle=0.0, board_rate=0.0)
        targets = [ctl.step(r) for _ in range(3)][-1]
        pose = deploy.BodyPose(np.array([0.0, 0.0, 0.7]), np.array([0.0, 0.0, 0.0, 1.0]))
        s = deploy.PrivilegedState(pose, np.zeros(3), np.zeros(3), np.zeros(3), pose, np.zeros(3), np.zeros(3))
        paper = deploy.Observation(deploy.ObservationLayout("PLS-R"))(
            deploy.simulated_readings(r.joint_pos, r.joint_vel, s), r.joint_pos)
        RESULT = {{"targets": targets.tolist(), "obs": len(ctl.obs), "backend": ctl.policy.backend,
                  "paper": len(paper), "up_proj": float(paper[3 * n + 16])}}
        """,
        cwd=tmp_path,
    )
    assert out["loaded"] == [] and out["backend"] == "numpy" and out["obs"] == n_obs
    assert out["paper"] == get_mode("PLS-R").num_obs and out["up_proj"] == 1.0
    targets = np.array(out["targets"])
    lower, upper = np.array([j.lower for j in spec.REVOLUTE_JOINTS]), np.array([j.upper for j in spec.REVOLUTE_JOINTS])
    assert targets.shape == (23,) and np.isfinite(targets).all()
    assert (targets >= lower).all() and (targets <= upper).all()
    assert np.abs(targets[get_mode("PLS-R").ctrl_joint]).max() > 0
