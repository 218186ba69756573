"""Constraint rows (MuJoCo Warp's ``nefc``) per world under the benchmark's random actions (uniform in [-1, 1]),
with room to spare (njmax 512, nconmax 96) so nothing overflows while counting:
    python results/constraint_rows.py SUBSTEPS WORLDS STEPS     (CPU; e.g. 4 256 300: ~4 min on 2 cores)"""

import sys

import numpy as np
import torch

import balance

sub, n, steps = (int(a) for a in sys.argv[1:4])
env = balance.make_env("PLS-R", n, device="cpu", scene={"substeps": sub, "njmax": 512, "nconmax": 96}, capture=False)
env.reset_all()
nefc = env.scene.solver.mjw_data.nefc
gen = torch.Generator().manual_seed(0)
rows = []
for _ in range(steps):
    env.step(torch.rand((n, env.num_actions), generator=gen) * 2 - 1)
    rows.append(nefc.numpy().copy())  # after the control step's last substep
h = np.array(rows)
print(
    f"substeps {sub}, {n} worlds, {steps} steps: constraint rows per world max {h.max()}, "
    f"99.9th percentile {np.percentile(h, 99.9):.0f}, mean {h.mean():.1f}; world-steps above 256: {(h > 256).sum()}"
)
