"""Policy export for deployment: ONNX (single file, dynamic batch), TorchScript and the weights for numpy
(``policy.npz``, :class:`balance.deploy.MlpPolicy` / :class:`balance.deploy.RecurrentPolicy`), observation normalizer
folded in.

The exported model maps the flat ``policy`` observation (B, num_obs) to the deterministic action (B, num_actions),
the mean of the Gaussian policy, exactly as ``MLPModel(obs)`` does at evaluation time. The empirical normalizer
``(x - mean) / (std + eps)`` is folded into the first linear layer (``W' = W / (std + eps)``,
``b' = b - W' mean``), so the exported graph is the plain MLP. :func:`export_policy` checks every file against the
torch policy and returns the largest deviation.

A recurrent actor (rsl-rl ``RNNModel``: GRU or LSTM, then the MLP) is exported as a function of its state,
``(obs, h_in[, c_in]) -> (actions, h_out[, c_out])`` (:class:`FoldedRecurrentPolicy`): the runtime owns the memory
(zeros at the start of every episode, then the previous call's output), so one file serves any batch and any
episode boundary. Its normalizer is folded into the first recurrent layer's input weights in the same way
(``weight_ih_l0' = W / (std + eps)``, ``bias_ih_l0' = b_ih - W' mean``; exact for GRU and LSTM alike, since
``b_ih`` is added to ``W_ih x`` before any gate, outside the GRU's reset gate).
"""

from __future__ import annotations

import contextlib
import copy
import io
import logging
import sys
import warnings
from pathlib import Path

import numpy as np
import torch
from torch import nn


def normalizer_stats(actor) -> tuple[torch.Tensor, torch.Tensor, float] | None:
    """The actor's observation normalizer as float64 CPU vectors ``(mean, std, eps)``: it computes
    ``(x - mean) / (std + eps)``; None for an actor without one."""
    if not getattr(actor, "obs_normalization", False):
        return None
    norm = actor.obs_normalizer
    return norm._mean.detach().cpu().double().reshape(-1), norm._std.detach().cpu().double().reshape(-1), norm.eps


class FoldedPolicy(nn.Module):
    """The actor's MLP with its observation normalizer folded into the first ``nn.Linear``."""

    def __init__(self, actor):
        super().__init__()
        mlp = copy.deepcopy(actor.mlp).cpu().float()
        first = mlp[0]
        if not isinstance(first, nn.Linear):
            raise TypeError(f"expected the MLP to start with nn.Linear, got {type(first).__name__}")
        stats = normalizer_stats(actor)
        if stats is not None:
            mean, std, eps = stats
            scale = 1.0 / (std + eps)
            w = first.weight.detach().double()
            with torch.no_grad():
                first.bias.copy_((first.bias.detach().double() - (w * scale) @ mean).float())
                first.weight.copy_((w * scale).float())
        self.mlp = mlp
        self.head = (
            actor.distribution.as_deterministic_output_module() if actor.distribution is not None else nn.Identity()
        )
        self.num_obs = int(actor.obs_dim)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.mlp(obs))


