"""Which draws of the domain randomization an exported policy fails under: the validation episodes of
``balance.sim2sim`` (MuJoCo's C engine, the same episodes for the same seed and options), each episode's draws
(every link's and the board's mass scale, every actuator's kp and kd scale; the robot's total mass, the mean kp and
kd, and how far the masses moved the robot's centre of mass at its initial pose) beside its length, as markdown:
    python results/deployable/dr_failures.py <exported dir | checkpoint> [sim2sim options] > OUT.md
e.g. ``results/deployable/finetune_true_gpu/export_776/exported config=results/deployable/finetune_true_gpu/config.yaml
episodes=512 randomize=true`` (CPU, one core: ~6 min). Ranks the draws by the correlation of their scale with the
episode's length and gives the mean length of the episodes in the lowest and the highest quarter of each; the header
counts the episodes' ends by kind, with the mean step of each kind of failure, and how far the free left foot stood
from its spot (the ``foot_far`` termination's distance) in the episodes that ran to the end and in those that
failed."""

import sys
from pathlib import Path

import mujoco
import numpy as np
from study import PoseCom, policy_env

from balance import sim2sim as S
from balance import task
from balance.evaluation import run_episode

r, opts, env, env_cfg = policy_env(sys.argv[1:], "dr_failures.py")
cfg, policy = r["cfg"], r["runtime"]
dr, m = env.randomization, env.model
names = (
    [f"mass {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b)}" for b in dr.bodies]
    + [f"kp {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i)}" for i in range(m.nu)]
    + [f"kd {mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_ACTUATOR, i)}" for i in range(m.nu)]
    + ["mass, the robot's total", "kp, mean of the actuators", "kd, mean of the actuators"]
    + [f"COM shift {a} [mm]" for a in ("x", "y", "z", "abs(x)", "abs(y)")]
)
robot_com = PoseCom(m)  # the robot's centre of mass at the initial pose with the model's current masses


foot: list[float] = []  # the left foot's distance from its spot after each step of the episode under way
nominal_com = robot_com()  # the model is nominal until the first episode's reset draws
seed = int(cfg.get("seed", 0) if opts.seed is None else opts.seed)
rng = np.random.default_rng([seed, 1])  # balance.sim2sim.validation's stream: the same episodes
rows, lengths, reasons, foot_mm, foot_early_mm = [], [], [], [], []
for _ in range(opts.episodes):
    foot.clear()
    # its reset drew the episode's masses and gains
    e = run_episode(env, policy, rng, after_step=lambda t: foot.append(S.left_foot_distance(env.data, env.ids)))
    foot_mm.append(1000.0 * np.mean(foot[: max(1, len(foot) - 10)]))  # but the last 10 steps (a failure's own)
    foot_early_mm.append(1000.0 * np.mean(foot[50:150]) if len(foot) > 160 else np.nan)  # its stance, early on
    kp, kd = m.actuator_gainprm[:, 0] / dr.kp, -m.actuator_biasprm[:, 2] / dr.kd
    total = (dr.mass * dr.mass_scale)[:-1].sum() / dr.mass[:-1].sum()  # the links' (not the board's) total mass
    shift = 1000.0 * (robot_com() - nominal_com)
    rows.append(np.concatenate([dr.mass_scale, kp, kd, [total, kp.mean(), kd.mean()], shift, np.abs(shift[:2])]))
    lengths.append(e["length"])
    reasons.append(e["reason"])
x, y = np.array(rows), np.array(lengths, dtype=float)
full = y >= env_cfg["max_episode_length"]


def ends(bit: int) -> str:
    """How many episodes ended by ``bit``, and for a failure at which step (mean ± std)."""
    at = [n for n, q in zip(y, reasons) if q & bit]
    if not at or bit == task.TIME_OUT:
        return str(len(at))
    return f"{len(at)} (at step {np.mean(at):.0f} ± {np.std(at):.0f})"


print(f"`python results/deployable/dr_failures.py {' '.join(sys.argv[1:])}`\n")
print(
    f"{len(y)} episodes (MuJoCo {mujoco.__version__} C, policy {Path(r['policy']).name} on {policy.backend}): steps "
    f"alive {y.mean():.1f} ± {y.std():.1f}, {int(full.sum())} full; ends: "
    + ", ".join(f"{n} {ends(b)}" for b, n in task.REASONS.items())
    + "\n"
)
f, failed = np.array(foot_mm), ~full & np.array([bool(q & task.FAILURES) for q in reasons])
fe = np.array(foot_early_mm)
shift_y = x[:, names.index("COM shift abs(y) [mm]")]


def correlation(a: np.ndarray, b: np.ndarray) -> float | None:
    """Pearson's r, None where either side is constant."""
    return float(np.corrcoef(a, b)[0, 1]) if a.std() > 0 and b.std() > 0 else None


def corr_of(a: np.ndarray, b: np.ndarray) -> str:
    r = correlation(a, b)
    return "n/a" if r is None else f"{r:+.3f}"


def foot_of(sel: np.ndarray, v: np.ndarray) -> str:
    sel = sel & np.isfinite(v)
    return f"{v[sel].mean():.1f} ± {v[sel].std():.1f} mm ({int(sel.sum())})" if sel.any() else "none"


print(
    f"The left foot's distance from its spot (per episode, its mean over the steps but the last 10; "
    f"`foot_max_dist` {1000 * env_cfg['foot_max_dist']:.0f} mm): {f.mean():.1f} ± {f.std():.1f} mm; full episodes "
    f"{foot_of(full, f)}, failed {foot_of(failed, f)}; corr. with steps alive {corr_of(f, y)}, with the COM's "
    f"sideways shift |y| {corr_of(f, shift_y)}. Early on (its mean over steps 50-150, episodes longer than 160 "
    f"steps): full {foot_of(full, fe)}, failed {foot_of(failed, fe)}\n"
)
q1, q3 = np.quantile(x, 0.25, axis=0), np.quantile(x, 0.75, axis=0)
corr = np.array([correlation(x[:, j], y) or 0.0 for j in range(x.shape[1])])
if y.std() == 0:
    print("(every episode lasted as long: no correlation to give)\n")
print(
    "| draw (scale of the nominal; COM: mm from the nominal) | range drawn | corr. with steps alive | steps, lowest "
    "quarter | steps, highest quarter |"
)
print("|---|---|---|---|---|")
for j in np.argsort(-np.abs(corr)):
    lo, hi = y[x[:, j] <= q1[j]], y[x[:, j] >= q3[j]]
    print(
        f"| {names[j]} | {x[:, j].min():.3f} to {x[:, j].max():.3f} | {corr[j]:+.3f} | {lo.mean():.1f} | {hi.mean():.1f} |"
    )
