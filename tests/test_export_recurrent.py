"""The export and the robot runtime of a recurrent actor (rsl-rl's RNNModel: GRU or LSTM of 1 or 2 layers, then the
MLP), CPU: every exported file against the torch actor stepped one call at a time over observation sequences (with
an episode starting again mid-sequence), the numpy GRU / LSTM cells against torch and an independent reference of
torch's equations, Policy.load's memory and reset(), the manifest, the controller loop, bad input, and that the MLP
export says it is not recurrent."""

import copy
import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from _numpy_only import run_numpy_only
from rsl_rl.models import MLPModel, RNNModel
from tensordict import TensorDict

from balance import deploy
from balance.export import FoldedRecurrentPolicy, export_policy, numpy_layers, write_manifest
from balance.modes import get_mode

ROOT = Path(__file__).resolve().parents[1]
RUN_CFG = {"mode": "PLS-R", "obs": "deployable", "seed": 3, "env": {"board_imu": True, "obs_history": 1}}
LAYOUT = deploy.ObservationLayout.from_config(RUN_CFG)
N_OBS, N_ACT = LAYOUT.size, get_mode("PLS-R").num_actions
HIDDEN = 24
CASES = [("gru", 1), ("gru", 2), ("lstm", 1), ("lstm", 2)]
DIST = {"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"}


def _with_statistics(actor, seed):
    """The normalizer updated (train mode) on data of a mean and spread of their own per entry, so that folding it
    into the weights is tested; the actor returned in eval mode."""
    g = torch.Generator().manual_seed(seed)
    mean, std = 2.0 * torch.randn(N_OBS, generator=g), 0.2 + 3.0 * torch.rand(N_OBS, generator=g)
    actor.train()
    data = mean + std * torch.randn(512, N_OBS, generator=g)
    actor.update_normalization(TensorDict({"policy": data}, batch_size=[512]))
    assert (actor.obs_normalizer._mean - mean).abs().max() < 1.0 and actor.obs_normalizer.count == 512
    return actor.eval()


def make_actor(rnn_type, layers, seed=0):
    torch.manual_seed(seed)
    obs = TensorDict({"policy": torch.zeros(1, N_OBS)}, batch_size=[1])
    actor = RNNModel(
        obs,
        {"actor": ["policy"]},
        "actor",
        N_ACT,
        hidden_dims=[32, 16],
        activation="elu",
        obs_normalization=True,
        distribution_cfg=DIST,
        rnn_type=rnn_type,
        rnn_hidden_dim=HIDDEN,
        rnn_num_layers=layers,
    )
    return _with_statistics(actor, seed)


def torch_steps(actor, xs: np.ndarray) -> np.ndarray:
    """The torch actor's actions over a sequence ``xs`` (T, B, num_obs), one call per step, memory from zero."""
    live = copy.deepcopy(actor).eval()
    live.reset()
    with torch.inference_mode():
        return np.stack(
            [
                live(TensorDict({"policy": torch.tensor(x, dtype=torch.float32)}, batch_size=[len(x)])).numpy()
                for x in xs
            ]
        )


@pytest.fixture(scope="module", params=CASES, ids=[f"{t}{n}" for t, n in CASES])
def exported(request, tmp_path_factory):
    """A recurrent actor exported with a manifest; sample observations as a (T, B, num_obs) sequence."""
    rnn_type, layers = request.param
    actor = make_actor(rnn_type, layers, seed=CASES.index(request.param))
    out = tmp_path_factory.mktemp(f"{rnn_type}{layers}") / "exported"
    sample = torch.randn(10, 3, N_OBS, generator=torch.Generator().manual_seed(7))
    info = export_policy(actor, out, sample_obs=sample)
    manifest = write_manifest(
        out,
        info,
        checkpoint=out.parent / "model_5.pt",
        checkpoint_sha256="0" * 64,
        iteration=5,
        run_cfg=RUN_CFG,
        versions={"torch": torch.__version__},
    )
    return out, info, manifest, actor, rnn_type, layers