class FoldedRecurrentPolicy(nn.Module):
    """A recurrent actor (rsl-rl ``RNNModel``) as a function of its state, normalizer folded into the first
    recurrent layer's input weights, then the MLP and the deterministic head.

    ``forward(obs (B, num_obs), h_in (L, B, H)) -> (actions (B, num_actions), h_out (L, B, H))`` for a GRU,
    ``forward(obs, h_in, c_in) -> (actions, h_out, c_out)`` for an LSTM (L layers of H units): one control step of
    B envs, the state passed in and out rather than kept, so ONNX, TorchScript and a robot's runtime share one
    graph and the caller decides where an episode starts (zeros). ``FoldedRecurrentPolicy(actor)`` is an instance
    of the subclass for the actor's ``nn.GRU`` or ``nn.LSTM``."""

    rnn_type = ""
    state_names: tuple = ()

    def __new__(cls, actor=None):
        if cls is FoldedRecurrentPolicy and actor is not None:  # not when copy or pickle make an empty instance
            rnn = getattr(getattr(actor, "rnn", None), "rnn", None)
            kinds = {nn.GRU: _FoldedGru, nn.LSTM: _FoldedLstm}
            if type(rnn) not in kinds:
                raise TypeError(f"expected the actor's rnn.rnn to be nn.GRU or nn.LSTM, got {type(rnn).__name__}")
            cls = kinds[type(rnn)]
        return super().__new__(cls)

    def __init__(self, actor):
        super().__init__()
        rnn = copy.deepcopy(actor.rnn.rnn).cpu().float()
        if rnn.batch_first or rnn.bidirectional or getattr(rnn, "proj_size", 0):
            raise TypeError("expected a unidirectional, sequence-first recurrent layer without projections")
        if not rnn.bias:
            raise TypeError("expected the recurrent layers to have biases (the normalizer folds into bias_ih_l0)")
        stats = normalizer_stats(actor)
        if stats is not None:
            mean, std, eps = stats
            scale = 1.0 / (std + eps)
            w = rnn.weight_ih_l0.detach().double() * scale
            with torch.no_grad():
                rnn.bias_ih_l0.copy_((rnn.bias_ih_l0.detach().double() - w @ mean).float())
                rnn.weight_ih_l0.copy_(w.float())
        self.rnn = rnn
        self.mlp = copy.deepcopy(actor.mlp).cpu().float()
        self.head = (
            actor.distribution.as_deterministic_output_module() if actor.distribution is not None else nn.Identity()
        )
        self.num_obs = int(actor.obs_dim)
        self.hidden_dim = int(rnn.hidden_size)
        self.num_layers = int(rnn.num_layers)
        if rnn.input_size != self.num_obs:
            raise TypeError(f"the recurrent layer takes {rnn.input_size} inputs, the actor {self.num_obs}")

    def zero_state(self, batch: int) -> tuple[torch.Tensor, ...]:
        """The state at the start of an episode: zeros (L, batch, H) for each of ``state_names``."""
        return tuple(torch.zeros(self.num_layers, batch, self.hidden_dim) for _ in self.state_names)


