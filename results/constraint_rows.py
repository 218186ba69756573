"""Constraint rows (MuJoCo Warp's ``nefc``) per world under the benchmark's random actions (uniform in [-1, 1]),
and the contacts per world, with room to spare (njmax 512, nconmax 96) so nothing overflows while counting; every
robot shape colliding (``all``, the default) or the feet alone (``feet``, ``scene.robot_contacts``):
    python results/constraint_rows.py SUBSTEPS WORLDS STEPS [all|feet]   (CPU; e.g. 4 256 300: ~4 min on 2 cores)"""

import sys

import numpy as np

import balance
from balance import player

sub, n, steps = (int(a) for a in sys.argv[1:4])
robot = sys.argv[4] if len(sys.argv) > 4 else "all"
scene = {"substeps": sub, "njmax": 512, "nconmax": 96, "robot_contacts": robot}
env = balance.make_env("PLS-R", n, device="cpu", scene=scene, capture=False)
env.reset_all()
d = env.scene.solver.mjw_data
rows, contacts = [], []
for _ in player.drive(env, None, steps):  # uniform random actions in [-1, 1], torch seed 0
    rows.append(d.nefc.numpy().copy())  # after the control step's last substep
    k = int(d.nacon.numpy()[0])
    contacts.append(np.bincount(d.contact.worldid.numpy()[:k], minlength=n))
h, c = np.array(rows), np.array(contacts)
print(
    f"substeps {sub}, {n} worlds, {steps} steps, robot_contacts={robot}: constraint rows per world max {h.max()}, "
    f"99.9th percentile {np.percentile(h, 99.9):.0f}, mean {h.mean():.1f}; world-steps above 256: {(h > 256).sum()}; "
    f"contacts per world max {c.max()}, mean {c.mean():.1f}"
)
