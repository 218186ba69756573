"""Can a policy's own input tell how far the randomized masses moved the robot's centre of mass sideways, from one
reading or only from the mean of many? The validation episodes of ``balance.sim2sim`` (MuJoCo's C engine, the same
episodes for the same seed and options as ``dr_failures.py``) with the policy's every input recorded, and each
episode's COM shift at the initial pose (x and y, mm; the draw that costs the most steps, ``dr_failures.py``)
fitted from (a) one input, (b) the mean of the last H inputs, (c) the mean of the policy's own last H actions (what
the policy already does about the shift), with a linear model (ridge) and a small MLP, trained on 3/4 of the
episodes and scored (R^2) on the other 1/4; samples every 10 steps from step 150 (a window of H <= 128 inside the
episode) to the episode's last 10 steps. Prints Markdown:
    python results/deployable/com_shift_observability.py <exported dir | checkpoint> [sim2sim options] > OUT.md
e.g. ``results/deployable/teacher_true_cpu/model_239.pt episodes=1024 randomize=true`` (CPU, one core: 9-12 min)."""

import sys
from pathlib import Path

import mujoco
import numpy as np
from study import PoseCom, fit_r2, policy_env, window_means

from balance.evaluation import run_episode

WINDOWS = (8, 32, 128)
START, EVERY, TAIL = 150, 10, 10

r, opts, env, env_cfg = policy_env(sys.argv[1:], "com_shift_observability.py")
cfg, policy = r["cfg"], r["runtime"]
robot_com = PoseCom(env.model)


class Recorder:
    """The policy, with every input it is given and every action it returns kept for the episode under way."""

    def __init__(self, inner):
        self.inner, self.obs, self.act = inner, [], []
        self.is_recurrent = getattr(inner, "is_recurrent", False)

    def reset(self, *a):
        self.inner.reset(*a)

    def __call__(self, obs):
        a = self.inner(obs)
        self.obs.append(np.asarray(obs, dtype=np.float64).copy())
        self.act.append(np.asarray(a, dtype=np.float64).copy())
        return a


rec = Recorder(policy)
nominal = robot_com()  # the model is nominal until the first episode's reset draws
seed = int(cfg.get("seed", 0) if opts.seed is None else opts.seed)
rng = np.random.default_rng([seed, 1])  # balance.sim2sim.validation's stream: the same episodes
episodes = []  # (inputs (T, n_obs), actions (T, n_act), shift (2,) mm, length)
for _ in range(opts.episodes):
    rec.obs.clear()
    rec.act.clear()
    e = run_episode(env, rec, rng)
    shift = 1000.0 * (robot_com() - nominal)[:2]  # its reset drew the episode's masses
    episodes.append((np.array(rec.obs), np.array(rec.act), shift, e["length"]))


def samples(ep, kind: str, h: int) -> np.ndarray:
    """The features of one episode at its sample steps: ``obs`` (the input at the step), ``obs_mean`` / ``act_mean``
    (the mean of the last ``h`` inputs / actions up to the step)."""
    obs, act, _, n = ep
    steps = range(START, n - TAIL, EVERY)
    if kind == "obs":
        return obs[list(steps)]
    return window_means(obs if kind == "obs_mean" else act, steps, h)


def fit(kind: str, h: int) -> tuple[tuple[float, float], tuple[float, float], int]:
    """R^2 on the held-out episodes of a ridge fit and of an MLP, for the shift's y and x, and the test samples'
    count."""
    use = [ep for ep in episodes if ep[3] - TAIL > START]
    split = (use[: len(use) * 3 // 4], use[len(use) * 3 // 4 :])  # episodes to fit, to score
    feats = [[samples(ep, kind, h) for ep in eps] for eps in split]  # per episode, once for both axes
    xs = [np.concatenate(f) for f in feats]

    def scores(axis: int) -> tuple[float, float]:
        ys = [np.concatenate([np.full(len(x), ep[2][axis]) for x, ep in zip(f, eps)]) for f, eps in zip(feats, split)]
        return fit_r2(xs, ys, epochs=30, batch=256, weight_decay=1e-4)

    return scores(1), scores(0), len(xs[1])


lengths = np.array([ep[3] for ep in episodes], dtype=float)
shifts = np.array([ep[2] for ep in episodes])
used = int((lengths - TAIL > START).sum())
if used < 4:
    sys.exit(
        f"error: {used} of the {len(episodes)} episodes lasted longer than {START + TAIL} steps; the fits need at least"
        f" 4 (3 to fit, 1 to score): ask for more episodes="
    )
print(f"`python results/deployable/com_shift_observability.py {' '.join(sys.argv[1:])}`\n")
print(
    f"{len(episodes)} episodes (MuJoCo {mujoco.__version__} C, policy {Path(r['policy']).name} on {policy.backend}, "
    f"{episodes[0][0].shape[1]} inputs): steps alive {lengths.mean():.1f} ± {lengths.std():.1f}; the COM shift x "
    f"{shifts[:, 0].std():.2f} mm, y {shifts[:, 1].std():.2f} mm (std over the episodes); {used} episodes longer "
    f"than {START + TAIL} steps give the samples (every {EVERY} steps from step {START} to the last {TAIL}); the "
    f"first 3/4 of them fit, the rest score\n"
)
rows = [("one input", "obs", 1)]
rows += [(f"mean of the last {h} inputs", "obs_mean", h) for h in WINDOWS]
rows += [(f"mean of the policy's last {h} actions", "act_mean", h) for h in WINDOWS]
print("| fitted from | COM shift y: R^2 linear / MLP | COM shift x: R^2 linear / MLP | test samples |")
print("|---|---|---|---|")
for label, kind, h in rows:
    (ly, my), (lx, mx), n = fit(kind, h)
    print(f"| {label} | {ly:.2f} / {my:.2f} | {lx:.2f} / {mx:.2f} | {n} |")
