"""balance.sweep on the CPU: a tiny sweep (2 modes x 2 seeds) writes Fig. 5, both tables and the README; a rerun
skips what is done; a larger max_iterations resumes (a seed resumed in a batch equals the seed resumed alone); the
aggregation on synthetic metrics.csv files (alignment, crossing step, mean ± std); clear errors."""

import contextlib
import csv
import hashlib
import io
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import yaml

from balance import logger, sweep, training
from balance.outputs import sha256
from balance.sweep import PAPER_TABLE_VI

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "modes=[PLS-R,PLS-RP]",
    "seeds=[1,2]",
    "num_envs=4",
    "num_steps_per_env=8",
    "max_iterations=2",
    "save_interval=1",
    "eval.episodes=4",
    "eval.tolerance_episodes=2",
    "eval.num_envs=2",
]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _mtimes(runs: Path) -> dict:
    return {
        str(p.relative_to(runs)): p.stat().st_mtime_ns
        for p in sorted(runs.rglob("*"))
        if p.name.startswith("model_") or p.name == "eval.json"
    }


def _script(*args, cwd):
    env = dict(
        os.environ, WARP_CACHE_PATH=os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warpcache")), PYTHONPATH=str(ROOT)
    )
    return subprocess.run(
        [sys.executable, "-m", "balance.sweep", *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


# ---------------------------------------------------------------------------------------------------- a tiny sweep
@pytest.fixture(scope="module")
def first(tmp_path_factory, cpu):
    base = tmp_path_factory.mktemp("sweep")
    out, runs = base / "out", base / "runs"
    args = TINY + [f"out={out}", f"runs={runs}"]
    assert sweep.main(args) == 0
    files = {n: (out / n).read_text() for n in ("README.md", "thresholds.md", "table_vi.md", "per_seed.csv")}
    shutil.copytree(runs / "PLS-R" / "s1", base / "alone_s1")  # for the resume-alone comparison
    return SimpleNamespace(
        out=out,
        runs=runs,
        args=args,
        files=files,
        mtimes=_mtimes(runs),
        base=base,
        manifest=json.loads((out / "sweep.json").read_text()),
    )


def test_a_tiny_sweep_writes_the_figure_the_tables_and_the_readme(first):
    out, runs = first.out, first.runs
    png = (out / "fig5.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 10_000
    for n in ("fig5_curves.csv", "thresholds.csv", "table_vi.csv", "summary.json", "sweep.json"):
        assert (out / n).is_file(), n
    summary = json.loads((out / "summary.json").read_text())  # no path of this machine: relative to the folder
    assert (out / summary["runs"]).resolve() == runs.resolve() and not summary["runs"].startswith("/")
    man = first.manifest
    assert sorted(map(tuple, man["members"])) == [("PLS-R", 1), ("PLS-R", 2), ("PLS-RP", 1), ("PLS-RP", 2)]
    assert man["train_overrides"]["reward"] == "reward=reference"  # the sweep's default
    assert [(c["mode"], c["seeds"], c["kind"], c["finished"]) for c in man["chunks"]] == [
        ("PLS-R", [1, 2], "fresh", True),
        ("PLS-RP", [1, 2], "fresh", True),
    ]  # one seed batch per mode
    assert len(man["evaluations"]) == 4 and man["targets"] == {
        f"{m}/s{s}": 2 for m in ("PLS-R", "PLS-RP") for s in (1, 2)
    }
    evals = {}
    for m in ("PLS-R", "PLS-RP"):
        for s in (1, 2):
            d = runs / m / f"s{s}"
            assert {"model_0.pt", "model_1.pt", "metrics.csv", "config.yaml"} <= {p.name for p in d.iterdir()}
            cfg = yaml.safe_load((d / "config.yaml").read_text())
            assert cfg["seed"] == s and cfg["reward"] == "reference" and cfg["num_envs"] == 4
            e = json.loads((d / "sweep_eval" / "eval.json").read_text())
            assert e["iteration"] == 1 and e["validation"]["episodes"] == 4 and e["tolerance"]["episodes"] == 2
            evals[(m, s)] = e
    # Table VI: mean ± std (ddof=0) over the seeds of each seed's eval.json means, beside the paper's numbers
    table = first.files["table_vi.md"]
    for m, paper in (("PLS-R", "922 ± 14"), ("PLS-RP", "900 ± 16")):
        r = [evals[(m, s)]["validation"]["reward_mean"] for s in (1, 2)]
        st = [evals[(m, s)]["validation"]["steps_mean"] for s in (1, 2)]
        row = f"| {m} | 2 | {np.mean(r):.0f} ± {np.std(r):.0f} | {paper} | {np.mean(st):.0f} ± {np.std(st):.0f} |"
        assert row in table, (row, table)
        # the tolerance by our protocol and by the reference code's at both push lengths, beside the paper's
        tols = [
            [evals[(m, s)]["tolerances"][k]["tolerance_mean"] for s in (1, 2)]
            for k in ("ours", "reference 1/120 s", "reference 1/60 s")
        ]
        cells = " | ".join(f"{np.mean(t):.0f} ± {np.std(t):.0f}" for t in tols)
        assert f"| {cells} | {PAPER_TABLE_VI[m][2][0]} ± {PAPER_TABLE_VI[m][2][1]} |" in table, (cells, table)
    assert (
        "| Tolerance [N], ours | Tolerance [N], reference 1/120 s | Tolerance [N], reference 1/60 s | "
        "Tolerance [N] (paper) |" in table
    )
    assert "| FA | – | not run | 765 ± 62 | not run | 852 ± 66 | not run | not run | not run | 90 ± 11 |" in table
    thr = first.files["thresholds.md"]
    assert re.search(r"^\| PLS-R \| 2 \| 64 \| not reached \(max -?\d+ at \d+\) \| ≈ 140 M \|", thr, re.M), thr
    assert re.search(r"^\| PLS-RP \| 2 \| 64 \| .* \| ≈ 210 M \|", thr, re.M)
    assert [r["mode"] for r in _rows(out / "per_seed.csv")] == ["PLS-R", "PLS-R", "PLS-RP", "PLS-RP"]
    readme = first.files["README.md"]
    for text in (
        "![Fig. 5 reproduction](fig5.png)",
        "`reward=reference`",
        "Modes not run: FA, FL, PA, PL",
        "2 seed(s), the paper averages 5",
        "the paper 300.0 M",
        "4 validation and 2 tolerance episodes",
        "python -m balance.sweep modes=[PLS-R,PLS-RP] seeds=[1,2] max_iterations=2",
        "CPU (",
        table,
        thr,
    ):
        assert text in readme, text


def test_rerun_skips_finished_runs(first, tmp_path):
    stamp = _mtimes(first.runs)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert sweep.main(first.args) == 0
    log = buf.getvalue()
    assert "PLS-R: s1 trained (2 it), evaluated, s2 trained (2 it), evaluated" in log
    assert "batch of" not in log and "validation:" not in log  # neither trained nor evaluated again
    assert _mtimes(first.runs) == stamp == first.mtimes  # checkpoints and evaluations untouched
    man = json.loads((first.out / "sweep.json").read_text())
    assert len(man["chunks"]) == 2 and len(man["evaluations"]) == 4


def test_records_stand_in_for_a_lost_runs_folder(first, tmp_path, capsys):
    """Every finished, evaluated run is recorded in <out>/records (config, curve columns, evaluation, the final
    weights); on a machine without the runs folder a rerun neither trains nor evaluates them and writes the same
    tables; training them on is refused in one line; other eval settings re-evaluate them from the record's weights
    (a record without them: refused in one line too)."""
    from balance.runs import UsageError, load_checkpoint

    for m in ("PLS-R", "PLS-RP"):
        for s in (1, 2):
            rd, rec = first.runs / m / f"s{s}", first.out / "records" / m / f"s{s}"
            r = json.loads((rec / "record.json").read_text())
            assert (r["mode"], r["seed"], r["iteration"], r["env_steps"]) == (m, s, 1, 64)
            evaluated = json.loads((rec / "sweep_eval" / "eval.json").read_text())["checkpoint_sha256"]
            assert r["weights"] == {  # the record's file and the checkpoint it was cut from, the one evaluated
                "file": "model_1.pt",
                "sha256": sha256(rec / "model_1.pt"),
                "of_checkpoint_sha256": sha256(rd / "model_1.pt"),
            } and evaluated == sha256(rd / "model_1.pt") != sha256(rec / "model_1.pt")
            for n in ("sweep_eval/eval.json", "sweep_eval/options.json", "config.yaml"):
                assert (rec / n).read_bytes() == (rd / n).read_bytes(), n
            kept = _rows(rec / "metrics.csv")
            assert list(kept[0]) == list(sweep.RECORD_COLUMNS)
            assert kept == [{k: x[k] for k in sweep.RECORD_COLUMNS} for x in _rows(rd / "metrics.csv")]
            weights, full = load_checkpoint(rec / "model_1.pt"), load_checkpoint(rd / "model_1.pt")
            assert "optimizer_state_dict" not in weights and weights["iter"] == full["iter"] == 1
            assert all(torch.equal(weights["actor_state_dict"][k], v) for k, v in full["actor_state_dict"].items())
            assert (rec / "model_1.pt").stat().st_size < (rd / "model_1.pt").stat().st_size / 2
            with pytest.raises(UsageError, match="holds the weights only .*not be resumed"):
                load_checkpoint(rec / "model_1.pt", resume=True)
    out = tmp_path / "out"  # a new checkout: the results folder, no runs folder beside it
    shutil.copytree(first.out, out)
    for rec in (out / "records" / "PLS-R").iterdir():  # PLS-R's records without their weights (older records)
        (rec / "model_1.pt").unlink()
    before = {n: (out / n).read_text() for n in ("table_vi.md", "thresholds.md", "curves_per_seed.csv")}
    stamp = (out / "records" / "PLS-R" / "s1" / "record.json").read_text()
    capsys.readouterr()
    assert sweep.main([f"out={out}"]) == 0
    log = capsys.readouterr().out
    assert "PLS-R: s1 trained (2 it), evaluated (its record only: no checkpoint)" in log, log
    assert "batch of" not in log and "validation:" not in log and not (tmp_path / "runs").exists()
    for n, text in before.items():
        assert (out / n).read_text() == text, n
    assert (out / "records" / "PLS-R" / "s1" / "record.json").read_text() == stamp
    readme = (out / "README.md").read_text()
    assert "Known from their records only (`records/`: config, curve, evaluation): PLS-R s1, PLS-R s2" in readme
    assert sweep.main(["status", f"out={out}"]) == 0
    status = capsys.readouterr().out
    assert "PLS-R   s2   trained (2 it), evaluated (its record only: no checkpoint)" in status, status
    assert "PLS-RP  s2   trained (2 it), evaluated (its record and final weights only)" in status, status
    for args, text in (
        (["modes=[PLS-R]", "max_iterations=3"], "so it cannot train on to 3"),
        (["modes=[PLS-RP]", "max_iterations=3"], "with the final weights only), so it cannot train on to 3"),
        (["modes=[PLS-R]", "eval.episodes=6"], "evaluated with other eval settings"),
    ):
        assert sweep.main([f"out={out}", *args]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "holds no checkpoint, only this sweep's record of its 2 iterations" in err[0], err
        assert text in err[0], err
    assert not (tmp_path / "runs").exists()
    assert sweep.main([f"out={out}", "modes=[PLS-RP]", "eval.episodes=6"]) == 0  # re-evaluated from the weights
    assert "PLS-RP: s1 trained (2 it), to evaluate (its record and final weights only)" in capsys.readouterr().out
    for s in (1, 2):
        rec = out / "records" / "PLS-RP" / f"s{s}" / "sweep_eval"
        assert json.loads((rec / "options.json").read_text())["episodes"] == 6
        assert json.loads((rec / "eval.json").read_text())["iteration"] == 1
    assert not (tmp_path / "runs").exists()
    shutil.rmtree(out / "records" / "PLS-RP" / "s2")  # neither run dir nor record: that seed's training is lost
    assert sweep.main(["aggregate", f"out={out}"]) == 0
    readme = (out / "README.md").read_text()
    assert "* 1 training chunk(s) are lost (" in readme and "): PLS-RP s1, s2, iterations 0–1, " in readme, readme
    per = {(r["mode"], r["seed"]): r for r in _rows(out / "per_seed.csv")}
    assert per[("PLS-RP", "2")]["iterations"] == "0" and per[("PLS-RP", "1")]["iterations"] == "2"


def test_a_run_dir_that_lost_its_evaluation_keeps_its_records(first, tmp_path, capsys):
    """A run dir whose sweep_eval/ is gone (checkpoints still there) counts as evaluated by its record's evaluation
    of the same iteration: status says so, a rerun neither trains nor evaluates it, the tables stay the same."""
    out, runs = tmp_path / "out", tmp_path / "runs"
    shutil.copytree(first.out, out)
    shutil.copytree(first.runs, runs)
    shutil.rmtree(runs / "PLS-R" / "s1" / "sweep_eval")
    before = {n: (out / n).read_text() for n in ("table_vi.md", "per_seed.csv")}
    capsys.readouterr()
    assert sweep.main(["status", f"out={out}"]) == 0
    status = capsys.readouterr().out
    assert "PLS-R   s1   trained (2 it), evaluated" in status, status
    assert sweep.main([f"out={out}", "modes=[PLS-R]"]) == 0
    log = capsys.readouterr().out
    assert "PLS-R: s1 trained (2 it), evaluated, s2 trained (2 it), evaluated" in log, log
    assert "batch of" not in log and "validation:" not in log
    assert not (runs / "PLS-R" / "s1" / "sweep_eval").exists()
    for n, text in before.items():
        assert (out / n).read_text() == text, n
    (out / "records" / "PLS-R" / "s1" / "record.json").unlink()  # no record either: to evaluate again
    assert sweep.main(["status", f"out={out}"]) == 0
    assert "PLS-R   s1   trained (2 it), to evaluate" in capsys.readouterr().out


def test_the_report_names_training_no_chunk_records(first, tmp_path):
    """Iterations of a seed that no chunk of the manifest covers (trained before the manifest, or by another sweep
    folder) are named in one line, so the hardware line's wall time is not read as the whole training."""
    for n in ("out", "runs"):
        shutil.copytree(getattr(first, n), tmp_path / n)
    out = tmp_path / "out"
    man = json.loads((out / "sweep.json").read_text())
    assert "no chunk of this manifest" not in (out / "README.md").read_text()  # every iteration recorded
    chunks = [c for c in man["chunks"] if c["mode"] != "PLS-RP"]  # PLS-RP's training: recorded nowhere
    assert len(chunks) == 1 and chunks[0]["mode"] == "PLS-R"
    chunks[0]["from_iteration"] = 1  # PLS-R's first iteration: before the manifest's chunk
    man["chunks"] = chunks
    (out / "sweep.json").write_text(json.dumps(man))
    assert sweep.main(["aggregate", f"out={out}"]) == 0
    lines = [x for x in (out / "README.md").read_text().splitlines() if "no chunk of this manifest" in x]
    assert len(lines) == 1 and lines[0].endswith(": PLS-R s1, s2, iterations 0–0; PLS-RP s1, s2, iterations 0–1."), (
        lines
    )


def test_unrecorded_iterations_against_a_set_reference():
    """report._unrecorded on random chunks (overlapping, out of order, with and without 'reached') against the
    iterations no chunk's span holds, counted one by one."""
    from balance.sweep.report import _unrecorded

    rng = np.random.default_rng(3)
    for _ in range(200):
        now = {(m, s): int(rng.integers(0, 30)) for m in ("PLS-R", "FA") for s in (1, 2)}
        chunks = []
        for _ in range(int(rng.integers(0, 5))):
            lo = int(rng.integers(0, 30))
            c = {"mode": str(rng.choice(["PLS-R", "FA"])), "seeds": [1, 2] if rng.random() < 0.5 else [2]}
            c |= {"from_iteration": lo, "to_iteration": lo + int(rng.integers(0, 10))}
            if rng.random() < 0.5:
                c["reached"] = {f"s{s}": lo + int(rng.integers(0, 10)) for s in c["seeds"]}
            chunks.append(c)
        want = {}
        for (m, s), its in now.items():
            held = set()
            for c in chunks:
                if c["mode"] == m and s in c["seeds"]:
                    hi = (c.get("reached") or {}).get(f"s{s}", c["to_iteration"] + 1)
                    held |= set(range(c["from_iteration"], hi))
            missing = sorted(set(range(its)) - held)
            want[(m, s)] = missing
        got = {k: [] for k in now}
        for (m, lo, hi), seeds in _unrecorded(chunks, now):
            assert lo < hi
            for s in seeds:
                got[(m, s)] += list(range(lo, hi))
        assert {k: sorted(v) for k, v in got.items()} == want, (chunks, now)


def test_extending_max_iterations_resumes(first):
    # a later command: only the mode and the new length; every other setting comes from the manifest
    assert sweep.main([f"out={first.out}", "modes=[PLS-R]", "max_iterations=3"]) == 0
    after = _mtimes(first.runs)
    for s in (1, 2):
        d = first.runs / "PLS-R" / f"s{s}"
        assert (d / "model_2.pt").is_file()
        for old in ("model_0.pt", "model_1.pt"):
            assert after[f"PLS-R/s{s}/{old}"] == first.mtimes[f"PLS-R/s{s}/{old}"]
        rows = _rows(d / "metrics.csv")
        assert [int(r["iteration"]) for r in rows] == [0, 1, 2] and [int(r["env_steps"]) for r in rows] == [32, 64, 96]
        ck = torch.load(d / "model_2.pt", weights_only=False)
        assert ck["iter"] == 2 and ck["infos"]["env_steps"] == 96 and ck["infos"]["config"]["max_iterations"] == 3
        assert json.loads((d / "sweep_eval" / "eval.json").read_text())["iteration"] == 2  # re-evaluated
    for k, v in first.mtimes.items():  # PLS-RP: not part of this command, untouched
        if k.startswith("PLS-RP/"):
            assert after[k] == v, k
    man = json.loads((first.out / "sweep.json").read_text())
    c = man["chunks"][-1]
    assert (c["mode"], c["seeds"], c["kind"], c["from_iteration"], c["to_iteration"]) == (
        "PLS-R",
        [1, 2],
        "resume",
        2,
        2,
    )
    assert man["targets"]["PLS-R/s1"] == 3 and man["targets"]["PLS-RP/s1"] == 2
    per = {(r["mode"], r["seed"]): r for r in _rows(first.out / "per_seed.csv")}
    assert per[("PLS-R", "1")]["iterations"] == "3" and per[("PLS-RP", "1")]["iterations"] == "2"
    assert per[("PLS-RP", "1")]["eval_iteration"] == "1"
    # the seed resumed inside the batch is the seed resumed alone, bit for bit
    alone = training.main([f"resume={first.base / 'alone_s1'}", "max_iterations=3"])
    a = torch.load(alone / "model_2.pt", weights_only=False)
    b = torch.load(first.runs / "PLS-R" / "s1" / "model_2.pt", weights_only=False)
    for key in ("actor_state_dict", "critic_state_dict"):
        for k in a[key]:
            assert torch.equal(a[key][k], b[key][k]), (key, k)
    assert (
        _rows(alone / "metrics.csv")[-1]["loss_value"]
        == _rows(first.runs / "PLS-R" / "s1" / "metrics.csv")[-1]["loss_value"]
    )


def test_a_rerun_may_not_change_the_protocol(first, capsys):
    assert sweep.main([f"out={first.out}", "num_envs=8"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and re.match(r"error: num_envs=8 differs from this sweep's num_envs=4", err[0]), err


def test_aggregate_script(first, tmp_path):
    r = _script("aggregate", f"out={first.out}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "| PLS-R | 2 |" in r.stdout and (first.out / "README.md").is_file()
    r = _script("modes=[PLS-R,XX]", f"out={tmp_path / 'o'}", cwd=tmp_path)
    assert r.returncode == 2
    assert r.stderr.strip().splitlines() == ["error: mode 'XX' is not allowed; allowed: FA, FL, PA, PL, PLS-R, PLS-RP"]
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["modes=[FOO]"], r"mode 'FOO' is not allowed; allowed: FA, FL, PA, PL, PLS-R, PLS-RP"),
        (["modes=[FA,FA]"], r"the modes must differ"),
        (["seeds=[1,1]"], r"the seeds must differ"),
        (["seeds=[a]"], r"non-empty list of integers"),
        (["nosuchkey=3"], r"unknown key 'nosuchkey'; allowed: modes, seeds, out, runs, evaluate, threshold, "),
        (["num_env=3"], r"^error: unknown key 'num_env'; did you mean num_envs\?$"),
        (["episodes=3"], r"^error: unknown key 'episodes'; did you mean eval.episodes\?$"),
        (["eval.episods=3"], r"^error: unknown key 'eval.episods'; did you mean eval.episodes\?$"),
        (["eval.scene.frition=1"], r"^error: unknown key 'eval.scene.frition'; did you mean eval.scene.friction\?$"),
        (["eval.push_dir=up"], r"eval.push_dir='up' is not allowed"),
        (["eval.mode=FA"], r"eval.mode= is set by the sweep"),
        (["seeds=[1]", "seeds=[2]"], r"seeds= is given twice"),
        (["mode=FA"], r"mode= is set by the sweep; use modes="),
        (["run_dir=x"], r"run_dir= is set by the sweep; use runs="),
        (["num_envs=0"], r"num_envs=0 is not allowed"),
        (["reward=bad"], r"reward='bad' is not allowed"),
        (["evaluate=maybe"], r"evaluate=maybe is not allowed"),
        (["stop_after_s=0"], r"stop_after_s=0 is not allowed; it must be a number of seconds > 0"),
        (["status", "stop_after_s=5"], r"status takes only out=, runs= and threshold="),
        (["frobnicate"], r"unknown command 'frobnicate'"),
        (["aggregate", "num_envs=4"], r"aggregate takes only out=, runs= and threshold="),
        (["status"], r"no sweep in"),
    ],
)
def test_bad_input_is_one_error_line(args, message, tmp_path, capsys):
    assert sweep.main(args + [f"out={tmp_path / 'out'}"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and re.search(message, err[0]), err
    assert not (tmp_path / "out").exists()  # nothing written


# ---------------------------------------------------------------------------------------------------- aggregation
def _write_metrics(path: Path, steps, rewards):
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=logger.METRIC_COLUMNS, extrasaction="ignore")
        w.writeheader()
        for i, (x, y) in enumerate(zip(steps, rewards)):
            w.writerow({"iteration": i, "env_steps": int(x), "mean_reward": y})


def test_seed_average_aligns_on_env_steps_and_finds_the_crossing(tmp_path):
    # two seeds logged on different step grids; their mean is 5 per million steps, crossing 800 at 160 M
    x1 = np.arange(1, 301) * 1e6
    x2 = np.arange(1, 151) * 2e6 + 0.5e6
    y1 = 5 * x1 / 1e6 - 50
    y2 = 5 * x2 / 1e6 + 50
    _write_metrics(tmp_path / "a.csv", x1, ["nan"] + list(y1[1:]))  # rsl-rl logs nan before any episode ends
    _write_metrics(tmp_path / "b.csv", x2, y2)
    c1, c2 = sweep.read_metrics(tmp_path / "a.csv"), sweep.read_metrics(tmp_path / "b.csv")
    assert len(c1[0]) == 299 and c1[0][0] == 2e6
    grid, mean, std = sweep.seed_average([c1, c2])
    assert grid[0] == 2.5e6 and grid[-1] == 300e6  # the range both seeds cover
    np.testing.assert_allclose(mean, 5 * grid / 1e6, rtol=0, atol=1e-9)
    np.testing.assert_allclose(std, 50.0, atol=1e-9)  # population std of ±50
    assert sweep.first_crossing(grid, mean, 800) == pytest.approx(160e6)
    assert sweep.first_crossing(grid, mean, 2000) is None
    assert sweep.first_crossing(np.array([1.0, 2.0]), np.array([900.0, 950.0]), 800) == 1.0
    assert sweep.first_crossing(np.array([0.0, 10.0]), np.array([700.0, 900.0]), 800) == pytest.approx(5.0)
    assert sweep.mean_std([910, 930]) == (920.0, 10.0) and sweep.mean_std([None]) is None


def _fake_run(runs: Path, mode: str, seed: int, steps, rewards, evaluation=None, last_it=299):
    d = runs / mode / f"s{seed}"
    _write_metrics(d / "metrics.csv", steps, rewards)
    (d / f"model_{last_it}.pt").write_bytes(b"")  # only its name matters here
    (d / "config.yaml").write_text(
        yaml.safe_dump({"mode": mode, "seed": seed, "reward": "reference", "num_envs": 4096, "num_steps_per_env": 32})
    )
    if evaluation:
        r, st, t = evaluation
        (d / "sweep_eval").mkdir()
        (d / "sweep_eval" / "eval.json").write_text(
            json.dumps(
                {
                    "iteration": last_it,
                    "mode": mode,
                    "device": "cuda:0",
                    "randomize": False,
                    "sampling": "quota",
                    "validation": {
                        "episodes": 2048,
                        "max_episode_length": 1000,
                        "reward_mean": r,
                        "reward_std": 1.0,
                        "steps_mean": st,
                        "steps_std": 1.0,
                    },
                    "tolerance": {
                        "episodes": 2048,
                        "tolerance_mean": t,
                        "tolerance_std": 1.0,
                        "push_dir": "horizontal",
                        "push_interval_steps": 120,
                        "push_increment_n": 10.0,
                        "push_duration_steps": 1,
                    },
                }
            )
        )


def test_aggregate_on_synthetic_runs(tmp_path):
    runs, out = tmp_path / "runs", tmp_path / "out"
    x = np.arange(1, 301) * 131072 * 8.0  # 300 logged iterations up to 314.6 M steps
    _fake_run(runs, "PLS-R", 1, x, 5 * x / 1e6 - 50, (910.0, 970.0, 100.0))
    _fake_run(runs, "PLS-R", 2, x, 5 * x / 1e6 + 50, (930.0, 980.0, 110.0))
    _fake_run(runs, "PL", 3, x, np.minimum(500.0, x / 1e5), (480.0, 600.0, 30.0))
    _fake_run(runs, "FA", 1, x, x / 1e6)  # not evaluated
    assert sweep.main(["aggregate", f"out={out}", f"runs={runs}"]) == 0
    thr = (out / "thresholds.md").read_text()
    assert "| PLS-R | 2 | 314.6 M | 160.0 M | ≈ 140 M | s1: 170.0 M, s2: 150.0 M |" in thr, thr
    assert re.search(r"^\| PL \| 1 \| 314\.6 M \| not reached \(max 500 at 50\.3 M\) \| not stated \|", thr, re.M), thr
    assert "| FL | – | not run |" in thr
    tab = (out / "table_vi.md").read_text()
    # evaluations with our protocol alone (older eval.json files): the reference columns stay empty
    assert "| PLS-R | 2 | 920 ± 10 | 922 ± 14 | 975 ± 5 | 974 ± 13 | 105 ± 5 | – | – | 104 ± 3 |" in tab, tab
    assert "| PL | 1 | 480 ± 0 | 533 ± 203 | 600 ± 0 | 665 ± 255 | 30 ± 0 | – | – | 37 ± 9 |" in tab
    assert "| FA | 0 | not evaluated | 765 ± 62 |" in tab
    assert "| PLS-RP | – | not run | 900 ± 16 |" in tab
    curves = _rows(out / "fig5_curves.csv")
    pr = [r for r in curves if r["mode"] == "PLS-R"]
    assert len(pr) == 300 and float(pr[0]["reward_std"]) == pytest.approx(50.0)
    own = _rows(out / "curves_per_seed.csv")  # every seed's own curve: 4 runs x 300 iterations
    assert len(own) == 1200 and {(r["mode"], r["seed"]) for r in own} == {
        ("PLS-R", "1"),
        ("PLS-R", "2"),
        ("PL", "3"),
        ("FA", "1"),
    }
    s2 = [r for r in own if r["mode"] == "PLS-R" and r["seed"] == "2"]
    assert int(s2[9]["env_steps"]) == int(x[9])
    assert float(s2[9]["mean_reward"]) == pytest.approx(5 * x[9] / 1e6 + 50, rel=1e-5)
    s = json.loads((out / "summary.json").read_text())
    assert s["modes"]["PLS-R"]["crossing"] == pytest.approx(160e6) and s["modes"]["PL"]["crossing"] is None
    assert (out / "fig5.png").read_bytes()[:4] == b"\x89PNG"
    readme = (out / "README.md").read_text()
    assert "no manifest: run folders scanned" in readme and "FA: seed(s) 1 not evaluated" in readme
    assert "Training hardware**: not recorded" in readme


def test_a_time_budget_stops_the_sweep_and_a_rerun_finishes_it(tmp_path, cpu, capsys):
    """stop_after_s=: the batch in progress stops with checkpoints, nothing else starts (no evaluation, no later
    mode), the chunk is recorded as unfinished; the same command without the budget finishes and evaluates."""
    args = [a for a in TINY if not a.startswith("modes=")] + [
        "modes=[PLS-R,PLS-RP]",
        f"out={tmp_path / 'out'}",
        f"runs={tmp_path / 'runs'}",
    ]
    assert sweep.main(args + ["stop_after_s=0.001"]) == 0
    log = capsys.readouterr().out
    assert "time budget reached (stop_after_s=0.001)" in log and "validation:" not in log
    runs = tmp_path / "runs"
    for s in (1, 2):
        assert [int(r["iteration"]) for r in _rows(runs / "PLS-R" / f"s{s}" / "metrics.csv")] == [0]
    assert not (runs / "PLS-RP").exists()
    thr = {ln.split(" | ")[0]: ln for ln in (tmp_path / "out" / "thresholds.md").read_text().splitlines()}
    assert thr["| PLS-R"].endswith("| s1: not reached, s2: not reached |"), thr  # one iteration each
    assert thr["| PLS-RP"].endswith("| s1: not trained, s2: not trained |"), thr  # the budget stopped the sweep
    man = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert len(man["chunks"]) == 1 and man["chunks"][0]["finished"] is False
    assert man["chunks"][0]["reached"] == {"s1": 1, "s2": 1} and "stop_after_s" not in json.dumps(man)
    assert sweep.main(args) == 0
    man = json.loads((tmp_path / "out" / "sweep.json").read_text())
    assert [(c["mode"], c["kind"], c["finished"]) for c in man["chunks"]] == [
        ("PLS-R", "fresh", False),
        ("PLS-R", "resume", True),
        ("PLS-RP", "fresh", True),
    ]
    assert len(man["evaluations"]) == 4
    # the resume found every seed's worlds' state on the same disk: an exact continuation, nothing to flag
    assert [c.get("worlds_restored") for c in man["chunks"]] == [None, True, None]
    assert not any("worlds_reset" in c for c in man["chunks"])
    assert "Resumed without the worlds' state" not in (tmp_path / "out" / "README.md").read_text()


def test_the_sweep_folder_alone_continues_an_unfinished_run(tmp_path, cpu, capsys):
    """After every chunk each run's latest checkpoint (with the optimizer), config and full curve are kept in
    <out>/ckpt/<mode>/s<seed>: with the runs folder gone, status and the figure and tables still see the runs, a rerun
    restores the checkpoints into the run dirs and finishes from there, and once the records hold the final weights
    the kept checkpoints are gone."""
    from balance.runs import load_checkpoint

    out, runs = tmp_path / "out", tmp_path / "runs"
    args = [a for a in TINY if not a.startswith("modes=")] + ["modes=[PLS-R]", f"out={out}", f"runs={runs}"]
    assert sweep.main(args + ["stop_after_s=0.001", "save_best_after=0"]) == 0
    files = ["best.json", "config.yaml", "metrics.csv", "model_0.pt", "model_best.pt"]
    for s in (1, 2):
        kept, rd = out / "ckpt" / "PLS-R" / f"s{s}", runs / "PLS-R" / f"s{s}"
        assert sorted(p.name for p in kept.iterdir()) == files
        for n in files:
            assert (kept / n).read_bytes() == (rd / n).read_bytes(), n
        assert "optimizer_state_dict" in load_checkpoint(kept / "model_0.pt")  # what resuming needs
        assert "optimizer_state_dict" in load_checkpoint(kept / "model_best.pt")  # a new run may start from it
    shutil.rmtree(runs)  # another machine: the sweep folder alone
    capsys.readouterr()
    assert sweep.main(["status", f"out={out}"]) == 0
    status = capsys.readouterr().out
    assert f"PLS-R   s2   at model_0.pt of 2 it, kept in {out / 'ckpt' / 'PLS-R' / 's2'}" in status, status
    assert sweep.main(["aggregate", f"out={out}"]) == 0
    thr = {ln.split(" | ")[0]: ln for ln in (out / "thresholds.md").read_text().splitlines()}
    assert thr["| PLS-R"].endswith("| s1: not reached, s2: not reached |"), thr  # the kept curves
    assert "Known from their kept checkpoints only (`ckpt/`" in (out / "README.md").read_text()
    assert not runs.exists()
    assert sweep.main(args) == 0
    log = capsys.readouterr().out
    assert f"PLS-R s1: model_0.pt restored from {out / 'ckpt' / 'PLS-R' / 's1'} into {runs / 'PLS-R' / 's1'}" in log
    assert "PLS-R: s1 at model_0.pt of 2 it, to resume, s2 at model_0.pt of 2 it, to resume" in log, log
    man = json.loads((out / "sweep.json").read_text())
    assert [(c["kind"], c["from_iteration"], c["finished"]) for c in man["chunks"]] == [
        ("fresh", 0, False),
        ("resume", 1, True),
    ]
    assert man["chunks"][1]["worlds_restored"] is False  # the kept checkpoints carry no worlds' state
    assert man["chunks"][1]["worlds_reset"] == {"s1": "state_0.pt is not there", "s2": "state_0.pt is not there"}
    readme = (out / "README.md").read_text()
    assert (
        "* Resumed without the worlds' state beside the checkpoint (every world" in readme
        and "PLS-R at iteration 1." in readme
    )
    assert len(man["evaluations"]) == 2
    for s in (1, 2):
        rd, rec = runs / "PLS-R" / f"s{s}", out / "records" / "PLS-R" / f"s{s}"
        assert [int(r["iteration"]) for r in _rows(rd / "metrics.csv")] == [0, 1]
        assert (rec / "model_1.pt").is_file()
        # the best checkpoint came back with the run and went on (save_best_after is not the sweep's protocol)
        best = json.loads((rd / "best.json").read_text())
        assert (rec / "best.json").read_text() == (rd / "best.json").read_text()
        record = json.loads((rec / "record.json").read_text())
        assert record["best"]["iteration"] == best["iteration"] and record["best"]["file"] == "model_best.pt"
        weights = load_checkpoint(rec / "model_best.pt")
        assert "optimizer_state_dict" not in weights and weights["iter"] == best["iteration"]
        assert record["best"]["sha256"] == hashlib.sha256((rec / "model_best.pt").read_bytes()).hexdigest()
    assert not (out / "ckpt").exists()  # the records hold the final weights


def test_git_version_ignores_the_sweeps_own_output_folder_and_results(tmp_path):
    """The sweep rewrites its out folder (sweep.json) before each chunk, and results/ holds the experiments'
    outputs; neither alone may mark the code dirty."""
    if shutil.which("git") is None:
        pytest.skip("git not installed")
    repo = tmp_path / "repo"
    (repo / "results" / "repro").mkdir(parents=True)
    (repo / "sweeps" / "mine").mkdir(parents=True)
    (repo / "code.py").write_text("x = 1\n")
    (repo / "results" / "repro" / "sweep.json").write_text("{}\n")
    (repo / "sweeps" / "mine" / "sweep.json").write_text("{}\n")

    def git(*a):
        subprocess.run(["git", "-C", str(repo), *a], check=True, capture_output=True)

    git("init", "-q")
    git("add", "-A")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "init")
    out = repo / "sweeps" / "mine"
    clean = sweep.git_version(exclude=out, root=repo)
    assert clean["dirty"] is False and clean["commit"] and len(clean["commit"]) == 12
    (out / "sweep.json").write_text('{"chunks": []}\n')
    assert sweep.git_version(exclude=out, root=repo)["dirty"] is False
    assert sweep.git_version(root=repo)["dirty"] is True  # without the exclusion it counts
    assert sweep.git_version(exclude=tmp_path / "elsewhere", root=repo)["dirty"] is True
    git("checkout", "-q", "--", "sweeps")
    (repo / "results" / "repro" / "sweep.json").unlink()  # another experiment's output moved or changed
    assert sweep.git_version(root=repo)["dirty"] is False
    (repo / "code.py").write_text("x = 2\n")
    assert sweep.git_version(exclude=out, root=repo) == {
        "commit": clean["commit"],
        "dirty": True,
        "changed": ["code.py"],
    }
    assert sweep.report._uncommitted(sweep.git_version(root=repo)) == " + uncommitted changes to `code.py`"
    assert sweep.report._uncommitted({"commit": "abc", "dirty": True}) == " + uncommitted changes"  # an older manifest
    assert sweep.report._uncommitted(clean) == ""
    (repo / "untracked.py").write_text("")
    git("checkout", "-q", "--", "code.py")
    assert sweep.git_version(exclude=out, root=repo)["dirty"] is False  # untracked files are not the code's state


# ---------------------------------------------------------------------------------------------------- compare
def _fake_sweep(out: Path, train_overrides: dict, runs: dict) -> None:
    """A sweep folder whose manifest names ``runs`` ({(mode, seed): (rewards(x), evaluation or None)}), each run
    evaluated with the sweep's default evaluation options where an evaluation is given."""
    import dataclasses

    opts = {
        k: v
        for k, v in dataclasses.asdict(sweep.eval_options({})).items()
        if k not in sweep.EVAL_NON_PROTOCOL + sweep.EVAL_EXCLUDED
    }
    x = np.arange(1, 301) * 131072 * 8.0  # 300 logged iterations up to 314.6 M steps
    for (mode, seed), (curve, evaluation) in runs.items():
        _fake_run(out / "runs", mode, seed, x, curve(x), evaluation)
        if evaluation:
            (out / "runs" / mode / f"s{seed}" / "sweep_eval" / "options.json").write_text(json.dumps(opts))
    man = sweep.Manifest(out)
    man.data.update(runs="runs", train_overrides=train_overrides, targets={f"{m}/s{s}": 300 for m, s in runs})
    man.add_members({m: [s for x, s in runs if x == m] for m, _ in runs})
    man.save()


def test_compare_draws_two_sweeps_together_and_tabulates_them_side_by_side(tmp_path, monkeypatch):
    adaptive, fixed, out = tmp_path / "adaptive", tmp_path / "fixed", tmp_path / "lr"
    ref = {"reward": "reward=reference"}
    _fake_sweep(
        adaptive,
        ref,
        {
            ("PLS-R", 1): (lambda x: 5 * x / 1e6 - 50, (910.0, 970.0, 40.0)),
            ("PLS-R", 2): (lambda x: 5 * x / 1e6 + 50, (930.0, 980.0, 44.0)),
            ("PLS-RP", 1): (lambda x: 4 * x / 1e6, (800.0, 900.0, 30.0)),
            ("FA", 1): (lambda x: x / 1e6, None),
        },
    )
    slow = {"schedule": "schedule=fixed", "learning_rate": "learning_rate=3e-5"}
    _fake_sweep(
        fixed,
        {**ref, **slow},
        {
            ("PLS-R", 1): (lambda x: np.minimum(700.0, 4 * x / 1e6), (650.0, 700.0, 20.0)),
            ("PLS-R", 2): (lambda x: np.minimum(700.0, 4 * x / 1e6), None),
        },
    )
    monkeypatch.chdir(tmp_path)
    args = ["compare", "sweeps=[adaptive,fixed]", 'labels=[adaptive,"fixed 3e-5"]', "modes=[PLS-R,PLS-RP]", "out=lr"]
    assert sweep.main(args) == 0
    md = (out / "compare.md").read_text()
    assert "| adaptive | `../adaptive` | `reward=reference` |" in md
    assert "| fixed 3e-5 | `../fixed` | `reward=reference`, `schedule=fixed`, `learning_rate=3e-5` |" in md
    # crossings: the adaptive PLS-R mean is 5 per million steps (800 at 160 M); the fixed rate levels off at 700
    assert "| PLS-R | adaptive | 2 | 314.6 M | 160.0 M | ≈ 140 M | s1: 170.0 M, s2: 150.0 M |" in md, md
    assert re.search(
        r"^\| PLS-R \| fixed 3e-5 \| 2 \| 314\.6 M \| not reached \(max 700 at 175\.\d M\) \| ≈ 140 M \| "
        r"s1: not reached, s2: not reached \|$",
        md,
        re.M,
    ), md
    assert "| PLS-RP | adaptive | 1 | 314.6 M | 200.0 M | ≈ 210 M | s1: 200.0 M |" in md
    assert "| PLS-RP | fixed 3e-5 | – | not run | – | ≈ 210 M | – |" in md
    # Table VI: the evaluated seeds of each sweep, then the paper's row
    assert "| PLS-R | adaptive | 2 | 920 ± 10 | 975 ± 5 | 42 ± 2 | – | – | – |" in md
    assert "| PLS-R | fixed 3e-5 | 1 | 650 ± 0 | 700 ± 0 | 20 ± 0 | – | – | – |" in md
    assert "| PLS-R | paper | 5 | 922 ± 14 | 974 ± 13 | – | – | – | 104 ± 3 |" in md
    assert "| PLS-RP | fixed 3e-5 | – | not run | not run | not run | not run | not run | – |" in md
    assert "| FA |" not in md  # not asked for
    rows = _rows(out / "compare.csv")
    assert [(r["mode"], r["sweep"], r["seeds"]) for r in rows] == [
        ("PLS-R", "adaptive", "2"),
        ("PLS-R", "fixed 3e-5", "2"),
        ("PLS-RP", "adaptive", "1"),
    ]
    assert float(rows[0]["crossing_env_steps"]) == pytest.approx(160e6, rel=1e-6)
    assert rows[1]["crossing_env_steps"] == "" and float(rows[1]["max_mean_reward"]) == 700.0
    assert float(rows[1]["reward_mean"]) == 650.0 and float(rows[0]["tolerance_mean"]) == 42.0
    assert (out / "fig5_compare.png").read_bytes()[:4] == b"\x89PNG"
    # the refresh command in compare.md is the one that was run, quotes and all
    command = re.search(r"```\n(python -m balance\.sweep compare .*)\n```", md).group(1)
    import shlex

    words = shlex.split(command)
    assert words[:4] == ["python", "-m", "balance.sweep", "compare"]
    assert words[4:] == args[1:]
    assert json.loads((out / "compare.json").read_text())["sweeps"][1] == {
        "label": "fixed 3e-5",
        "folder": "../fixed",
        "settings": ["reward=reference", "schedule=fixed", "learning_rate=3e-5"],
    }
    # the sweeps themselves are only read
    assert not (adaptive / "fig5.png").exists() and not (fixed / "records").exists()


@pytest.mark.parametrize(
    "args, message",
    [
        (["sweeps=[a]", "out=o"], r"compare needs at least two sweep folders: sweeps=\[A,B,...\] \(got 1\)"),
        (["sweeps=[a,b]"], r"compare needs sweeps=\[A,B,...\] \(the sweeps' out= folders\) and out=DIR"),
        (["sweeps=[a,a]", "out=o"], r"sweeps= names a folder twice"),
        (["sweeps=[a,b]", "labels=[x]", "out=o"], r"labels= has 1 labels for 2 sweeps; give one per sweep"),
        (["sweeps=[a,b]", "labels=[x,x]", "out=o"], r"labels \['x', 'x'\] are not distinct"),
        (["sweeps=[a,b]", 'labels=[x,"it\'s"]', "out=o"], r"label \"it's\" is not allowed; a label is non-empty"),
        (["sweeps=[a,nope]", "out=o"], r"nope is not a sweep folder \(no sweep.json\); sweeps= takes the out= of"),
        (["sweeps=[a,b]", "out=a"], r"out=.*a is a sweep folder; give compare a folder of its own"),
        (["sweeps=[a,b]", "out=o", "num_envs=4"], r"compare takes only sweeps=, labels=, modes=, threshold=, out="),
        (["sweeps=[a,b]", "out=o", "modes=[FL]"], r"none of the sweeps has runs of FL"),
    ],
)
def test_compare_bad_input_is_one_error_line(args, message, tmp_path, monkeypatch, capsys):
    for name in ("a", "b"):
        _fake_sweep(tmp_path / name, {}, {("PLS-R", 1): (lambda x: x / 1e6, None)})
    monkeypatch.chdir(tmp_path)
    assert sweep.main(["compare", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and re.search(message, err[0]), err
    assert not (tmp_path / "o").exists()


def test_sweeps_and_labels_belong_to_compare(tmp_path, capsys):
    assert sweep.main(["sweeps=[a,b]", f"out={tmp_path / 'out'}"]) == 2
    assert "sweeps= and labels= are options of compare" in capsys.readouterr().err