# ---------------------------------------------------------------------------------------------------- export
def test_every_file_matches_the_torch_actor_on_sequences(exported):
    """export_policy's own check (every file within atol over the sequences, states included) passed; and,
    independently of it, ONNX and TorchScript stepped over 8 steps of 3 envs, env 2's episode starting again at
    step 4, give the torch actor's actions (the torch actor: a fresh memory for env 2 from there)."""
    import onnxruntime as ort

    out, info, _, actor, rnn_type, layers = exported
    err = info["max_abs_error"]
    assert set(err) == {"torchscript", "onnx", "numpy"} and max(err.values()) < 1e-5, err
    assert info["checked_samples"] == 12 * 4 + 12 * 4 + 12 + 10 * 3 and info["onnx_runtime"] == "onnxruntime"
    assert info["onnx_input_shape"] == ["batch", N_OBS] and info["num_obs"] == N_OBS and info["num_actions"] == N_ACT
    assert info["numpy"] == str(out / "policy.npz") and not (out / "policy.onnx.data").exists()

    sess = ort.InferenceSession(str(out / "policy.onnx"), providers=["CPUExecutionProvider"])
    states = ["h", "c"] if rnn_type == "lstm" else ["h"]
    assert [(i.name, i.shape) for i in sess.get_inputs()] == [("obs", ["batch", N_OBS])] + [
        (f"{s}_in", [layers, "batch", HIDDEN]) for s in states
    ]
    assert [(o.name, o.shape) for o in sess.get_outputs()] == [("actions", ["batch", N_ACT])] + [
        (f"{s}_out", [layers, "batch", HIDDEN]) for s in states
    ]
    with np.load(out / "policy.npz") as f:
        keys = set(f.files)
        assert str(f["rnn_type"]) == rnn_type and int(f["rnn_num_layers"]) == layers
        assert int(f["rnn_hidden_dim"]) == HIDDEN
        w0 = f["rnn_weight_ih_0"]
    rnn_keys = {f"rnn_{k}_{i}" for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh") for i in range(layers)}
    mlp_keys = set(numpy_layers(FoldedRecurrentPolicy(actor)))
    assert keys == {"rnn_type", "rnn_num_layers", "rnn_hidden_dim"} | rnn_keys | mlp_keys
    assert not np.allclose(w0, actor.rnn.rnn.weight_ih_l0.detach().numpy(), atol=1e-3)  # the normalizer is in

    rng = np.random.default_rng(11)
    xs = (rng.normal(size=(8, 3, N_OBS)) * 2).astype(np.float32)
    want = torch_steps(actor, xs)  # envs 0 and 1 go on
    want[4:, 2] = torch_steps(actor, xs[4:, 2:3])[:, 0]  # env 2 starts over at step 4
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load is deprecated in torch >= 2.10
        jit = torch.jit.load(str(out / "policy.pt"))
    for backend in ("onnx", "torchscript"):
        state = [np.zeros((layers, 3, HIDDEN), np.float32) for _ in states]
        got = []
        for t, x in enumerate(xs):
            if t == 4:
                for s in state:
                    s[:, 2] = 0.0
            if backend == "onnx":
                a, *state = sess.run(None, {"obs": x, **{f"{n}_in": s for n, s in zip(states, state)}})
            else:
                with torch.inference_mode():
                    a, *state = (v.numpy().copy() for v in jit(torch.from_numpy(x), *map(torch.from_numpy, state)))
            got.append(a)
        np.testing.assert_allclose(np.stack(got), want, atol=2e-5, err_msg=backend)


def test_the_check_catches_a_wrong_file(tmp_path, monkeypatch):
    """A recurrent weight off by 0.01 in policy.npz alone: export_policy refuses it, naming the numpy backend."""
    from balance import export

    good = export.numpy_rnn

    def off(model):
        arrays = good(model)
        arrays["rnn_weight_hh_0"] = arrays["rnn_weight_hh_0"] + np.float32(0.01)
        return arrays

    monkeypatch.setattr(export, "numpy_rnn", off)
    with pytest.raises(RuntimeError, match=r"does not match the torch policy: max abs error \{'numpy': "):
        export_policy(make_actor("gru", 1), tmp_path)


def test_the_folded_policy_needs_a_recurrent_actor():
    obs = TensorDict({"policy": torch.zeros(1, N_OBS)}, batch_size=[1])
    mlp = MLPModel(obs, {"actor": ["policy"]}, "actor", N_ACT, hidden_dims=[8], obs_normalization=True)
    with pytest.raises(TypeError, match=r"expected the actor's rnn.rnn to be nn.GRU or nn.LSTM, got NoneType"):
        FoldedRecurrentPolicy(mlp)


# ---------------------------------------------------------------------------------------------------- numpy cells
def _sigmoid(x):
    return 1.0 / (1.0 + np.exp(-x))


def reference_rnn(rnn_type, weights, xs):
    """torch.nn.GRU / torch.nn.LSTM as their documentation writes them, in float64, over one sequence ``xs``
    (T, inputs) from zero state; ``weights``: per layer (weight_ih, weight_hh, bias_ih, bias_hh), gates stacked
    (GRU: r, z, n; LSTM: i, f, g, o). Returns the top layer's h at every step and the last (h, c) of every layer."""
    hid = weights[0][1].shape[1]
    h, c = np.zeros((len(weights), hid)), np.zeros((len(weights), hid))
    tops = []
    for x in xs:
        inp = np.asarray(x, np.float64)
        for layer, (w_ih, w_hh, b_ih, b_hh) in enumerate(weights):
            rows = [slice(k * hid, (k + 1) * hid) for k in range(w_ih.shape[0] // hid)]
            x_part = [w_ih[r].astype(np.float64) @ inp + b_ih[r] for r in rows]  # W_i* x + b_i*, per gate
            h_part = [w_hh[r].astype(np.float64) @ h[layer] + b_hh[r] for r in rows]  # W_h* h + b_h*
            if rnn_type == "gru":
                r = _sigmoid(x_part[0] + h_part[0])
                z = _sigmoid(x_part[1] + h_part[1])
                n = np.tanh(x_part[2] + r * h_part[2])
                h[layer] = (1.0 - z) * n + z * h[layer]
            else:
                i, f, g, o = (xp + hp for xp, hp in zip(x_part, h_part))
                c[layer] = _sigmoid(f) * c[layer] + _sigmoid(i) * np.tanh(g)
                h[layer] = _sigmoid(o) * np.tanh(c[layer])
            inp = h[layer]
        tops.append(h[-1].copy())
    return np.array(tops), h, c


@pytest.mark.parametrize("rnn_type,layers", CASES)
def test_numpy_cells_follow_torch(tmp_path, rnn_type, layers):
    """deploy.RecurrentPolicy (an identity linear layer after the recurrent ones, so its actions are the top
    layer's h), torch's nn.GRU / nn.LSTM and the reference above agree over 9 steps of inputs of std 2 (weights of
    std 0.6: the gates well into their nonlinear range); RecurrentPolicy's state is torch's (h_n, c_n)."""
    torch.manual_seed(layers + 10 * (rnn_type == "lstm"))
    inputs, hid = 7, 5
    rnn = (torch.nn.GRU if rnn_type == "gru" else torch.nn.LSTM)(inputs, hid, layers)
    with torch.no_grad():
        for p in rnn.parameters():
            p.normal_(0.0, 0.6)
    xs = np.random.default_rng(layers).normal(size=(9, inputs)).astype(np.float32) * 2
    with torch.no_grad():
        out, state = rnn(torch.from_numpy(xs)[:, None])
    state = state if isinstance(state, tuple) else (state,)
    weights = [
        tuple(getattr(rnn, f"{k}_l{i}").detach().numpy() for k in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"))
        for i in range(layers)
    ]
    arrays = {"rnn_type": np.array(rnn_type), "rnn_num_layers": np.int64(layers), "rnn_hidden_dim": np.int64(hid)}
    for i, w in enumerate(weights):
        arrays.update({f"rnn_{k}_{i}": v for k, v in zip(("weight_ih", "weight_hh", "bias_ih", "bias_hh"), w)})
    np.savez(
        tmp_path / "policy.npz",
        layers=np.array(["linear"]),
        weight_0=np.eye(hid, dtype=np.float32),
        bias_0=np.zeros(hid, np.float32),
        **arrays,
    )
    policy = deploy.Policy.load(tmp_path, "numpy")
    assert isinstance(policy, deploy.RecurrentPolicy) and policy.num_obs == inputs and policy.num_actions == hid
    got = np.stack([policy(x) for x in xs])
    ref, ref_h, ref_c = reference_rnn(rnn_type, weights, xs)
    assert got.dtype == np.float32 and np.abs(ref).max() > 0.2  # not a trivial output
    np.testing.assert_allclose(out[:, 0].numpy(), ref, atol=1e-5)  # the reference is torch's
    np.testing.assert_allclose(got, ref, atol=1e-5)
    np.testing.assert_allclose(policy.state[0], ref_h, atol=1e-5)
    np.testing.assert_allclose(policy.state[0], state[0][:, 0].numpy(), atol=1e-5)
    if rnn_type == "lstm":
        np.testing.assert_allclose(policy.state[1], ref_c, atol=1e-5)
        np.testing.assert_allclose(policy.state[1], state[1][:, 0].numpy(), atol=1e-5)
    assert len(policy.state) == (2 if rnn_type == "lstm" else 1)


# ---------------------------------------------------------------------------------------------------- runtime
@pytest.mark.parametrize("backend", ["numpy", "onnx"])
def test_loaded_policy_keeps_its_memory_and_reset_clears_it(exported, backend):
    """Policy.load gives the recurrent policy of the backend; 12 observations one call at a time give the torch
    actor's actions (its memory carried along: a fresh policy answers the second one otherwise); after reset()
    the next answer is a fresh policy's, bit for bit."""
    out, info, _, actor, _, _ = exported
    policy = deploy.Policy.load(out, backend)
    assert policy.is_recurrent and policy.backend == backend
    assert isinstance(policy, deploy.RecurrentPolicy if backend == "numpy" else deploy.OnnxPolicy)
    assert policy.num_obs == N_OBS and policy.num_actions == N_ACT
    assert policy.manifest["recurrent"] == info["recurrent"]
    rng = np.random.default_rng(3)
    xs = rng.normal(size=(12, N_OBS)) * 2
    got = np.stack([policy(x) for x in xs])
    np.testing.assert_allclose(got, torch_steps(actor, xs[:, None])[:, 0], atol=2e-5)
    assert np.abs(got[1] - deploy.Policy.load(out, backend)(xs[1])).max() > 1e-3
    policy.reset()
    assert all((s == 0).all() for s in policy.state)
    y = rng.normal(size=N_OBS)
    np.testing.assert_array_equal(policy(y), deploy.Policy.load(out, backend)(y))


def test_manifest_describes_the_state(exported):
    out, info, manifest, _, rnn_type, layers = exported
    man = json.loads((out / "manifest.json").read_text())
    states = ["h", "c"] if rnn_type == "lstm" else ["h"]
    want = {
        "type": rnn_type,
        "hidden_dim": HIDDEN,
        "num_layers": layers,
        "state": states,
        "state_shape": [layers, "batch", HIDDEN],
    }
    assert man["recurrent"] == info["recurrent"] == manifest["recurrent"] == want
    assert man["normalizer"] == "folded into the first recurrent layer's input weights" and man["normalizer_folded"]
    names = ", ".join(f"{s}_in" for s in states)
    assert (
        f"{names} (num_layers, batch, hidden_dim): the recurrent state, zeros at the start of every episode"
        in (man["input"])
    )
    assert f"{', '.join(f'{s}_out' for s in states)} (num_layers, batch, hidden_dim)" in man["output"]
    assert set(man["files"]) == {"policy.onnx", "policy.pt", "policy.npz"} and man["num_obs"] == N_OBS
    assert man["check"]["max_abs_error"] == info["max_abs_error"]


def test_controller_clears_the_memory_at_reset(exported):
    """Controller.load (the manifest's layout) with the numpy recurrent policy: each step is the observation,
    the policy with its memory and the action map, as done by hand; after reset() the same readings give the
    same targets again (the memory cleared), without it they do not."""
    out, *_ = exported
    ctl = deploy.Controller.load(out, backend="numpy")
    assert ctl.layout == LAYOUT and ctl.policy.is_recurrent
    rng = np.random.default_rng(4)
    n = LAYOUT.num_controlled
    readings = [
        deploy.Readings(
            joint_pos=rng.normal(size=n) * 0.1,
            joint_vel=rng.normal(size=n),
            gyro=rng.normal(size=3),
            gravity=np.array([0.0, 0.0, -1.0]),
            board_angle=0.05 * t,
            board_rate=-0.2,
        )
        for t in range(4)
    ]
    policy, manual, am = deploy.Policy.load(out, "numpy"), deploy.Observation(LAYOUT), deploy.ActionMap("PLS-R")
    prev, want = readings[0].joint_pos.copy(), []
    for t, r in enumerate(readings):
        targets, prev = am.targets(policy(manual(r, prev, reset=t == 0)))
        want.append(targets)
    episodes = []
    for _ in range(2):
        episodes.append([ctl.step(r) for r in readings])
        ctl.reset()
        assert all((s == 0).all() for s in ctl.policy.state)
    np.testing.assert_array_equal(np.array(episodes), np.array([want, want]))
    ctl.step(readings[0])
    ctl.prev_target = None  # a new episode for the observation only, the memory kept
    assert np.abs(ctl.step(readings[0]) - want[0]).max() > 1e-6


def test_runtime_runs_without_torch(exported):
    """A fresh interpreter that cannot import torch, warp, newton, mujoco or onnxruntime loads the recurrent
    export's controller (numpy) and steps it as this one does."""
    out, *_ = exported
    n = LAYOUT.num_controlled
    res = run_numpy_only(
        f"""
        import numpy as np
        from balance import deploy

        ctl = deploy.Controller.load({str(out)!r}, backend="numpy")
        r = deploy.Readings(joint_pos=np.full({n}, 0.1), joint_vel=np.zeros({n}), gyro=np.zeros(3),
                            gravity=np.array([0.0, 0.0, -1.0]), board_angle=0.02, board_rate=0.0)
        RESULT = {{"targets": [ctl.step(r).tolist() for _ in range(3)]}}
        """,
        cwd=out,
    )
    ctl = deploy.Controller.load(out, backend="numpy")
    reading = deploy.Readings(
        joint_pos=np.full(n, 0.1),
        joint_vel=np.zeros(n),
        gyro=np.zeros(3),
        gravity=np.array([0.0, 0.0, -1.0]),
        board_angle=0.02,
        board_rate=0.0,
    )
    assert res["loaded"] == []
    np.testing.assert_array_equal(np.array(res["targets"]), np.array([ctl.step(reading) for _ in range(3)]))


# ---------------------------------------------------------------------------------------------------- bad input
def _tampered(out, tmp_path, **change):
    with np.load(out / "policy.npz") as f:
        arrays = dict(f)
    for k, v in change.items():
        if v is None:
            del arrays[k]
        else:
            arrays[k] = v
    np.savez(tmp_path / "policy.npz", **arrays)
    return tmp_path / "policy.npz"


@pytest.mark.parametrize("case", ["rnn_type", "missing", "shape", "num_layers", "mlp", "obs", "manifest", "onnx"])
def test_bad_input(case, exported, tmp_path):
    out, *_ = exported

    def manifest_says_mlp():
        folder = tmp_path / "copy"
        folder.mkdir()
        for name in ("policy.npz", "policy.onnx", "policy.pt"):
            (folder / name).write_bytes((out / name).read_bytes())
        man = json.loads((out / "manifest.json").read_text())
        (folder / "manifest.json").write_text(json.dumps(dict(man, recurrent=None)))
        return deploy.Policy.load(folder, "numpy")

    def onnx_of_other_inputs():
        import onnx
        from onnx import TensorProto, helper

        x = helper.make_tensor_value_info
        graph = helper.make_graph(
            [helper.make_node("Identity", ["obs"], ["actions"]), helper.make_node("Identity", ["memory"], ["m"])],
            "g",
            [x("obs", TensorProto.FLOAT, [1, 4]), x("memory", TensorProto.FLOAT, [1, 4])],
            [x("actions", TensorProto.FLOAT, [1, 4]), x("m", TensorProto.FLOAT, [1, 4])],
        )
        onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), tmp_path / "policy.onnx")
        return deploy.OnnxPolicy(tmp_path / "policy.onnx")

    calls, pattern = {
        "rnn_type": (
            lambda: deploy.Policy.load(_tampered(out, tmp_path, rnn_type=np.array("transformer")), "numpy"),
            r"policy.npz: rnn_type 'transformer' is not allowed; allowed: gru, lstm$",
        ),
        "missing": (
            lambda: deploy.RecurrentPolicy(_tampered(out, tmp_path, rnn_bias_hh_0=None)),
            r"a recurrent policy.npz without rnn_bias_hh_0$",
        ),
        "shape": (
            lambda: deploy.RecurrentPolicy(_tampered(out, tmp_path, rnn_weight_hh_0=np.zeros((3, HIDDEN), np.float32))),
            r"recurrent layer 0 \(weight_ih, weight_hh, bias_ih, bias_hh\) has shapes .*\(3, 24\)",
        ),
        "num_layers": (
            lambda: deploy.RecurrentPolicy(_tampered(out, tmp_path, rnn_num_layers=np.int64(0))),
            r"rnn_num_layers 0 is not allowed; it must be at least 1$",
        ),
        "mlp": (
            lambda: deploy.MlpPolicy(out / "policy.npz"),
            r"is a recurrent policy; load it with RecurrentPolicy or Policy.load$",
        ),
        "obs": (lambda: deploy.Policy.load(out, "numpy")(np.zeros(3)), rf"expected {N_OBS} observations, got 3$"),
        "manifest": (manifest_says_mlp, r"policy.npz is a recurrent policy, its manifest says recurrent=None$"),
        "onnx": (onnx_of_other_inputs, r"is not an exported policy \(expected inputs 'obs' \[, 'h_in'"),
    }[case]
    with pytest.raises(ValueError, match=pattern) as e:
        calls()
    assert "\n" not in str(e.value)


# ---------------------------------------------------------------------------------------------------- the MLP
def test_mlp_export_is_not_recurrent(tmp_path):
    """An MLP actor's export: recurrent None in the info and the manifest; its policies have no memory
    (reset() changes nothing)."""
    torch.manual_seed(0)
    obs = TensorDict({"policy": torch.zeros(1, N_OBS)}, batch_size=[1])
    actor = MLPModel(
        obs, {"actor": ["policy"]}, "actor", N_ACT, hidden_dims=[16], obs_normalization=True, distribution_cfg=DIST
    )
    info = export_policy(_with_statistics(actor, 5), tmp_path)
    assert info["recurrent"] is None and info["normalizer"] == "folded into the first linear layer"
    man = write_manifest(
        tmp_path,
        info,
        checkpoint=tmp_path / "model_1.pt",
        checkpoint_sha256="0" * 64,
        iteration=1,
        run_cfg=RUN_CFG,
        versions={},
    )
    assert man["recurrent"] is None and json.loads((tmp_path / "manifest.json").read_text())["recurrent"] is None
    x = np.random.default_rng(0).normal(size=N_OBS)
    for backend, cls in (("numpy", deploy.MlpPolicy), ("onnx", deploy.OnnxPolicy)):
        policy = deploy.Policy.load(tmp_path, backend)
        assert type(policy) is cls and not policy.is_recurrent
        first = policy(x)
        policy(2 * x)
        policy.reset()
        np.testing.assert_array_equal(policy(x), first)
