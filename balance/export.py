"""Policy export for deployment: ONNX (single file, dynamic batch), TorchScript and the MLP's weights for numpy
(``policy.npz``, :class:`balance.deploy.MlpPolicy`), observation normalizer folded in.

The exported model maps the flat ``policy`` observation (B, num_obs) to the deterministic action (B, num_actions),
the mean of the Gaussian policy, exactly as ``MLPModel(obs)`` does at evaluation time. The empirical normalizer
``(x - mean) / (std + eps)`` is folded into the first linear layer (``W' = W / (std + eps)``,
``b' = b - W' mean``), so the exported graph is the plain MLP. :func:`export_policy` checks every file against the
torch policy and returns the largest deviation.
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


class FoldedPolicy(nn.Module):
    """The actor's MLP with its observation normalizer folded into the first ``nn.Linear``."""

    def __init__(self, actor):
        super().__init__()
        mlp = copy.deepcopy(actor.mlp).cpu().float()
        first = mlp[0]
        if not isinstance(first, nn.Linear):
            raise TypeError(f"expected the MLP to start with nn.Linear, got {type(first).__name__}")
        norm = actor.obs_normalizer
        if getattr(actor, "obs_normalization", False):
            mean = norm._mean.detach().cpu().double().reshape(-1)
            scale = 1.0 / (norm._std.detach().cpu().double().reshape(-1) + norm.eps)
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


#: torch activation modules without parameters -> their name in policy.npz
_NUMPY_ACTIVATIONS = {
    nn.SELU: "selu",
    nn.ReLU: "relu",
    nn.Tanh: "tanh",
    nn.Sigmoid: "sigmoid",
    nn.SiLU: "silu",
    nn.Identity: "identity",
}


def numpy_layers(model: FoldedPolicy) -> dict[str, np.ndarray] | None:
    """The folded MLP as the arrays of ``policy.npz`` (:class:`balance.deploy.MlpPolicy`), or None when a module
    or the output head has no numpy counterpart there."""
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


def _onnx_run(path: Path, x: np.ndarray) -> tuple[np.ndarray, str]:
    try:
        import onnxruntime as ort

        sess = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
        return sess.run(["actions"], {"obs": x})[0], "onnxruntime"
    except ImportError:
        import onnx
        from onnx.reference import ReferenceEvaluator

        return ReferenceEvaluator(onnx.load(str(path))).run(["actions"], {"obs": x})[0], "onnx.reference"


def export_policy(actor, out_dir: Path, sample_obs: torch.Tensor | None = None, atol: float = 1e-4) -> dict:
    """Write ``out_dir/policy.onnx``, ``out_dir/policy.pt`` and (an MLP of known layers) ``out_dir/policy.npz``;
    check them against ``actor`` (eval mode) on ``sample_obs`` (real observations, if given) and random ones.
    Raises ``RuntimeError`` on a mismatch. :func:`write_manifest` describes the folder."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    model = FoldedPolicy(actor).eval()
    n = model.num_obs
    onnx_path, jit_path, npz_path = out_dir / "policy.onnx", out_dir / "policy.pt", out_dir / "policy.npz"
    log = io.StringIO()
    onnx_logger = logging.getLogger("torch.onnx")
    level = onnx_logger.level
    onnx_logger.setLevel(logging.ERROR)  # "torchvision is not installed" notices
    try:
        with torch.no_grad(), contextlib.redirect_stdout(log), warnings.catch_warnings():
            warnings.simplefilter("ignore")
            torch.onnx.export(
                model,
                (torch.zeros(2, n),),
                str(onnx_path),
                input_names=["obs"],
                output_names=["actions"],
                opset_version=18,
                external_data=False,
                dynamo=True,
                dynamic_shapes=({0: torch.export.Dim("batch")},),
                verbose=False,
            )
            torch.jit.script(model).save(str(jit_path))
    except Exception:
        sys.stderr.write(log.getvalue())
        raise
    finally:
        onnx_logger.setLevel(level)
    layers = numpy_layers(model)
    npz_path.unlink(missing_ok=True)
    if layers is not None:
        np.savez(npz_path, **layers)

    g = torch.Generator().manual_seed(0)
    xs = [3.0 * torch.randn(7, n, generator=g), torch.randn(1, n, generator=g)]
    if sample_obs is not None:
        xs.append(sample_obs.detach().float().cpu().reshape(-1, n)[:64])
    x = torch.cat([xs[0], xs[2]]) if len(xs) > 2 else xs[0]
    from tensordict import TensorDict

    live = copy.deepcopy(actor).cpu().eval()
    with torch.inference_mode():
        ref = live(TensorDict({"policy": x}, batch_size=[x.shape[0]])).numpy()
        ref1 = live(TensorDict({"policy": xs[1]}, batch_size=[1])).numpy()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # torch.jit.load is deprecated in torch >= 2.10
        jit = torch.jit.load(str(jit_path))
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
    import onnx

    dims = [d.dim_param or d.dim_value for d in onnx.load(str(onnx_path)).graph.input[0].type.tensor_type.shape.dim]
    info = {
        "onnx": str(onnx_path),
        "onnx_input_shape": dims,
        "torchscript": str(jit_path),
        "numpy": str(npz_path) if layers is not None else None,
        "num_obs": n,
        "num_actions": int(ref.shape[1]),
        "input": "obs (batch, num_obs): the env's 'policy' observation, unnormalized",
        "output": "actions (batch, num_actions): the policy mean, before the env's clipping",
        "normalizer": "folded into the first linear layer",
        "onnx_runtime": runtime,
        "checked_samples": int(x.shape[0]),
        "max_abs_error": err,
        "atol": atol,
    }
    bad = {k: v for k, v in err.items() if not v <= atol}
    if bad:
        raise RuntimeError(f"exported policy does not match the torch policy: max abs error {bad} > {atol}")
    return info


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
    export check and the package versions. Returns the manifest."""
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