class _FoldedGru(FoldedRecurrentPolicy):
    rnn_type = "gru"
    state_names = ("h",)

    def forward(self, obs: torch.Tensor, h_in: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x, h = self.rnn(obs.unsqueeze(0), h_in)
        return self.head(self.mlp(x.squeeze(0))), h


class _FoldedLstm(FoldedRecurrentPolicy):
    rnn_type = "lstm"
    state_names = ("h", "c")

    def forward(
        self, obs: torch.Tensor, h_in: torch.Tensor, c_in: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x, (h, c) = self.rnn(obs.unsqueeze(0), (h_in, c_in))
        return self.head(self.mlp(x.squeeze(0))), h, c


#: torch activation modules without parameters -> their name in policy.npz
_NUMPY_ACTIVATIONS = {
    nn.SELU: "selu",
    nn.ReLU: "relu",
    nn.Tanh: "tanh",
    nn.Sigmoid: "sigmoid",
    nn.SiLU: "silu",
    nn.Identity: "identity",
}


def numpy_layers(model: FoldedPolicy | FoldedRecurrentPolicy) -> dict[str, np.ndarray] | None:
    """The folded MLP as the arrays of ``policy.npz`` (:class:`balance.deploy.MlpPolicy`), or None when a module
    or the output head has no numpy counterpart there (of a recurrent policy: the MLP after the recurrent layers)."""
    if not isinstance(model.head, nn.Identity) and type(model.head).__name__ != "_IdentityDeterministicOutput":
        return None
    kinds, arrays = [], {}
    for i, m in enumerate(model.mlp):
        if isinstance(m, nn.Linear):
            kinds.append("linear")
            arrays[f"weight_{i}"] = m.weight.detach().cpu().float().numpy()
            arrays[f"bias_{i}"] = (
                m.bias.detach().cpu().float().numpy() if m.bias is not None else np.zeros(m.out_features, np.float32)
            )
        elif isinstance(m, nn.ELU):
            kinds.append("elu")
            arrays[f"param_{i}"] = np.float32(m.alpha)
        elif isinstance(m, nn.LeakyReLU):
            kinds.append("leaky_relu")
            arrays[f"param_{i}"] = np.float32(m.negative_slope)
        elif type(m) in _NUMPY_ACTIVATIONS:
            kinds.append(_NUMPY_ACTIVATIONS[type(m)])
        else:
            return None
    arrays["layers"] = np.array(kinds)
    return arrays


def numpy_rnn(model: FoldedRecurrentPolicy) -> dict[str, np.ndarray]:
    """The folded recurrent layers as the arrays of a recurrent ``policy.npz`` (:class:`balance.deploy.RecurrentPolicy`,
    beside :func:`numpy_layers`' MLP): ``rnn_type`` (``gru`` or ``lstm``), ``rnn_num_layers``, ``rnn_hidden_dim`` and
    per layer l torch's ``rnn_weight_ih_<l>`` (G H, inputs), ``rnn_weight_hh_<l>`` (G H, H), ``rnn_bias_ih_<l>``,
    ``rnn_bias_hh_<l>`` (G H,), gates stacked in torch's order (GRU r, z, n: G = 3; LSTM i, f, g, o: G = 4)."""
    arrays = {
        "rnn_type": np.array(model.rnn_type),
        "rnn_num_layers": np.int64(model.num_layers),
        "rnn_hidden_dim": np.int64(model.hidden_dim),
    }
    for layer in range(model.num_layers):
        for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh"):
            arrays[f"rnn_{name}_{layer}"] = getattr(model.rnn, f"{name}_l{layer}").detach().cpu().float().numpy()
    return arrays


def _onnx_session(path: Path):
    """``(run(output names, feeds) -> outputs, runtime)`` of an ONNX file: onnxruntime's CPU provider, or onnx's
    reference evaluator where onnxruntime is not installed."""
    try:
        import onnxruntime as ort

        return ort.InferenceSession(str(path), providers=["CPUExecutionProvider"]).run, "onnxruntime"
    except ImportError:
        import onnx
        from onnx.reference import ReferenceEvaluator

        return ReferenceEvaluator(onnx.load(str(path))).run, "onnx.reference"


def _onnx_run(path: Path, x: np.ndarray) -> tuple[np.ndarray, str]:
    run, runtime = _onnx_session(path)
    return run(["actions"], {"obs": x})[0], runtime


def _save(model: nn.Module, example: tuple, onnx_path: Path, jit_path: Path, names: tuple, dims: tuple) -> None:
    """``model`` as ONNX (opset 18, one file; ``names``: (inputs, outputs); ``dims``: each input's dynamic
    dimensions) and as TorchScript, the exporter's notices kept off the console unless it fails."""
    log = io.StringIO()
    onnx_logger = logging.getLogger("torch.onnx")
    level = onnx_logger.level
    onnx_logger.setLevel(logging.ERROR)  # "torchvision is not installed" notices
    try:
        with torch.no_grad(), contextlib.redirect_stdout(log), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                model,
                example,
                str(onnx_path),
                input_names=list(names[0]),
                output_names=list(names[1]),
                opset_version=18,
                external_data=False,
                dynamo=True,
                dynamic_shapes=dims,
                verbose=False,
            )
            torch.jit.script(model).save(str(jit_path))
    except Exception:
        sys.stderr.write(log.getvalue())
        raise
    finally:
        onnx_logger.setLevel(level)


def _load_jit(path: Path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load is deprecated in torch >= 2.10
        return torch.jit.load(str(path))


def _onnx_obs_shape(path: Path) -> list:
    import onnx

    return [d.dim_param or d.dim_value for d in onnx.load(str(path)).graph.input[0].type.tensor_type.shape.dim]


def random_obs(actor, *shape: int, generator: torch.Generator, scale: float = 1.0) -> torch.Tensor:
    """Random observations for the export's check: ``scale`` x N(0, 1) in the actor's normalized input, i.e. the
    normalizer's ``mean + std x`` that (raw ``scale`` x N(0, 1) for an actor without a normalizer), so the check
    runs the policy on inputs of the sizes it was trained on. Raw N(0, 1) inputs are tens of thousands of stds out
    where an observation's std is small (a trained normalizer's smallest is ~1e-4): the outputs grow to ~1e3 and
    float32's last bits alone exceed any useful tolerance."""
    z = scale * torch.randn(*shape, generator=generator)
    stats = normalizer_stats(actor)
    return z if stats is None else stats[0].float() + stats[1].float() * z


def export_policy(actor, out_dir: Path, sample_obs: torch.Tensor | None = None, atol: float = 1e-4) -> dict:
    """Write ``out_dir/policy.onnx``, ``out_dir/policy.pt`` and (an MLP of known layers) ``out_dir/policy.npz``;
    check them against ``actor`` (eval mode) on ``sample_obs`` (real observations, if given) and random ones
    (:func:`random_obs`).
    Raises ``RuntimeError`` on a mismatch. :func:`write_manifest` describes the folder.

    A recurrent actor (``actor.is_recurrent``) is exported as :class:`FoldedRecurrentPolicy` and checked on
    observation sequences (:func:`_check_sequences`); ``sample_obs`` is then (T, B, num_obs), T steps of B envs,
    or (N, num_obs), N steps of one env. The returned ``recurrent`` entry describes its state (None for an MLP)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    if getattr(actor, "is_recurrent", False):
        return _export_recurrent(actor, out_dir, sample_obs, atol)
    model = FoldedPolicy(actor).eval()
    n = model.num_obs
    onnx_path, jit_path, npz_path = out_dir / "policy.onnx", out_dir / "policy.pt", out_dir / "policy.npz"
    _save(model, (torch.zeros(2, n),), onnx_path, jit_path, (["obs"], ["actions"]), ({0: torch.export.Dim("batch")},))
    layers = numpy_layers(model)
    npz_path.unlink(missing_ok=True)
    if layers is not None:
        np.savez(npz_path, **layers)

    g = torch.Generator().manual_seed(0)
    xs = [random_obs(actor, 7, n, generator=g, scale=3.0), random_obs(actor, 1, n, generator=g)]
    if sample_obs is not None:
        xs.append(sample_obs.detach().float().cpu().reshape(-1, n)[:64])
    x = torch.cat([xs[0], xs[2]]) if len(xs) > 2 else xs[0]
    from tensordict import TensorDict

    live = copy.deepcopy(actor).cpu().eval()
    with torch.inference_mode():
        ref = live(TensorDict({"policy": x}, batch_size=[x.shape[0]])).numpy()
        ref1 = live(TensorDict({"policy": xs[1]}, batch_size=[1])).numpy()
    jit = _load_jit(jit_path)
    with torch.inference_mode():
        jit_out = jit(x).numpy()
    onnx_out, runtime = _onnx_run(onnx_path, x.numpy())
    onnx_out1, _ = _onnx_run(onnx_path, xs[1].numpy())  # batch 1: the batch dimension is dynamic
    err = {
        "torchscript": float(np.abs(jit_out - ref).max()),
        "onnx": float(max(np.abs(onnx_out - ref).max(), np.abs(onnx_out1 - ref1).max())),
    }
    if layers is not None:
        from .deploy import MlpPolicy

        mlp = MlpPolicy(npz_path)
        err["numpy"] = float(np.abs(np.stack([mlp(row) for row in x.numpy()]) - ref).max())
    return _checked_info(
        (onnx_path, jit_path, npz_path if layers is not None else None),
        n,
        int(ref.shape[1]),
        input="obs (batch, num_obs): the env's 'policy' observation, unnormalized",
        output="actions (batch, num_actions): the policy mean, before the env's clipping",
        normalizer="folded into the first linear layer",
        recurrent=None,
        runtime=runtime,
        checked=int(x.shape[0]),
        err=err,
        atol=atol,
    )


def _checked_info(paths, num_obs, num_actions, *, input, output, normalizer, recurrent, runtime, checked, err, atol):
    """The export's description (what the manifest's ``policy`` entry is built from) once the exports matched the
    torch policy on ``checked`` samples; a max abs error ``err`` above ``atol`` raises instead."""
    bad = {k: v for k, v in err.items() if not v <= atol}
    if bad:
        raise RuntimeError(f"exported policy does not match the torch policy: max abs error {bad} > {atol}")
    onnx_path, jit_path, npz_path = paths
    return {
        "onnx": str(onnx_path),
        "onnx_input_shape": _onnx_obs_shape(onnx_path),
        "torchscript": str(jit_path),
        "numpy": None if npz_path is None else str(npz_path),
        "num_obs": num_obs,
        "num_actions": num_actions,
        "input": input,
        "output": output,
        "normalizer": normalizer,
        "recurrent": recurrent,
        "onnx_runtime": runtime,
        "checked_samples": checked,
        "max_abs_error": err,
        "atol": atol,
    }


#: one check sequence: observations (T, B, num_obs) and {step t: the envs whose episode starts at t (state zeroed)}
Sequence = tuple[torch.Tensor, dict[int, list[int]]]


def _check_sequences(actor, n: int, sample_obs: torch.Tensor | None) -> list[Sequence]:
    """The recurrent check's observation sequences (:func:`random_obs` of ``actor``): 12 steps of 4 envs (large
    inputs); 12 steps of 4 envs with env 1's episode starting again at step 6 (its state zeroed, the others' kept);
    12 steps of one env (batch 1: the batch dimension is dynamic); and ``sample_obs`` (up to 64 steps of up to 8
    envs)."""
    g = torch.Generator().manual_seed(0)
    seqs = [
        (random_obs(actor, 12, 4, n, generator=g, scale=3.0), {}),
        (random_obs(actor, 12, 4, n, generator=g), {6: [1]}),
        (random_obs(actor, 12, 1, n, generator=g), {}),
    ]
    if sample_obs is not None:
        s = sample_obs.detach().float().cpu()
        s = s[:64, :8] if s.dim() == 3 else s.reshape(-1, n)[:64, None]
        seqs.append((s.reshape(s.shape[0], s.shape[1], n), {}))
    return seqs


def _live_steps(actor, seqs: list[Sequence]) -> list[list[tuple]]:
    """The reference: (actions, h[, c]) after every step of every sequence, of the torch actor itself (a CPU copy,
    eval mode) called one step at a time with the memory it keeps: ``reset()`` at each sequence's start,
    ``reset(dones)`` where an env's episode starts again."""
    from tensordict import TensorDict

    live = copy.deepcopy(actor).cpu().eval()
    out = []
    with torch.inference_mode():
        for x, resets in seqs:
            live.reset()
            steps = []
            for t in range(x.shape[0]):
                if t in resets:
                    dones = torch.zeros(x.shape[1])
                    dones[resets[t]] = 1.0
                    live.reset(dones)
                a = live(TensorDict({"policy": x[t]}, batch_size=[x.shape[1]]))
                state = live.get_hidden_state()
                state = state if isinstance(state, tuple) else (state,)
                steps.append(tuple(v.numpy().copy() for v in (a, *state)))
            out.append(steps)
    return out


