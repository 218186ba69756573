"""The analysis scripts under results/ that committed numbers come from still run on the committed checkpoints."""

import os
import subprocess
import sys
from pathlib import Path

import torch

from balance.modes import get_mode

ROOT = Path(__file__).resolve().parents[1]


def test_action_saturation_reports_every_action_of_a_committed_checkpoint():
    """results/paper_budget/action_saturation.py on a committed PLS-RP checkpoint (2 worlds x 4 steps): one row per
    action of the mode, shares in [0, 1] (of the steps beyond the clip, and of those the share above +1), and the
    checkpoint's own std per action."""
    ckpt = "results/paper_budget/records/PLS-RP/s1/model_2249.pt"
    out = _script("results/paper_budget/action_saturation.py", "2", "4", ckpt)
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [r.split("|")[1:-1] for r in out.stdout.splitlines() if r.startswith("| ") and "_joint" in r]
    std = torch.load(ROOT / ckpt, weights_only=False, map_location="cpu")["actor_state_dict"]["distribution.std_param"]
    assert [r[0].strip() for r in rows] == list(get_mode("PLS-RP").actions)
    for r, s in zip(rows, std.tolist()):
        share, up, mean_abs, largest, got_std = (float(x) for x in r[1:])
        assert 0.0 <= share <= 1.0 and 0.0 <= up <= 1.0 and 0.0 <= mean_abs <= largest + 0.05
        assert up == 0.0 or share > 0.0
        assert abs(got_std - s) <= 5e-4


def _script(*args, timeout=900):
    return subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"),
    )


def test_solver_iterations_compares_every_variant_against_a_repeatable_default():
    """results/solver_iterations/solver_iterations.py (2 worlds x 3 control steps under run 5's policy): the default step taken twice
    from one state agrees to the bit, a variant of 20 iterations changes nothing, and a cap of 2 iterations is never
    exceeded."""
    out = _script("results/solver_iterations/solver_iterations.py", "policy", "2", "3")
    assert out.returncode == 0, out.stderr[-2000:]
    assert "differs by at most 0.0e+00 in a joint velocity" in out.stdout
    rows = {r.split("|")[1].strip(): r.split("|")[2:-1] for r in out.stdout.splitlines() if r.startswith("| ")}
    assert rows["ls_iterations 5"][2].strip() == "0.0e+00 / 0.0e+00 / 0.0e+00"  # the solver never needs 5 here
    assert int(rows["iterations 2"][0].split("/")[1]) <= 2 and int(rows["default (20, 10, 1e-8)"][0].split("/")[1]) > 2


def test_rollout_fingerprint_of_one_stack_matches_itself(tmp_path):
    """results/warp_release/rollout_fingerprint.py: two recordings on one software stack compare identical (exit 0), also
    with larger constraint buffers (scene settings after the positional arguments); a recording of another mode does
    not (exit 1)."""
    a, b, c, d = (str(tmp_path / f"{k}.npz") for k in "abcd")
    for path, mode, *scene in ((a, "PLS-R"), (b, "PLS-R"), (c, "PLS-RP"), (d, "PLS-R", "njmax=300", "nconmax=50")):
        rec = _script("results/warp_release/rollout_fingerprint.py", "record", path, mode, "2", "20", *scene)
        assert rec.returncode == 0, rec.stderr[-2000:]
    assert "scene njmax=300 nconmax=50" in rec.stdout
    for other in (b, d):
        same = _script("results/warp_release/rollout_fingerprint.py", "compare", a, other)
        assert same.returncode == 0 and same.stdout.count("identical") == 3, same.stdout
    bad = _script("results/warp_release/rollout_fingerprint.py", "record", a, "njmax=300", "PLS-R")
    assert bad.returncode == 1 and "KEY=VALUE are scene settings" in bad.stderr, bad.stderr
    other = _script("results/warp_release/rollout_fingerprint.py", "compare", a, c)
    assert other.returncode == 1 and "differ" in other.stdout, other.stdout


