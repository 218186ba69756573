"""Constraint rows (MuJoCo Warp's ``nefc``) per world under the benchmark's random actions (uniform in [-1, 1]),
and the contacts per world, with room to spare (njmax 512, nconmax 96) so nothing overflows while counting; every
robot shape colliding (``all``, the default) or the feet alone (``feet``, ``scene.robot_contacts``); on the CPU or
a GPU (``cuda``). Counted after each control step (its last substep) and, as the buffers' overflow is
checked, after every substep (the most of a step's substeps); the worlds that needed more than ABOVE rows (default
64) in any substep are listed with the geom pairs of their contacts at their peak (the 10 largest):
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
rows, sub_rows, contacts, peaks = [], [], [], {}  # peaks: world -> (rows, step, substep, {pair: contacts})
step_of_solver = env.scene.solver.step
t, j, step_max, last = 0, 0, np.zeros(n, np.int64), np.zeros(n, np.int64)


def counted_step(*args, **kwargs):
    """The solver's substep, then its rows per world (the buffers' overflow is checked after every substep)."""
    global j
    step_of_solver(*args, **kwargs)
    r = d.nefc.numpy()
    last[:] = r
    np.maximum(step_max, r, out=step_max)
    high = [w for w in np.flatnonzero(r > above) if int(r[w]) > peaks.get(w, (0,))[0]]
    if high:
        world, pairs = player.active_contacts(env)
        for w in high:
            peaks[w] = (int(r[w]), t, j, collections.Counter(p for p, pw in zip(pairs, world) if pw == w))
    j += 1


env.scene.solver.step = counted_step
for _ in player.drive(env, None, steps):  # t: the step under way; uniform random actions in [-1, 1], torch seed 0
    rows.append(last.copy())  # after the control step's last substep
    sub_rows.append(step_max.copy())  # the most of any of its substeps
    step_max[:], j = 0, 0
    world, _ = player.active_contacts(env)
    contacts.append(np.bincount(world, minlength=n))
    t += 1
h, hs, c = np.array(rows), np.array(sub_rows), np.array(contacts)


def summary(x: np.ndarray) -> str:
    return (
        f"max {x.max()}, 99.9th percentile {np.percentile(x, 99.9):.0f}, mean {x.mean():.1f}; world-steps above "
        f"{above}: {(x > above).sum()}, above 128: {(x > 128).sum()}, above 256: {(x > 256).sum()}"
    )


print(
    f"substeps {sub}, {n} worlds, {steps} steps, robot_contacts={robot}, {device}: constraint rows per world "
    f"{summary(h)}; contacts per world max {c.max()}, mean {c.mean():.1f}"
)
print(f"the most rows of any substep of a control step, per world: {summary(hs)}")
for w, (r, at, substep, pairs) in sorted(peaks.items(), key=lambda kv: -kv[1][0])[:10]:
    print(
        f"world {w}: {r} rows at step {at}, substep {substep}: "
        + ", ".join(f"{a} -- {b} x{k}" for (a, b), k in pairs.most_common())
    )