def _functional_steps(step, zero_state, seqs: list[Sequence]) -> list[list[tuple]]:
    """(actions, h[, c]) after every step of a functional export, ``step(obs, *state) -> (actions, *state)`` on
    numpy arrays, the state zeros (``zero_state(batch)``) at each sequence's start and for an env starting again."""
    out = []
    for x, resets in seqs:
        state = zero_state(x.shape[1])
        steps = []
        for t in range(x.shape[0]):
            if t in resets:
                state = [v.copy() for v in state]  # the step before keeps its own
                for v in state:
                    v[:, resets[t]] = 0.0
            a, *state = (np.array(v, dtype=np.float32) for v in step(x[t].numpy(), *state))
            steps.append((a, *state))
        out.append(steps)
    return out


def _numpy_steps(npz_path: Path, seqs: list[Sequence]) -> list[list[tuple]]:
    """(actions, h[, c]) after every step of :class:`balance.deploy.RecurrentPolicy`, as a robot runs it: one
    policy per env, one observation per call, ``reset()`` at an episode's start."""
    from .deploy import RecurrentPolicy

    out = []
    for x, resets in seqs:
        envs = [RecurrentPolicy(npz_path) for _ in range(x.shape[1])]
        steps = []
        for t in range(x.shape[0]):
            for e in resets.get(t, ()):
                envs[e].reset()
            a = np.stack([p(row) for p, row in zip(envs, x[t].numpy())])
            steps.append((a, *(np.stack(s, axis=1) for s in zip(*(p.state for p in envs)))))
        out.append(steps)
    return out


