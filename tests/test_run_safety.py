"""No lost or mislabelled training result, on the CPU with tiny runs: buffer overflows stop a training or an
evaluation before anything is written, resumes, signals, checkpoint retention and load errors."""

import re
import shutil
from pathlib import Path

import pytest
from _tiny_run import TINY, tiny_run

from balance import player, training
from balance.runs import CHECKPOINT_RE


def _checkpoints(d: Path) -> list[str]:
    return sorted((f.name for f in d.iterdir() if CHECKPOINT_RE.match(f.name)), key=lambda n: int(n[6:-3]))


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, cpu):
    return tiny_run(tmp_path_factory.getbasetemp())


@pytest.fixture
def run_copy(run_dir, tmp_path):
    d = tmp_path / "run"
    shutil.copytree(run_dir, d)
    return d


# ---------------------------------------------------------------------------------------------------- overflow
def test_an_overflowing_training_writes_no_checkpoint(tmp_path, cpu):
    """njmax=4 overflows in the first rollout, long before the 250-step check: no checkpoint, one line."""
    d = tmp_path / "r"
    args = [a for a in TINY if not a.startswith("max_iterations")]
    with pytest.raises(training.UsageError) as e:
        training.main([*args, "max_iterations=3", "scene.njmax=4", f"run_dir={d}"])
    msg = str(e.value)
    assert "raise scene.njmax" in msg and "no checkpoint was written" in msg and "\n" not in msg
    assert _checkpoints(d) == []


def test_an_overflow_after_a_checkpoint_names_it_for_the_resume(run_copy):
    """Resumed with njmax=4 after model_1: the iteration in progress is not saved; the hint names model_1."""
    with pytest.raises(training.UsageError) as e:
        training.main([f"resume={run_copy}", "max_iterations=4", "scene.njmax=4"])
    msg = str(e.value)
    assert "latest checkpoint: model_1.pt" in msg and f"resume={run_copy} scene.njmax=<larger>" in msg
    assert _checkpoints(run_copy) == ["model_0.pt", "model_1.pt"]


@pytest.mark.parametrize("episodes", [["episodes=8", "tolerance_episodes=0"], ["episodes=0", "tolerance_episodes=2"]])
def test_an_overflowing_evaluation_writes_nothing(run_copy, capsys, episodes):
    rc = player.main([str(run_copy / "model_1.pt"), *episodes, "num_envs=2", "scene.njmax=4"])
    assert rc == 2
    err = _one_error(capsys)
    assert "raise scene.njmax" in err and "nothing was written" in err
    assert not (run_copy / "eval").exists() or not any((run_copy / "eval").iterdir())
    # with an explicit out_dir that did not exist: not left behind either
    out = run_copy / "mine"
    rc = player.main([str(run_copy / "model_1.pt"), *episodes, "num_envs=2", "scene.njmax=4", f"out_dir={out}"])
    assert rc == 2 and "raise scene.njmax" in _one_error(capsys) and not out.exists()


def test_a_capacity_below_the_solvers_minimum_is_refused(tmp_path, cpu):
    with pytest.raises(training.UsageError, match=r"scene.nconmax=1 is below .*use scene.nconmax>=8"):
        training.main([*TINY, "scene.nconmax=1", f"run_dir={tmp_path / 'r'}"])
    assert not (tmp_path / "r" / "config.yaml").exists()


# ---------------------------------------------------------------------------------------------------- load errors
def test_a_checkpoint_that_does_not_fit_names_the_tensor_and_both_shapes(run_copy, capsys):
    import torch
    import yaml

    hidden = yaml.safe_load((run_copy / "config.yaml").read_text())["hidden_dims"]
    with pytest.raises(training.UsageError) as e:  # train.py resume= with other network sizes
        training.main([f"resume={run_copy}", "max_iterations=3", "hidden_dims=[32,32]"])
    assert re.fullmatch(
        rf"checkpoint {re.escape(str(run_copy / 'model_1.pt'))} does not fit this config: "
        rf"actor\.mlp\.0\.weight: saved \[{hidden[0]}, \d+\], this config \[32, \d+\]",
        str(e.value),
    ), str(e.value)
    assert _checkpoints(run_copy) == ["model_0.pt", "model_1.pt"]
    # play.py (and the export sim2sim runs) of a checkpoint whose config does not fit its weights
    ckpt = torch.load(run_copy / "model_1.pt", weights_only=False)
    ckpt["infos"]["config"]["hidden_dims"] = [32, 32]
    torch.save(ckpt, run_copy / "model_5.pt")
    assert player.main([str(run_copy / "model_5.pt"), "episodes=0", "tolerance_episodes=0", "export=true"]) == 2
    err = _one_error(capsys)
    assert re.search(r"does not match its config: actor\.mlp\.0\.weight: saved \[\d+, \d+\], this config \[32, ", err)
    assert not (run_copy / "exported").exists()


