"""How much of what the deployable actor lacks can be read from what it has? (CPU, ~5 min on 2 cores)

    python results/deployable/observability.py [POLICY_ONNX] [--worlds 64] [--steps 600]

Drives the env with a trained privileged policy (default: run 5's export, results/pls_r/eval_run5/exported) with
domain randomization on, records the deployable sensor readings (the board range finder and a history of 8
readings switched on, so every variant below is a slice of one recording) and privileged quantities (positions,
and velocities as differences of the positions over one control step), then fits
each target from the readings of the last H steps (without the range finder) with a linear model (ridge) and a
small MLP, trained on 3/4 of the worlds and scored (R^2) on the other 1/4. Prints one Markdown table.
"""

import argparse

import numpy as np
import torch
from study import fit_r2

import balance

ap = argparse.ArgumentParser()
ap.add_argument("policy", nargs="?", default="results/pls_r/eval_run5/exported/policy.onnx")
ap.add_argument("--worlds", type=int, default=64)
ap.add_argument("--steps", type=int, default=600)
ap.add_argument("--histories", type=int, nargs="+", default=[1, 2, 4, 8])
args = ap.parse_args()

import onnxruntime as ort  # noqa: E402

H = max(args.histories)
env = balance.make_env(
    "PLS-R", args.worlds, device="cpu", obs="deployable", roller_sensor=True, obs_history=H, randomize=True, seed=5
)
sess = ort.InferenceSession(args.policy)
name = sess.get_inputs()[0].name
L, C = env.obs_layout, env.critic_obs_layout
frame = env.num_obs // H
obs = env.get_observations()
dt = env.scene.cfg.control_dt
X, Y, keep = [], [], []
prev = obs["critic"].numpy().copy()
for t in range(args.steps):
    a = sess.run(None, {name: obs["critic"].numpy().astype(np.float32)})[0]
    obs, _, done, _ = env.step(torch.from_numpy(a))
    p, c = obs["policy"].numpy(), obs["critic"].numpy()
    vel = lambda term, k: (c[:, C[term]][:, k] - prev[:, C[term]][:, k]) / dt  # noqa: E731
    X.append(p.copy())
    Y.append(
        np.stack(
            [
                p[:, L["roller_offset"]][:, 0],
                c[:, C["l_foot_dist"]][:, 0],
                vel("board_pos", 1),
                vel("roller_pos", 1),
                vel("root_pos", 1),
                vel("root_pos", 0),
            ],
            1,
        )
    )
    keep.append(env.episode_length_buf.numpy() >= max(H, 2))  # a full history (and velocity) of this episode
    prev = c.copy()
X, Y, keep = np.stack(X, 1), np.stack(Y, 1), np.stack(keep, 1)  # (worlds, steps, ...)
targets = [
    "roller offset along the board [m]",
    "left foot distance to its spot [m]",
    "board velocity, world y (along the board) [m/s]",
    "roller velocity, world y [m/s]",
    "torso velocity, world y [m/s]",
    "torso velocity, world x [m/s]",
]
no_range = np.ones(frame, bool)
no_range[L["roller_offset"]] = False


def fit(h, j):
    cols = np.concatenate([np.flatnonzero(no_range) + k * frame for k in range(h)])
    n_train = args.worlds * 3 // 4
    tr, te = (slice(0, n_train), slice(n_train, None))
    xs = [X[s][keep[s]][:, cols] for s in (tr, te)]
    ys = [Y[s][keep[s]][:, j] for s in (tr, te)]
    return (*fit_r2(xs, ys), len(ys[1]))


print(
    f"{args.worlds} worlds x {args.steps} steps, policy {args.policy}; R^2 on the held-out worlds "
    f"(readings without the range finder)\n"
)
print("| target | " + " | ".join(f"H = {h}: linear / MLP" for h in args.histories) + " |")
print("|---|" + "---|" * len(args.histories))
for j, t in enumerate(targets):
    cells = []
    for h in args.histories:
        lin, mlp, n = fit(h, j)
        cells.append(f"{lin:.2f} / {mlp:.2f}")
    print(f"| {t} | " + " | ".join(cells) + " |")
print(
    f"\n(test samples per cell: {n}; std of the targets: "
    + ", ".join(f"{Y[..., j][keep].std():.4f}" for j in range(len(targets)))
    + ")"
)