def _max_error(ref: list[list[tuple]], got: list[list[tuple]]) -> float:
    return float(max(np.abs(g - r).max() for rs, gs in zip(ref, got) for rt, gt in zip(rs, gs) for r, g in zip(rt, gt)))


def _export_recurrent(actor, out_dir: Path, sample_obs, atol: float) -> dict:
    """:func:`export_policy` of a recurrent actor: :class:`FoldedRecurrentPolicy` as ONNX (inputs ``obs``,
    ``h_in``[, ``c_in``], outputs ``actions``, ``h_out``[, ``c_out``]; batch dynamic: dim 0 of obs, dim 1 of the
    states), TorchScript of the same function and (known MLP layers) ``policy.npz``; each checked on
    :func:`_check_sequences` against the torch actor, actions and states, within ``atol``."""
    model = FoldedRecurrentPolicy(actor).eval()
    n, names = model.num_obs, model.state_names
    onnx_path, jit_path, npz_path = out_dir / "policy.onnx", out_dir / "policy.pt", out_dir / "policy.npz"
    batch = torch.export.Dim("batch")
    state_in, state_out = [f"{s}_in" for s in names], [f"{s}_out" for s in names]
    _save(
        model,
        (torch.zeros(2, n), *model.zero_state(2)),
        onnx_path,
        jit_path,
        (["obs", *state_in], ["actions", *state_out]),
        ({0: batch}, *({1: batch} for _ in names)),
    )
    layers = numpy_layers(model)
    npz_path.unlink(missing_ok=True)
    if layers is not None:
        np.savez(npz_path, **layers, **numpy_rnn(model))

    seqs = _check_sequences(actor, n, sample_obs)
    ref = _live_steps(actor, seqs)

    def zero_state(b):
        return [v.numpy() for v in model.zero_state(b)]

    jit = _load_jit(jit_path)

    def jit_step(x, *state):
        with torch.inference_mode():
            return [v.numpy() for v in jit(torch.from_numpy(x), *(torch.from_numpy(v) for v in state))]

    run, runtime = _onnx_session(onnx_path)

    def onnx_step(x, *state):
        return run(["actions", *state_out], {"obs": x, **dict(zip(state_in, state))})

    err = {
        "torchscript": _max_error(ref, _functional_steps(jit_step, zero_state, seqs)),
        "onnx": _max_error(ref, _functional_steps(onnx_step, zero_state, seqs)),
    }
    if layers is not None:
        err["numpy"] = _max_error(ref, _numpy_steps(npz_path, seqs))
    shape = [model.num_layers, "batch", model.hidden_dim]
    dims = "(num_layers, batch, hidden_dim)"
    return _checked_info(
        (onnx_path, jit_path, npz_path if layers is not None else None),
        n,
        int(ref[0][0][0].shape[1]),
        input=(
            f"obs (batch, num_obs): the env's 'policy' observation, unnormalized; {', '.join(state_in)} {dims}: the "
            f"recurrent state, zeros at the start of every episode, then the previous step's {', '.join(state_out)}"
        ),
        output=(
            f"actions (batch, num_actions): the policy mean, before the env's clipping; {', '.join(state_out)} "
            f"{dims}: the recurrent state after this step, the next step's {', '.join(state_in)}"
        ),
        normalizer="folded into the first recurrent layer's input weights",
        recurrent={
            "type": model.rnn_type,
            "hidden_dim": model.hidden_dim,
            "num_layers": model.num_layers,
            "state": list(names),
            "state_shape": shape,
        },
        runtime=runtime,
        checked=int(sum(x.shape[0] * x.shape[1] for x, _ in seqs)),
        err=err,
        atol=atol,
    )