def test_constraint_rows_lists_the_worlds_above_the_threshold_with_their_contacts():
    """results/constraint_rows.py (2 worlds x 6 steps, listing every world above 1 row): the summary lines after the
    control steps and over their substeps (the substeps' most at least the steps' last), and each listed world with
    no more rows than the substeps' maximum, at a substep of the 3, and its contacts by geom pair (the roller always
    on the ground)."""
    import re

    out = _script("results/constraint_rows.py", "3", "2", "6", "all", "cpu", "1")
    assert out.returncode == 0, out.stderr[-2000:]
    most = int(re.search(r"constraint rows per world max (\d+)", out.stdout).group(1))
    sub = re.search(
        r"the most rows of any substep of a control step, per world: max (\d+), .* mean ([\d.]+);", out.stdout
    )
    mean = float(
        re.search(r"constraint rows per world max \d+, 99.9th percentile \d+, mean ([\d.]+);", out.stdout).group(1)
    )
    assert sub and int(sub.group(1)) >= most and float(sub.group(2)) >= mean, out.stdout
    listed = [ln for ln in out.stdout.splitlines() if ln.startswith("world ")]
    assert 1 <= len(listed) <= 2 and "world-steps above 1: " in out.stdout
    for ln in listed:
        rows, step, substep = (
            int(g) for g in re.match(r"world \d+: (\d+) rows at step (\d+), substep (\d+): ", ln).groups()
        )
        assert 1 < rows <= int(sub.group(1)) and 0 <= step < 6 and 0 <= substep < 3 and "Roller -- ground x" in ln, ln


def test_teacher_noise_reads_the_roller_noisily_and_refuses_a_deployable_actor():
    """results/deployable/teacher_noise.py on run 5 (2 worlds x 40 steps): exact readings keep both worlds standing;
    so does the mean of four exact readings; a roller reading 1 m off at random throws them; a deployable checkpoint
    (no roller position to read) is refused in one line."""
    out = _script("results/deployable/teacher_noise.py", "2", "0:1", "0:4", "1.0:1", "steps=40")
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [r.split("|")[1:-1] for r in out.stdout.splitlines() if r.startswith("| ") and "±" in r]
    assert [(r[0].strip(), r[1].strip()) for r in rows] == [("0", "1"), ("0", "4"), ("1000", "1")]
    for r in rows[:2]:
        assert r[2].strip() == "40.0 ± 0.0" and r[3].strip() == "2 of 2", r
    assert float(rows[2][2].split("±")[0]) < 40 and rows[2][3].strip() == "0 of 2"
    student = "results/deployable/distill_rs_cpu_noisy_h16/model_229.pt"
    bad = _script("results/deployable/teacher_noise.py", student, "2", "0:1", "steps=2")
    assert bad.returncode == 1 and "was trained with obs=deployable" in bad.stderr, bad.stderr[-500:]


