"""Does the privileged teacher (run 5) balance in the deployable env when it reads that env's critic group?
(CPU, ~30 s on 2 cores)

    python results/deployable/teacher_check.py 300

32 worlds each in an obs=paper env (the teacher reads "policy", which equals "critic" there) and an
obs=deployable env (the teacher reads "critic", as train=distill's teacher does), run 5's actor deterministic, run
5's training config (domain randomization on), for argv[1] control steps; prints the episodes that ended.
"""

import sys

import numpy as np
import torch

import balance
from balance import player, training

ck = torch.load("results/pls_r/run5_sub3_s42/model_1144.pt", weights_only=False, map_location="cpu")
cfg = ck["infos"]["config"]
actor = player.build_actor(cfg, "cpu")
actor.load_state_dict(ck["actor_state_dict"])
from omegaconf import OmegaConf
from tensordict import TensorDict

for obs_kind in ["paper", "deployable"]:
    over = training.env_overrides(OmegaConf.create(cfg))
    over["obs"] = obs_kind
    env = balance.make_env(mode="PLS-R", num_envs=32, device="cpu", **{**over, "seed": 7})
    obs = env.get_observations()
    lens = []
    cur = np.zeros(32)
    for t in range(int(sys.argv[1]) if len(sys.argv) > 1 else 300):
        x = obs["critic"] if obs_kind == "deployable" else obs["policy"]
        if t == 0 and obs_kind == "paper":
            print("paper policy==critic:", torch.equal(obs["policy"], obs["critic"]))
        with torch.inference_mode():
            a = actor(TensorDict({"policy": x}, batch_size=[32]))
        obs, r, d, ex = env.step(a)
        cur += 1
        dn = d.numpy() > 0
        lens += list(cur[dn])
        cur[dn] = 0
    print(obs_kind, "ended", len(lens), "mean len of ended", np.mean(lens) if lens else None, "alive", (cur > 0).sum())
