"""How many iterations MuJoCo Warp's Newton solver takes per physics step in our scene, and what a lower cap, fewer
line-search iterations or a looser tolerance change in one step.

Every substep of a rollout at the scene's defaults (iterations 20, ls_iterations 10, tolerance 1e-8) is also taken
from the same state and warm start with each variant; the variant's joint velocities are compared with the
defaults' (the default step is taken last and the rollout goes on from it). Under uniform random actions in [-1, 1]
or under run 5's policy with a horizontal push of N(0, 40 N) per axis for one control step every 120 steps, or on the
benchmark's physics-only scene (every joint PD-held, every world the same):
    python results/solver_iterations/solver_iterations.py random|policy|held WORLDS STEPS
(CPU; policy 32 600: ~15 min on 2 cores)

On a GPU the solver's iteration loop runs until the slowest world of the step is done, so its cost follows the
largest count over all worlds; "expected max over W worlds" is computed from the measured per-world distribution
as if the worlds were independent."""

import sys

import numpy as np

from balance import bench, player

#: (label, iterations, ls_iterations, tolerance); the first is the scene's default
VARIANTS = (
    ("default (20, 10, 1e-8)", 20, 10, 1e-8),
    ("iterations 8", 8, 10, 1e-8),
    ("iterations 5", 5, 10, 1e-8),
    ("iterations 4", 4, 10, 1e-8),
    ("iterations 3", 3, 10, 1e-8),
    ("iterations 2", 2, 10, 1e-8),
    ("ls_iterations 5", 20, 5, 1e-8),
    ("ls_iterations 3", 20, 3, 1e-8),
    ("tolerance 1e-6", 20, 10, 1e-6),
    ("tolerance 1e-4", 20, 10, 1e-4),
)

if len(sys.argv) != 4 or sys.argv[1] not in ("random", "policy", "held"):
    sys.exit("usage: python results/solver_iterations/solver_iterations.py random|policy|held WORLDS STEPS")
who, n, steps = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
env, actor, *_ = player.checkpoint_env("results/pls_r/run5_sub3_s42/model_1144.pt", n, capture=False)
# held: the benchmark's physics-only scene, every joint PD-held, every world the same
scene = bench._held_scene(n, env.scene.cfg.substeps, "cpu") if who == "held" else env.scene
solver = scene.solver
m, d = solver.mjw_model, solver.mjw_data
assert (m.opt.iterations, m.opt.ls_iterations) == VARIANTS[0][1:3], "the scene's solver defaults changed"
dofs = scene.layout.dofs_per_world
niter = {v[0]: [] for v in VARIANTS}
dev = {v[0]: [] for v in VARIANTS[1:]}
repeat = []  # the default taken twice from the same state: must agree to the bit
step = solver.step


def compared_step(s_in, s_out, control, contacts, dt, **kw):
    saved = {k: getattr(s_in, k).numpy().copy() for k in ("joint_q", "joint_qd", "body_q", "body_qd", "body_f")}
    warm = d.qacc_warmstart.numpy().copy()

    def restore():
        for k, v in saved.items():
            getattr(s_in, k).assign(v)
        d.qacc_warmstart.assign(warm)

    out = {}
    for label, it, ls, tol in (*VARIANTS[1:], VARIANTS[0], VARIANTS[0]):
        m.opt.iterations, m.opt.ls_iterations = it, ls
        m.opt.tolerance.fill_(tol)
        step(s_in, s_out, control, contacts, dt, **kw)
        qd = s_out.joint_qd.numpy().reshape(n, dofs)
        if label in out:
            repeat.append(np.abs(qd - out[label]).max())
        else:
            out[label] = qd.copy()
            niter[label].append(d.solver_niter.numpy().copy())
        restore()
    step(s_in, s_out, control, contacts, dt, **kw)  # the rollout goes on from the default's step
    for label in dev:
        dev[label].append(np.abs(out[label] - out[VARIANTS[0][0]]).max(axis=1))


solver.step = compared_step
ends = 0
if who == "held":
    for _ in range(steps):
        scene.step()
else:
    policy = who == "policy"
    for *_, done in player.drive(env, actor if policy else None, steps, push_std=40.0 if policy else 0.0):
        ends += int(done.sum())

ref = np.concatenate(niter[VARIANTS[0][0]])
print(
    f"{who}, {n} worlds, {steps} control steps ({len(ref)} world-substeps, {ends} episode ends); the default "
    f"taken twice from the same state differs by at most {max(repeat):.1e} in a joint velocity"
)
hist = np.bincount(ref, minlength=VARIANTS[0][1] + 1)
print(f"iterations per world-substep at the default: mean {ref.mean():.2f}, max {ref.max()}; counts of 0..max:")
print("  " + " ".join(f"{k}:{c}" for k, c in enumerate(hist) if c))
cdf = np.cumsum(hist) / hist.sum()
if who == "held":  # every world the same: a step's loop runs as many iterations as each world needs
    print(f"  every world the same: a substep's loop runs what one world needs, {ref.mean():.2f} on average")
else:
    for worlds in (n, 4096, 16384):
        print(f"  expected max over {worlds} worlds: {np.sum(1 - cdf[:-1] ** worlds):.2f}")
print()
print(
    "| variant | iterations per world-substep: mean / max | at its cap | joint-velocity change vs the default in one "
    "substep: median / 99th pct / max [rad/s, m/s] |"
)
print("|---|---|---|---|")
for label, it, _, _ in VARIANTS:
    k = np.concatenate(niter[label])
    cell = "–"
    if label in dev:
        e = np.concatenate(dev[label])
        cell = f"{np.median(e):.1e} / {np.percentile(e, 99):.1e} / {e.max():.1e}"
    print(f"| {label} | {k.mean():.2f} / {k.max()} | {(k >= it).mean():.2%} | {cell} |")
