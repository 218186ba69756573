"""Which geom pairs ever touch: MuJoCo Warp's active contacts after every control step, counted per pair, under
uniform random actions in [-1, 1] or under run 5's policy with a horizontal push of N(0, 40 N) per axis for one
control step every 120 steps (the scene's defaults, every robot shape colliding):
    python results/contact_pairs.py random|policy WORLDS STEPS     (CPU; e.g. random 64 1000: ~4 min on 2 cores)"""

import collections
import sys

import numpy as np

from balance import player

who, n, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
env, actor, *_ = player.checkpoint_env("results/pls_r/run5_sub3_s42/model_1144.pt", n)
d = env.scene.solver.mjw_data
pairs, most, rows = collections.Counter(), 0, 0
policy = who == "policy"
for _ in player.drive(env, actor if policy else None, steps, push_std=40.0 if policy else 0.0):
    world, step_pairs = player.active_contacts(env)
    most = max(most, int(np.bincount(world, minlength=n).max()) if len(world) else 0)
    rows = max(rows, int(d.nefc.numpy().max()))
    pairs.update(step_pairs)
print(f"{who}, {n} worlds, {steps} steps: at most {most} contacts and {rows} constraint rows per world")
for (a, b), c in pairs.most_common():
    print(f"{c:9d} contact-steps  {a} -- {b}")
