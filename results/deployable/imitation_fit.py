"""Can the deployable actor's reading tell what the privileged teacher does? (CPU, ~15 min on 2 cores)

    OMP_NUM_THREADS=2 python results/deployable/imitation_fit.py 400

Drives 64 worlds for T (argv[1]) control steps with run 5's privileged policy (its checkpoint in
results/pls_r/run5_sub3_s42; domain randomization as trained), adding the distilled student's collection noise
(N(0, 0.1) on each action), records the deployable readings (history 8), the privileged Table III state and the
teacher's actions, then fits an MLP of the actor's size (256-128-64, ELU, Adam 1e-3, 300 epochs) from each input
to the teacher's actions on 48 worlds and scores it on the other 16 (MSE and R^2 per action). This is the
regression train=distill solves, on the teacher's own states instead of the student's.
"""

import sys

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

import balance
from balance import player, training

torch.manual_seed(0)
ck = torch.load("results/pls_r/run5_sub3_s42/model_1144.pt", weights_only=False, map_location="cpu")
cfg = ck["infos"]["config"]
actor = player.build_actor(cfg, "cpu")
actor.load_state_dict(ck["actor_state_dict"])
W, T, H = 64, int(sys.argv[1]), 8
over = training.env_overrides(OmegaConf.create(cfg))
over.update(obs="deployable", obs_history=H, seed=11)
env = balance.make_env(mode="PLS-R", num_envs=W, device="cpu", **over)
obs = env.get_observations()
X, C, A = [], [], []
for t in range(T):
    with torch.inference_mode():
        a = actor(TensorDict({"policy": obs["critic"]}, batch_size=[W]))
    X.append(obs["policy"].clone())
    C.append(obs["critic"].clone())
    A.append(a.clone())
    a = a + 0.1 * torch.randn_like(a)  # the student's noise: visit nearby states
    obs, r, d, ex = env.step(a)
X, C, A = torch.stack(X, 1), torch.stack(C, 1), torch.stack(A, 1)  # W,T,.
print("action std per dim", A.reshape(-1, A.shape[-1]).std(0).numpy().round(2))
tr, te = slice(0, 48), slice(48, 64)


def fit(inp, name, epochs=300):
    xi, yi = inp[tr].reshape(-1, inp.shape[-1]), A[tr].reshape(-1, A.shape[-1])
    xt, yt = inp[te].reshape(-1, inp.shape[-1]), A[te].reshape(-1, A.shape[-1])
    mu, sd = xi.mean(0), xi.std(0) + 1e-6
    net = torch.nn.Sequential(
        torch.nn.Linear(xi.shape[1], 256),
        torch.nn.ELU(),
        torch.nn.Linear(256, 128),
        torch.nn.ELU(),
        torch.nn.Linear(128, 64),
        torch.nn.ELU(),
        torch.nn.Linear(64, yi.shape[1]),
    )
    opt = torch.optim.Adam(net.parameters(), 1e-3)
    for e in range(epochs):
        perm = torch.randperm(len(xi))
        for i in range(0, len(xi), 1024):
            b = perm[i : i + 1024]
            loss = ((net((xi[b] - mu) / sd) - yi[b]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        pt = net((xt - mu) / sd)
        ptr = net((xi - mu) / sd)
    mse = ((pt - yt) ** 2).mean().item()
    r2 = 1 - ((pt - yt) ** 2).sum(0) / ((yt - yt.mean(0)) ** 2).sum(0)
    print(
        f"{name}: train mse {((ptr - yi) ** 2).mean().item():.4f} held-out mse {mse:.4f} R2 per action {r2.numpy().round(3)}"
    )


frame = X.shape[-1] // H
fit(C, "critic (Table III)")
fit(X[..., :frame], "deployable H=1")
fit(X, f"deployable H={H}")
