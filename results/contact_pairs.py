"""Which geom pairs ever touch: MuJoCo Warp's active contacts after every control step, counted per pair, under
uniform random actions in [-1, 1] or under run 5's policy with a horizontal push of N(0, 40 N) per axis for one
control step every 120 steps (the scene's defaults, every robot shape colliding):
    python results/contact_pairs.py random|policy WORLDS STEPS     (CPU; e.g. random 64 1000: ~4 min on 2 cores)"""

import collections
import sys

import numpy as np
import torch
from omegaconf import OmegaConf

from balance import player, runs, train_config
from balance.env import make_env

who, n, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
path = runs.find_checkpoint("results/pls_r/run5_sub3_s42/model_1144.pt")
ckpt = runs.load_checkpoint(path)
cfg = runs.checkpoint_config(ckpt, path)
env = make_env(cfg["mode"], n, device="cpu", **{**train_config.env_overrides(OmegaConf.create(cfg)), "seed": 3})
actor = player.build_actor(cfg, "cpu")
actor.load_state_dict(runs.policy_state_dict(ckpt))
m, d = env.scene.solver.mj_model, env.scene.solver.mjw_data
name = [m.geom(g).name.split("/")[-2] if "/" in m.geom(g).name else "ground" for g in range(m.ngeom)]
gen, rng = torch.Generator().manual_seed(0), np.random.default_rng(0)
pairs, most, rows = collections.Counter(), 0, 0
obs = env.get_observations()
for t in range(steps):
    with torch.no_grad():
        a = actor(obs) if who == "policy" else torch.rand((n, env.num_actions), generator=gen) * 2 - 1
    push = np.zeros((n, 3), np.float32)
    if who == "policy" and t % 120 == 60:
        push[:, :2] = rng.normal(0.0, 40.0, (n, 2))
    env.scene.push_force.assign(push)
    obs, *_ = env.step(a)
    k = int(d.nacon.numpy()[0])
    geom, world = d.contact.geom.numpy()[:k], d.contact.worldid.numpy()[:k]
    most = max(most, int(np.bincount(world, minlength=n).max()) if k else 0)
    rows = max(rows, int(d.nefc.numpy().max()))
    pairs.update(tuple(sorted((name[a], name[b]))) for a, b in geom)
print(f"{who}, {n} worlds, {steps} steps: at most {most} contacts and {rows} constraint rows per world")
for (a, b), c in pairs.most_common():
    print(f"{c:9d} contact-steps  {a} -- {b}")