def test_dr_failures_gives_the_draws_of_sim2sims_own_episodes(tmp_path):
    """results/deployable/dr_failures.py on the committed true-roller student (8 episodes in numpy, randomization on): the
    episodes of balance.sim2sim's validation with the same options (the same mean length), one row per link's mass
    and per actuator's kp and kd, three of their totals and the centre of mass's shift, each scale inside the run's
    randomization range and each correlation in [-1, 1]; the left foot's mean distance from its spot in the full
    and the failed episodes, which count them all and lie below the foot_far limit (a failure's last steps left out);
    without randomize=true one error line."""
    import re

    import yaml

    from balance import sim2sim as S

    run = "results/deployable/finetune_true_gpu"
    args = [f"{run}/export_776/exported", f"config={run}/config.yaml", "episodes=8", "backend=numpy"]
    out = _script("results/deployable/dr_failures.py", *args, "randomize=true")
    assert out.returncode == 0, out.stderr[-2000:]
    ref = S.run(args[0], S.parse_args([*args, "randomize=true", "tolerance_episodes=0", f"out_dir={tmp_path}"])[1])
    got = re.search(r"^8 episodes .*: steps alive ([\d.]+) ± ([\d.]+), (\d+) full", out.stdout, re.M)
    assert got and float(got.group(1)) == round(ref["validation"]["steps_mean"], 1), out.stdout
    assert 0 < int(got.group(3)) < 8  # these 8 episodes vary: the correlations are defined
    ends = dict(
        re.findall(r"(\w+) (\d+(?: \(at step \d+ ± \d+\))?)(?:,|$)", out.stdout.split("ends: ")[1].splitlines()[0])
    )
    assert set(ends) == set(S.REASONS.values()) and ends["time_out"] == got.group(3), ends
    failed = {k: v for k, v in ends.items() if k != "time_out" and v != "0"}
    assert failed and all(re.fullmatch(r"\d+ \(at step \d+ ± \d+\)", v) for v in failed.values()), ends
    assert sum(int(v.split()[0]) for v in failed.values()) >= 8 - int(got.group(3))  # a failure has a reason or more
    foot = re.search(
        r"full episodes ([\d.]+) ± [\d.]+ mm \((\d+)\), failed ([\d.]+) ± [\d.]+ mm \((\d+)\); corr\. with steps "
        r"alive ([-+][\d.]+), with the COM's sideways shift \|y\| ([-+][\d.]+)\. Early on .*: full [\d.]+ ± [\d.]+ mm "
        r"\((\d+)\), failed",
        out.stdout,
    )
    assert foot and foot.group(2) == got.group(3) and int(foot.group(4)) == 8 - int(got.group(3)), out.stdout
    assert all(0 < float(foot.group(k)) < 80 for k in (1, 3)) and int(foot.group(7)) == int(got.group(3))
    assert all(-1 <= float(foot.group(k)) <= 1 for k in (5, 6))
    env = yaml.safe_load((ROOT / run / "config.yaml").read_text())["env"]
    rows = [r.split("|")[1:-1] for r in out.stdout.splitlines() if r.startswith("| ") and "draw" not in r]
    kinds = [r[0].split()[0].rstrip(",") for r in rows]
    n_act = kinds.count("kp") - 1  # and the mean of the actuators
    assert n_act == kinds.count("kd") - 1 > 0 and kinds.count("mass") - 1 == len(rows) - 2 * n_act - 8 > 0
    assert {"mass, the robot's total", "kp, mean of the actuators", "kd, mean of the actuators"} <= {
        r[0].strip() for r in rows
    }
    assert kinds.count("COM") == 5  # x, y, z and abs(x), abs(y) [mm]
    for r, kind in zip(rows, kinds):
        lo, hi = (float(v) for v in r[1].split(" to "))
        bounds = {"mass": env["mass_range"], "kp": env["kp_range"], "kd": env["kd_range"], "COM": (-100.0, 100.0)}
        assert bounds[kind][0] - 1e-9 <= lo <= hi <= bounds[kind][1] + 1e-9, r
        assert -1.0 <= float(r[2]) <= 1.0
    one = _script("results/deployable/dr_failures.py", *args[:2], "episodes=1", "backend=numpy", "randomize=true")
    assert one.returncode == 0 and "(every episode lasted as long: no correlation to give)" in one.stdout
    assert "nan" not in one.stdout
    bad = _script("results/deployable/dr_failures.py", *args)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines() == [
        "error: dr_failures.py needs randomize=true (it studies the randomization's draws)"
    ]
    other = tmp_path / "other.yaml"  # another mode's config: the policy's 60 observations are not its env's
    other.write_text((ROOT / run / "config.yaml").read_text().replace("mode: PLS-R", "mode: FA"))
    wrong = _script("results/deployable/dr_failures.py", args[0], f"config={other}", "episodes=1", "randomize=true")
    lines = wrong.stderr.strip().splitlines()
    assert wrong.returncode != 0 and len(lines) == 1 and re.match(r"error: .* observations but .* gives", lines[0]), (
        wrong.stderr[-1000:]
    )