def action_mapping(mode_name: str) -> dict:
    """What :class:`balance.deploy.ActionMap` does for a mode, as data: per controlled joint the action driving it,
    its weight, mid range and scale (``target = mid + weight * clip(a[action], -1, 1) * scale``), the parallel
    followers, the held joints' targets, every joint's limits and PD gains (canonical order)."""
    from . import robot_spec as spec
    from .modes import get_mode

    m = get_mode(mode_name)
    kp, kd = m.gains()
    followers = [
        {"joint": m.controlled[i], "follows": m.actions[int(m.ctrl_action[i])], "weight": float(m.ctrl_weight[i])}
        for i in range(m.num_controlled)
        if m.controlled[i] != m.actions[int(m.ctrl_action[i])]
    ]
    return {
        "num_actions": m.num_actions,
        "scheme": m.scheme,
        "actions": list(m.actions),
        "clip": [-1.0, 1.0],
        "controlled_joints": list(m.controlled),
        "action_index": [int(i) for i in m.ctrl_action],
        "weight": [float(w) for w in m.ctrl_weight],
        "mid": [float(v) for v in m.ctrl_mid],
        "scale": [float(v) for v in m.ctrl_scale],
        "parallel_followers": followers,
        "held_joints": [spec.JOINT_NAMES[int(i)] for i in m.held_joint],
        "held_targets": [float(v) for v in m.held_target],
        "joint_names": list(spec.JOINT_NAMES),
        "lower": [float(j.lower) for j in spec.REVOLUTE_JOINTS],
        "upper": [float(j.upper) for j in spec.REVOLUTE_JOINTS],
        "kp": [float(v) for v in kp],
        "kd": [float(v) for v in kd],
        "targets": "PD targets of joint_names, each clamped to [lower, upper]",
    }