def test_a_corrupt_newest_checkpoint_names_the_previous_good_one(run_copy):
    (run_copy / "model_2.pt").write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(training.UsageError) as e:
        training.main([f"resume={run_copy}", "max_iterations=4"])
    msg = str(e.value)
    assert "model_2.pt is corrupt" in msg and "\n" not in msg
    assert msg.endswith(
        f"the previous good checkpoint is model_1.pt; resume from it with: python train.py "
        f"resume={run_copy / 'model_1.pt'}"
    )
    (run_copy / "model_1.pt").write_bytes(b"")
    with pytest.raises(training.UsageError, match="the previous good checkpoint is model_0.pt"):
        training.main([f"resume={run_copy}", "max_iterations=4"])


# ---------------------------------------------------------------------------------------------------- exact continuation
TIMING = ("wall_time_s", "steps_per_s", "collect_time_s", "learn_time_s")


def _metrics(run: Path) -> list[dict]:
    import csv

    with open(run / "metrics.csv", newline="") as f:
        return [{k: v for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]


def _same_weights(a: Path, b: Path) -> bool:
    import torch

    x, y = torch.load(a, weights_only=False), torch.load(b, weights_only=False)
    keys = ("actor_state_dict", "critic_state_dict")
    opt = lambda c: [t for s in c["optimizer_state_dict"]["state"].values() for t in s.values()]  # noqa: E731
    return all(torch.equal(x[k][n], y[k][n]) for k in keys for n in x[k]) and all(
        torch.equal(p, q) for p, q in zip(opt(x), opt(y))
    )


EXACT = [a for a in TINY if not a.startswith(("max_iterations", "save_interval"))] + ["save_interval=1000"]


# ---------------------------------------------------------------------------------------------------- signals
def _train_until_signal(args, sig, cwd, after_lines=1):
    """``python train.py <args>``; ``sig`` once ``after_lines`` iteration lines are printed. Returns (rc, out, err)."""
    import os
    import signal
    import subprocess
    import sys
    import threading

    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONPATH=f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    p = subprocess.Popen(
        [sys.executable, str(root / "train.py"), *args],
        cwd=cwd,
        env=env,
        text=True,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    err = []
    reader = threading.Thread(target=lambda: err.append(p.stderr.read()))
    reader.start()
    out, seen = [], 0
    for line in p.stdout:
        out.append(line)
        if re.match(r"^(s\d+ )?it\s+\d+/", line):
            seen += 1
            if seen == after_lines:
                p.send_signal(getattr(signal, sig))
    rc = p.wait(timeout=600)
    reader.join()
    return rc, "".join(out), "".join(err)


@pytest.mark.parametrize("sig, code", [("SIGTERM", 143), ("SIGINT", 130)])
def test_a_signal_saves_the_iteration_in_progress_and_resume_goes_on_exactly(tmp_path, cpu, sig, code):
    """SIGTERM (a job scheduler's) or Ctrl-C: the run stops at the end of the iteration in progress with its
    checkpoint (save_interval is far away), says so in one line with the resume command, exits with the shell's
    code for the signal; resume continues from that checkpoint, and the result is the uninterrupted run's:
    metrics.csv (all but its timing columns), weights and optimizer state. The state_<it>.pt beside the checkpoint
    is what makes it so: resumed without it, the run goes on from reset worlds and differs."""
    run = tmp_path / "run"
    rc, out, err = _train_until_signal(EXACT + ["max_iterations=400", f"run_dir={run}"], sig, tmp_path)
    assert rc == code, (out[-2000:], err[-2000:])
    assert f"{sig}: stopping at the end of this iteration" in err and "Traceback" not in err
    m = re.search(
        rf"^stopped after iteration (\d+) \({sig}\); checkpoint .*model_(\d+)\.pt; continue with: "
        rf"python train\.py resume={re.escape(str(run))}$",
        out,
        re.M,
    )
    assert m and m[1] == m[2], out[-2000:]
    it = int(m[1])
    assert it < 399 and _checkpoints(run) == ["model_0.pt"] + [f"model_{it}.pt"] * (it > 0)  # rsl-rl saves 0
    assert sorted(f.name for f in run.glob("state_*.pt")) == [f"state_{it}.pt"]  # the newest checkpoint's only
    rows = (run / "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(it + 1))
    blind = tmp_path / "blind"
    shutil.copytree(run, blind)
    (blind / f"state_{it}.pt").unlink()
    end = it + 3
    training.main([f"resume={run}", f"max_iterations={end}"])
    rows = (run / "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(end))  # one unbroken line of training
    ref = training.main(EXACT + [f"max_iterations={end}", f"run_dir={tmp_path / 'ref'}"])
    assert _metrics(run) == _metrics(ref)
    assert _same_weights(run / f"model_{end - 1}.pt", ref / f"model_{end - 1}.pt")
    training.main([f"resume={blind}", f"max_iterations={end}"])
    assert _metrics(blind)[: it + 1] == _metrics(ref)[: it + 1] and _metrics(blind) != _metrics(ref)


def test_seed_batched_training_stops_every_seed_on_a_signal_and_resumes_exactly(tmp_path, cpu, capsys):
    """Every seed of a batch stops at the same iteration with its checkpoint; resume_batched (the sweep's resume)
    then gives each seed's uninterrupted metrics and weights, and tells on_resume that every seed went on exactly."""
    from balance import batched

    args = [a for a in EXACT if not a.startswith("seed=")] + ["seeds=[3,4]"]
    rc, out, err = _train_until_signal(
        args + ["max_iterations=400", f"run_dir={tmp_path / 'b'}"], "SIGTERM", tmp_path, after_lines=2
    )
    assert rc == 143, (out[-2000:], err[-2000:])
    stopped = re.findall(r"^stopped s(\d) after iteration (\d+) \(SIGTERM\); checkpoint", out, re.M)
    assert [s for s, _ in stopped] == ["3", "4"] and stopped[0][1] == stopped[1][1]
    it = int(stopped[0][1])
    for s in (3, 4):
        assert _checkpoints(tmp_path / "b" / f"s{s}")[-1] == f"model_{it}.pt"
    end = it + 3
    why = {}
    capsys.readouterr()
    batched.resume_batched(
        [tmp_path / "b" / "s3", tmp_path / "b" / "s4"], [f"max_iterations={end}"], on_resume=why.update
    )
    assert why == {3: None, 4: None}
    assert re.search(rf"\(resumed from model_{it}\.pt\); set up in \d+ s$", capsys.readouterr().out, re.M)
    batched.main(args + [f"max_iterations={end}", f"run_dir={tmp_path / 'ref'}"])
    for s in ("s3", "s4"):
        assert _metrics(tmp_path / "b" / s) == _metrics(tmp_path / "ref" / s), s
        last = f"model_{end - 1}.pt"
        assert _same_weights(tmp_path / "b" / s / last, tmp_path / "ref" / s / last), s


def test_keep_checkpoints_keeps_the_newest(tmp_path, cpu):
    run = tmp_path / "run"
    args = [a for a in TINY if not a.startswith(("max_iterations", "save_interval"))]
    training.main(args + ["max_iterations=4", "save_interval=1", "keep_checkpoints=2", f"run_dir={run}"])
    assert _checkpoints(run) == ["model_2.pt", "model_3.pt"]


def test_resume_removes_what_an_interrupted_checkpoint_write_left(run_copy):
    stale = [run_copy / ".model_7.pt.tmp12345", run_copy / ".model_best.pt.tmp12", run_copy / ".best.json.tmp12"]
    for f in stale:
        f.write_bytes(b"")  # a kill during atomic_write leaves this 0-byte file
    training.main([f"resume={run_copy}", "max_iterations=3"])
    assert not any(f.exists() for f in stale) and "model_2.pt" in _checkpoints(run_copy)


def test_a_resume_that_cannot_be_exact_says_why(run_copy, capsys):
    (run_copy / "state_1.pt").unlink()
    training.main([f"resume={run_copy}", "max_iterations=3"])
    assert (
        "(not an exact continuation: state_1.pt is not there; the worlds start from a reset)" in capsys.readouterr().out
    )
    (run_copy / "state_2.pt").write_bytes(b"garbage")
    training.main([f"resume={run_copy}", "max_iterations=4"])
    assert "not an exact continuation: state_2.pt is unreadable" in capsys.readouterr().out
