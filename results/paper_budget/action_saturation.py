"""How far each action's policy mean lies beyond the env's clip to [-1, 1] (a = +-1 puts the PD target on the
joint's limit), and at which end, on the policy's own states, with the policy's std per action:
    python results/paper_budget/action_saturation.py WORLDS STEPS CHECKPOINT [...] > OUT.md
(CPU; deterministic actions, randomization as trained, no pushes; 32 worlds x 300 steps: ~1 min per checkpoint
on 2 cores)."""

import sys

import numpy as np
import torch

from balance import cli, player
from balance.modes import get_mode

cli.quiet()
worlds, steps, paths = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3:]
print(f"`python results/paper_budget/action_saturation.py {worlds} {steps} <checkpoint>`: {worlds} worlds x {steps}")
print("control steps each, the deterministic policy (its mean, before the clip), episodes reset as they end.\n")
for path in paths:
    env, actor, cfg, ckpt = player.checkpoint_env(path, worlds)
    obs, mus = env.get_observations(), []
    for _ in range(steps):
        with torch.no_grad():
            mu = actor(obs)
        mus.append(mu.numpy().copy())
        obs, *_ = env.step(mu)
    mu = np.concatenate(mus)
    std = ckpt["actor_state_dict"]["distribution.std_param"].numpy()  # rsl-rl: a state-independent std
    names = get_mode(cfg["mode"]).actions
    print(f"**{path}** (iteration {ckpt['iter']}):\n")
    print(
        "| action | share of steps with abs(mean) > 1 | of them above +1 | mean abs(mean) | largest abs(mean) "
        "| policy std |"
    )
    print("|---|---|---|---|---|---|")
    for i, n in enumerate(names):
        a = np.abs(mu[:, i])
        up = (mu[:, i] > 1).sum() / max(int((a > 1).sum()), 1)  # which end of the clip: +1 or -1
        print(f"| {n} | {(a > 1).mean():.2f} | {up:.2f} | {a.mean():.2f} | {a.max():.1f} | {std[i]:.3f} |")
    print()