def observation_layout(run_cfg: dict) -> dict:
    """The policy's observation (:class:`balance.deploy.ObservationLayout` of the run config): variant, size and
    every term's slice (``[start, stop)``; older readings as ``<name>[t-k]``)."""
    from .deploy import ObservationLayout

    lay = ObservationLayout.from_config(run_cfg)
    return {
        "obs": lay.obs,
        "board_imu": lay.board_imu,
        "roller_sensor": lay.roller_sensor,
        "history": lay.history,
        "frame_size": lay.frame_size,
        "size": lay.size,
        "terms": [{"name": k, "start": s.start, "stop": s.stop} for k, s in lay.slices.items()],
    }


def write_manifest(
    out_dir: Path,
    info: dict,
    *,
    checkpoint: Path,
    checkpoint_sha256: str,
    iteration: int,
    run_cfg: dict,
    versions: dict,
) -> dict:
    """``out_dir/manifest.json``: what a third-party evaluator or a robot needs of an export (:func:`export_policy`'s
    ``info``): the checkpoint (relative to its run dir, the run dir relative to ``out_dir``) and its sha256, the
    iteration and mode, the observation layout, the action mapping, the folded normalizer, every file's sha256, the
    export check and the package versions; ``recurrent``: the recurrent state of a recurrent policy (its type, layers
    and state shape; None for an MLP). Returns the manifest."""
    from .outputs import relative, sha256

    out_dir, checkpoint = Path(out_dir), Path(checkpoint)
    files = {}
    for name in ("policy.onnx", "policy.pt", "policy.npz"):
        if (out_dir / name).is_file():
            files[name] = {"sha256": sha256(out_dir / name), "bytes": (out_dir / name).stat().st_size}
    manifest = {
        "checkpoint": checkpoint.name,
        "checkpoint_sha256": checkpoint_sha256,
        "run_dir": relative(checkpoint.parent, out_dir),
        "iteration": int(iteration),
        "mode": run_cfg["mode"],
        "board_attach": run_cfg.get("board_attach"),
        "reward": run_cfg.get("reward"),
        "train_seed": run_cfg.get("seed"),
        "observation": observation_layout(run_cfg),
        "actions": action_mapping(run_cfg["mode"]),
        "input": info["input"],
        "output": info["output"],
        "normalizer": info["normalizer"],
        "normalizer_folded": True,
        "recurrent": info.get("recurrent"),
        "onnx_input_shape": info["onnx_input_shape"],
        "num_obs": info["num_obs"],
        "num_actions": info["num_actions"],
        "files": files,
        "check": {
            "max_abs_error": info["max_abs_error"],
            "atol": info["atol"],
            "onnx_runtime": info["onnx_runtime"],
            "checked_samples": info["checked_samples"],
        },
        "versions": versions,
    }
    from .outputs import write_json

    write_json(out_dir / "manifest.json", manifest)
    return manifest
