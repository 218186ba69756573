"""What does the distilled student lack on its own states? (CPU, ~20 min on 2 cores)

    OMP_NUM_THREADS=2 python results/deployable/missing_info.py [--steps 300] [--epochs 150]

Drives 64 worlds with the distilled deployable student (its ONNX export, results/deployable/distill_h8_s42/exported;
domain randomization on, as trained) so that the states are the student's, labels every state with the
privileged teacher's action (run 5's actor on the env's "critic" group, as train=distill does), then fits an MLP of
the actor's size (256-128-64, ELU, Adam 1e-3) to the teacher's actions from the student's input (8 deployable
readings) alone and with one group of privileged terms added, on 48 worlds, scored on the other 16 (MSE and R^2,
all actions pooled). A group whose addition closes the gap is what the student's input does not tell. Prints one
Markdown table.
"""

import argparse

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

import balance
from balance import player, training

ap = argparse.ArgumentParser()
ap.add_argument("--student", default="results/deployable/distill_h8_s42/exported/policy.onnx")
ap.add_argument("--teacher", default="results/pls_r/run5_sub3_s42/model_1144.pt")
ap.add_argument("--steps", type=int, default=300)
ap.add_argument("--epochs", type=int, default=150)
args = ap.parse_args()

import onnxruntime as ort  # noqa: E402

torch.manual_seed(0)
ck = torch.load(args.teacher, weights_only=False, map_location="cpu")
cfg = ck["infos"]["config"]
teacher = player.build_actor(cfg, "cpu")
teacher.load_state_dict(ck["actor_state_dict"])
W, H = 64, 8
over = training.env_overrides(OmegaConf.create(cfg))
over.update(obs="deployable", obs_history=H, seed=13)
env = balance.make_env(mode="PLS-R", num_envs=W, device="cpu", **over)
sess = ort.InferenceSession(args.student)
name = sess.get_inputs()[0].name
obs = env.get_observations()
X, C, A, ends = [], [], [], 0
for t in range(args.steps):
    with torch.inference_mode():
        a = teacher(TensorDict({"policy": obs["critic"]}, batch_size=[W]))
    X.append(obs["policy"].clone())
    C.append(obs["critic"].clone())
    A.append(a.clone())
    s = sess.run(None, {name: obs["policy"].numpy().astype(np.float32)})[0]
    obs, _, done, _ = env.step(torch.from_numpy(s))
    ends += int(done.sum())
X, C, A = torch.stack(X, 1), torch.stack(C, 1), torch.stack(A, 1)
print(
    f"student-driven: {W} worlds x {args.steps} steps, {ends} episode ends "
    f"(mean episode length ~{W * args.steps / max(ends, 1):.0f})"
)
lay = env.critic_obs_layout
tr, te = slice(0, 48), slice(48, 64)


def fit(inp):
    xi, yi = inp[tr].reshape(-1, inp.shape[-1]), A[tr].reshape(-1, A.shape[-1])
    xt, yt = inp[te].reshape(-1, inp.shape[-1]), A[te].reshape(-1, A.shape[-1])
    mu, sd = xi.mean(0), xi.std(0) + 1e-6
    nn = torch.nn
    net = nn.Sequential(
        nn.Linear(xi.shape[1], 256),
        nn.ELU(),
        nn.Linear(256, 128),
        nn.ELU(),
        nn.Linear(128, 64),
        nn.ELU(),
        nn.Linear(64, yi.shape[1]),
    )
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for _ in range(args.epochs):
        perm = torch.randperm(len(xi))
        for i in range(0, len(xi), 1024):
            b = perm[i : i + 1024]
            loss = ((net((xi[b] - mu) / sd) - yi[b]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        p = net((xt - mu) / sd)
    mse = ((p - yt) ** 2).mean().item()
    return mse, 1.0 - mse / yt.var(0).mean().item()


def term(k):
    return C[..., lay[k]]


groups = {  # label -> the privileged numbers added to the student's input
    "world positions (root_pos, board_pos, roller_pos)": lambda: torch.cat(
        [term(k) for k in ("root_pos", "board_pos", "roller_pos")], -1
    ),
    "board angle": lambda: term("board_angle"),
    "left foot (l_foot_rel, l_foot_dist)": lambda: torch.cat([term("l_foot_rel"), term("l_foot_dist")], -1),
    "right foot (r_foot_rel)": lambda: term("r_foot_rel"),
    "torso orientation (root_euler, up_proj)": lambda: torch.cat([term("root_euler"), term("up_proj")], -1),
    "roller relative to the board (roller_pos - board_pos)": lambda: term("roller_pos") - term("board_pos"),
    "torso relative to the board (root_pos - board_pos)": lambda: term("root_pos") - term("board_pos"),
    "the board's world position alone (board_pos)": lambda: term("board_pos"),
}
rows = [("the privileged Table III state (the teacher's input)", fit(C))]
rows.append(("8 deployable readings (the student's input)", fit(X)))
for label, extra in groups.items():
    rows.append((f"8 readings + {label}", fit(torch.cat([X, extra()], -1))))
    print(rows[-1], flush=True)
print("\n| input | held-out MSE | R^2 (pooled) |\n|---|---|---|")
for label, (mse, r2) in rows:
    print(f"| {label} | {mse:.4f} | {r2:.3f} |")
