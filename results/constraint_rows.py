"""Constraint rows (MuJoCo Warp's ``nefc``) per world under the benchmark's random actions (uniform in [-1, 1]),
and the contacts per world, with room to spare (njmax 512, nconmax 96) so nothing overflows while counting; every
robot shape colliding (``all``, the default) or the feet alone (``feet``, ``scene.robot_contacts``); on the CPU or
a GPU (``cuda``). The worlds that needed more than ABOVE rows (default 64) are listed with the geom pairs of their
contacts at their peak (the 10 largest):
    python results/constraint_rows.py SUBSTEPS WORLDS STEPS [all|feet] [cpu|cuda] [ABOVE]
    (e.g. 4 256 300: ~4 min on 2 CPU cores; 3 4096 110: ~15 min)"""

import collections
import sys

import numpy as np

import balance
from balance import player

sub, n, steps = (int(a) for a in sys.argv[1:4])
robot = sys.argv[4] if len(sys.argv) > 4 else "all"
device = sys.argv[5] if len(sys.argv) > 5 else "cpu"
above = int(sys.argv[6]) if len(sys.argv) > 6 else 64
scene = {"substeps": sub, "njmax": 512, "nconmax": 96, "robot_contacts": robot}
env = balance.make_env("PLS-R", n, device=device, scene=scene, capture=False)
env.reset_all()
d = env.scene.solver.mjw_data
rows, contacts, peaks = [], [], {}  # peaks: world -> (rows, step, {pair: contacts})
for t, *_ in player.drive(env, None, steps):  # uniform random actions in [-1, 1], torch seed 0
    r = d.nefc.numpy().copy()  # after the control step's last substep
    rows.append(r)
    world, pairs = player.active_contacts(env)
    contacts.append(np.bincount(world, minlength=n))
    for w in np.flatnonzero(r > above):
        if int(r[w]) > peaks.get(w, (0,))[0]:
            peaks[w] = (int(r[w]), t, collections.Counter(p for p, pw in zip(pairs, world) if pw == w))
h, c = np.array(rows), np.array(contacts)
print(
    f"substeps {sub}, {n} worlds, {steps} steps, robot_contacts={robot}, {device}: constraint rows per world max "
    f"{h.max()}, 99.9th percentile {np.percentile(h, 99.9):.0f}, mean {h.mean():.1f}; world-steps above {above}: "
    f"{(h > above).sum()}, above 128: {(h > 128).sum()}, above 256: {(h > 256).sum()}; contacts per world max "
    f"{c.max()}, mean {c.mean():.1f}"
)
for w, (r, t, pairs) in sorted(peaks.items(), key=lambda kv: -kv[1][0])[:10]:
    print(f"world {w}: {r} rows at step {t}: " + ", ".join(f"{a} -- {b} x{k}" for (a, b), k in pairs.most_common()))
