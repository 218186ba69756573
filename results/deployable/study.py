"""What the analysis scripts of this folder share: the exported policy and its validation env in MuJoCo's C engine
from a command line, the robot's centre of mass at its initial pose, window means of a recording, and the held-out
R^2 of a linear fit (ridge) and of a small MLP. Imported by the scripts beside it (run as
``python results/deployable/<script>.py``, their folder is on ``sys.path``)."""

import sys

import mujoco
import numpy as np
import torch

from balance import cli
from balance import robot_spec as spec
from balance import sim2sim as S


def policy_env(argv: list[str], script: str):
    """``(resolved, options, env, env settings)`` of ``balance.sim2sim``'s validation for the command line ``argv``
    (an exported folder or a checkpoint, then sim2sim's options) of ``script``, which studies the randomization's
    draws; a bad argument, or no ``randomize=true``, exits with one error line."""
    cli.quiet()
    try:
        path, opts = S.parse_args(argv)
        if not opts.randomize:
            sys.exit(f"error: {script} needs randomize=true (it studies the randomization's draws)")
        r = S.resolve(path, opts)
        env, env_cfg, _ = S.validation_env(r, opts)
    except S.UsageError as e:
        sys.exit(f"error: {e}")
    return r, opts, env, env_cfg


class PoseCom:
    """The robot's centre of mass at the model's initial pose (world frame) with the model's current masses."""

    def __init__(self, model):
        self.model, self.data = model, mujoco.MjData(model)
        self.root = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, spec.LINK_NAMES[0])  # the floating base

    def __call__(self) -> np.ndarray:
        self.data.qpos[:] = self.model.qpos0
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_comPos(self.model, self.data)
        return self.data.subtree_com[self.root].copy()


def window_means(x: np.ndarray, steps, h: int) -> np.ndarray:
    """The mean of rows ``t - h + 1 .. t`` of ``x`` (steps, ...) for each ``t`` of ``steps`` (every ``t >= h - 1``)."""
    c = np.concatenate([np.zeros((1, *x.shape[1:])), np.cumsum(x, 0)])
    return np.array([(c[t + 1] - c[t + 1 - h]) / h for t in steps])


def r2(y: np.ndarray, f: np.ndarray) -> float:
    return float(1.0 - ((y - f) ** 2).sum() / ((y - y.mean()) ** 2).sum())


def fit_r2(xs, ys, epochs: int = 20, batch: int = 512, weight_decay: float = 0.0) -> tuple[float, float]:
    """R^2 on the test set ``xs[1], ys[1]`` of a ridge fit (1e-3) and of an MLP (128-128, ELU, Adam 1e-3, ``epochs``
    over mini-batches of ``batch``, torch seed 0), both fitted on ``xs[0], ys[0]`` with the inputs standardized by
    the training set's mean and std."""
    mu, sd = xs[0].mean(0), xs[0].std(0) + 1e-6
    xs = [(x - mu) / sd for x in xs]
    A = np.c_[xs[0], np.ones(len(xs[0]))]
    w = np.linalg.solve(A.T @ A + 1e-3 * np.eye(A.shape[1]), A.T @ ys[0])
    lin = r2(ys[1], np.c_[xs[1], np.ones(len(xs[1]))] @ w)
    torch.manual_seed(0)
    net = torch.nn.Sequential(
        torch.nn.Linear(xs[0].shape[1], 128), torch.nn.ELU(), torch.nn.Linear(128, 128), torch.nn.ELU(),
        torch.nn.Linear(128, 1),
    )  # fmt: skip
    opt = torch.optim.Adam(net.parameters(), 1e-3, weight_decay=weight_decay)
    xt, yt = torch.tensor(xs[0], dtype=torch.float32), torch.tensor(ys[0], dtype=torch.float32)
    ym, ys_ = yt.mean(), yt.std()
    for _ in range(epochs):
        for b in torch.randperm(len(xt)).split(batch):
            opt.zero_grad()
            loss = ((net(xt[b])[:, 0] - (yt[b] - ym) / ys_) ** 2).mean()
            loss.backward()
            opt.step()
    with torch.no_grad():
        f = net(torch.tensor(xs[1], dtype=torch.float32))[:, 0] * ys_ + ym
    return lin, r2(ys[1], f.numpy())