def _deployable_study():
    """results/deployable/study.py, the helpers its scripts share (their folder is on sys.path when they run)."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("study", ROOT / "results/deployable/study.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_study_window_means_and_fits_against_references():
    """study.window_means against a loop of numpy means on random data; study.fit_r2 scores a target that is a
    linear function of the inputs near 1 (both fits), and a target independent of them near or below 0."""
    import numpy as np

    study = _deployable_study()
    rng = np.random.default_rng(3)
    x = rng.normal(size=(50, 4, 3))
    steps = range(9, 50, 7)
    for h in (1, 4, 10):
        want = np.array([x[t - h + 1 : t + 1].mean(0) for t in steps])
        np.testing.assert_allclose(study.window_means(x, steps, h), want, atol=1e-12)
    xs = [rng.normal(size=(n, 6)) for n in (2000, 500)]
    w = rng.normal(size=6)
    lin, mlp = study.fit_r2(xs, [x @ w + 0.3 for x in xs], epochs=10)
    assert lin > 0.999 and mlp > 0.95, (lin, mlp)
    lin, mlp = study.fit_r2(xs, [rng.normal(size=len(x)) for x in xs], epochs=10)
    assert lin < 0.05 and mlp < 0.05, (lin, mlp)


def test_com_shift_observability_fits_the_shift_of_sim2sims_own_episodes(tmp_path):
    """results/deployable/com_shift_observability.py on the committed true-roller teacher (12 episodes, randomization
    on): the episodes of balance.sim2sim's validation with the same options (the same mean length), its 60 inputs,
    one row per feature (one input, three input windows, three action windows) with every R^2 at most 1 and the
    test samples of the last quarter of the episodes (every 10 steps from 150 to the last 10 of each); without
    randomize=true, with a missing policy or a bad option, or too few episodes to fit and score, one error line."""
    import re

    from balance import sim2sim as S

    args = ["results/deployable/teacher_true_cpu/model_239.pt", "episodes=12", "backend=numpy"]
    out = _script("results/deployable/com_shift_observability.py", *args, "randomize=true")
    assert out.returncode == 0, out.stderr[-2000:]
    ref = S.run(args[0], S.parse_args([*args, "randomize=true", "tolerance_episodes=0", f"out_dir={tmp_path}"])[1])
    got = re.search(r"^12 episodes .*, 60 inputs\): steps alive ([\d.]+) ± ", out.stdout, re.M)
    assert got and float(got.group(1)) == round(ref["validation"]["steps_mean"], 1), out.stdout
    rows = [r.split("|")[1:-1] for r in out.stdout.splitlines() if r.startswith("| ") and "fitted from" not in r]
    assert [r[0].strip() for r in rows] == ["one input"] + [
        f"mean of the {w} {h} {k}" for w, k in (("last", "inputs"), ("policy's last", "actions")) for h in (8, 32, 128)
    ]
    assert ref["validation"]["steps_mean"] == 1000  # these 12 episodes run to the end: 3 test episodes x 84 samples
    for r in rows:
        scores = [float(v) for cell in r[1:3] for v in cell.split(" / ")]
        assert all(s <= 1.0 for s in scores) and int(r[3]) == 3 * len(range(150, 990, 10)), r
    bad = _script("results/deployable/com_shift_observability.py", *args)
    assert bad.returncode != 0 and bad.stderr.strip().splitlines() == [
        "error: com_shift_observability.py needs randomize=true (it studies the randomization's draws)"
    ]
    for argv in (["results/deployable/nowhere.pt", "randomize=true"], [args[0], "episodes=many", "randomize=true"]):
        wrong = _script("results/deployable/com_shift_observability.py", *argv)
        lines = wrong.stderr.strip().splitlines()
        assert wrong.returncode != 0 and len(lines) == 1 and lines[0].startswith("error: "), wrong.stderr[-1000:]
    few = _script(
        "results/deployable/com_shift_observability.py", args[0], "episodes=3", "backend=numpy", "randomize=true"
    )
    assert few.returncode != 0 and few.stderr.strip().splitlines() == [
        "error: 3 of the 3 episodes lasted longer than 160 steps; the fits need at least 4 (3 to fit, 1 to score): ask "
        "for more episodes="
    ]
