"""How much does a privileged actor (obs=paper) rely on an exact roller reading? Its roller position is read with
the range finder's noise alone (the env's ``sensor_noise`` with every other sensor's std 0: one Gaussian draw along
the board's long axis) and, optionally, as the mean of the last K noisy readings (what a history of readings could
average at best, with its lag). CPU, ~1 min per row on 2 cores at 64 worlds.

    python results/deployable/teacher_noise.py [checkpoint] [worlds] [sigma_m:K ...] [steps=N]
    python results/deployable/teacher_noise.py results/pls_r/run5_sub3_s42/model_1144.pt 64 0:1 0.001:1 0.005:1 0.005:8

Each world runs its first episode to its end (the 1000-step time limit, or ``steps=N`` control steps, at most) in
the checkpoint's own training env (its domain randomization on, as trained), the actor deterministic; the table
gives the mean episode length and how many of the worlds were still standing at that limit (full episodes). Only
the actor's roller reading is noisy: the env itself, and every other term of the observation, stay exact (a run
trained with ``env.sensor_noise=true`` included: its other sensors' noise is off here).
"""

import sys

import numpy as np
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

import balance
from balance import player, task, training

args = [a for a in sys.argv[1:] if not a.startswith("steps=")]
limit = int(next((a[6:] for a in sys.argv[1:] if a.startswith("steps=")), 0))
path = args.pop(0) if args and args[0].endswith(".pt") else "results/pls_r/run5_sub3_s42/model_1144.pt"
worlds = int(args.pop(0)) if args and ":" not in args[0] else 64
rows = [(float(s), int(k)) for s, k in (a.split(":") for a in args)] or [(0.0, 1), (0.005, 1)]

ck = torch.load(path, weights_only=False, map_location="cpu")
cfg = OmegaConf.create(ck["infos"]["config"])
if cfg.obs != "paper":
    sys.exit(f"error: {path} was trained with obs={cfg.obs}; this check reads obs=paper's roller position")
actor = player.build_actor(ck["infos"]["config"], "cpu")
actor.load_state_dict(ck["actor_state_dict"])

print(f"{path}, {cfg.mode}, {worlds} worlds, domain randomization as trained ({cfg.randomize})\n")
print("| roller reading noise [mm] | mean of the last K readings | mean episode length | full episodes |")
print("|---|---|---|---|")
for sigma, k in rows:
    std = {**dict.fromkeys(task.SENSOR_NOISE_STD, 0.0), "roller_offset": sigma}  # the range finder's noise alone
    over = {**training.env_overrides(cfg), "seed": 7, "sensor_noise": sigma > 0, "sensor_noise_std": std}
    env = balance.make_env(mode=cfg.mode, num_envs=worlds, device="cpu", **over)
    roller, board = env.obs_layout["roller_pos"], env.obs_layout["board_pos"]
    obs = env.get_observations()
    history: list[torch.Tensor] = []  # the last k noisy readings of the roller relative to the board
    length = np.zeros(worlds, dtype=int)
    first = np.full(worlds, -1)  # each world's first episode length, -1 while it runs
    steps = min(limit or env.max_episode_length, env.max_episode_length)
    for t in range(steps):
        x = obs["policy"].clone()
        history = [*history[-(k - 1) :], x[:, roller] - x[:, board]] if k > 1 else []
        if history:
            x[:, roller] = x[:, board] + torch.stack(history).mean(0)
        with torch.inference_mode():
            action = actor(TensorDict({"policy": x}, batch_size=[worlds]))
        obs, _, done, _ = env.step(action)
        length += 1
        ended = done.numpy() > 0
        first[ended & (first < 0)] = length[ended & (first < 0)]
        length[ended] = 0
        reset = torch.from_numpy(ended)
        for h in history:  # a world just reset starts its history anew
            h[reset] = (obs["policy"][:, roller] - obs["policy"][:, board])[reset]
        if (first >= 0).all():
            break
    first[first < 0] = steps
    full = int((first >= steps).sum())
    print(f"| {sigma * 1000:g} | {k} | {first.mean():.1f} ± {first.std():.1f} | {full} of {worlds} |", flush=True)
