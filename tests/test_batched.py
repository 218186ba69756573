"""Seed-batched training (balance/batched.py) on the CPU: seed s trained inside a batch of K seeds on one env of
K x n worlds gives bit-for-bit the checkpoints and metrics of seed s trained alone on n worlds."""

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from _tiny_run import TINY, tiny_run

from balance import batched, logger, training
from balance.env import EnvConfig

ROOT = Path(__file__).resolve().parents[1]
SEEDS = [5, 3]  # seed 3 (block 1, worlds 4..7) is _tiny_run's seed, trained alone once per session
TIMING = {"wall_time_s", "steps_per_s", "collect_time_s", "learn_time_s"}  # wall-clock columns


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _ckpt(path):
    return torch.load(path, weights_only=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, cpu):
    base = tmp_path_factory.getbasetemp()
    no_seed = [a for a in TINY if not a.startswith("seed=")]
    alone = {3: tiny_run(base), 5: training.main(no_seed + ["seed=5", f"run_dir={base / 'alone_s5'}"])}
    dirs = batched.main(no_seed + [f"seeds=[{SEEDS[0]},{SEEDS[1]}]", f"run_dir={base / 'batch'}"])
    return alone, dict(zip(SEEDS, dirs)), base / "batch"


def _assert_same_state(a: dict, b: dict, what: str):
    assert a.keys() == b.keys(), what
    for k in a:
        assert torch.equal(a[k], b[k]), f"{what}: {k} differs by {(a[k].double() - b[k].double()).abs().max()}"


@pytest.mark.parametrize("seed", SEEDS)
def test_a_seed_in_a_batch_equals_the_seed_alone(runs, seed):
    alone, batch, _ = runs
    a, b = alone[seed], batch[seed]
    for it in (0, 1):
        ca, cb = _ckpt(a / f"model_{it}.pt"), _ckpt(b / f"model_{it}.pt")
        _assert_same_state(ca["actor_state_dict"], cb["actor_state_dict"], f"s{seed} it {it} actor")
        _assert_same_state(ca["critic_state_dict"], cb["critic_state_dict"], f"s{seed} it {it} critic")
        oa, ob = ca["optimizer_state_dict"], cb["optimizer_state_dict"]
        assert oa["param_groups"] == ob["param_groups"]  # the adaptive learning rate included
        for p in oa["state"]:
            _assert_same_state(oa["state"][p], ob["state"][p], f"s{seed} it {it} Adam state {p}")
        assert ca["iter"] == cb["iter"] == it
        ia, ib = ca["infos"], cb["infos"]
        assert ia["env_cfg"] == ib["env_cfg"]  # the standalone env's config: seed s, n worlds, seeds None
        assert ib["env_cfg"]["seed"] == seed and ib["env_cfg"]["num_envs"] == 4 and ib["env_cfg"]["seeds"] is None
        assert ia["env_steps"] == ib["env_steps"] == (it + 1) * 4 * 8
        assert {k: v for k, v in ia["config"].items() if k != "run_dir"} == {
            k: v for k, v in ib["config"].items() if k != "run_dir"
        }
    ra, rb = _rows(a / "metrics.csv"), _rows(b / "metrics.csv")
    assert len(ra) == len(rb) == 2
    for x, y in zip(ra, rb):  # every metric but wall-clock times, to the printed digit
        assert {k: v for k, v in x.items() if k not in TIMING} == {k: v for k, v in y.items() if k not in TIMING}


def test_the_seeds_of_a_batch_differ(runs):
    _, batch, _ = runs
    a, b = (_ckpt(batch[s] / "model_1.pt")["actor_state_dict"] for s in SEEDS)
    weights = [k for k in a if k.endswith("weight")]
    assert weights and all(not torch.equal(a[k], b[k]) for k in weights)
    ra, rb = (_rows(batch[s] / "metrics.csv") for s in SEEDS)
    assert [r["loss_value"] for r in ra] != [r["loss_value"] for r in rb]


def test_each_seed_has_its_own_run_dir(runs):
    _, batch, root = runs
    for s in SEEDS:
        d = batch[s]
        assert d == (root / f"s{s}").resolve()
        files = {f.name for f in d.iterdir()}
        assert {"config.yaml", "metrics.csv", "model_0.pt", "model_1.pt"} <= files
        assert any(f.startswith("events.out.tfevents.") for f in files)
        assert not any(f.startswith(".") and "tmp" in f for f in files)
        cfg = yaml.safe_load((d / "config.yaml").read_text())
        assert cfg["seed"] == s and cfg["seeds"] is None and cfg["num_envs"] == 4 and cfg["run_dir"] == str(d)
        assert [int(r["iteration"]) for r in _rows(d / "metrics.csv")] == [0, 1]
        assert list(_rows(d / "metrics.csv")[0]) == logger.METRIC_COLUMNS


def test_bad_seeds_are_one_clear_error(tmp_path):
    for seeds, message in (
        ("[1,1]", "must differ"),
        ("7", "non-empty list of integers"),
        ("[]", "non-empty list of integers"),
    ):
        with pytest.raises(training.UsageError, match=message):
            training.main([f"seeds={seeds}", f"run_dir={tmp_path}"])
    with pytest.raises(training.UsageError, match="cannot be resumed as a batch"):
        training.main(["seeds=[1,2]", f"resume={tmp_path}"])
    with pytest.raises(training.UsageError, match="env.seeds is set only by seed-batched training"):
        training.main(["env.seeds=[1,2]", f"run_dir={tmp_path}"])
    with pytest.raises(ValueError, match="length divides num_envs"):
        EnvConfig(num_envs=5, seeds=[1, 2])
    assert EnvConfig(num_envs=4, seeds=(1, 2)).seeds == [1, 2]


def test_train_script_takes_a_seed_list(tmp_path, cpu):
    env = dict(os.environ, WARP_CACHE_PATH=os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warpcache")))
    r = subprocess.run(
        [
            sys.executable,
            str(ROOT / "train.py"),
            "mode=PLS-R",
            "num_envs=2",
            "num_steps_per_env=4",
            "max_iterations=1",
            "seeds=[1,2]",
            f"run_dir={tmp_path / 'b'}",
        ],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert re.search(r"^batch of 2 seeds \[1, 2\]: .* 4 envs on \w+ \(2 per seed\).*; set up in \d+ s$", r.stdout, re.M)
    assert re.search(r"^s1 it +0/0 ", r.stdout, re.M) and re.search(r"^s2 it +0/0 ", r.stdout, re.M)
    for s in (1, 2):
        assert (tmp_path / "b" / f"s{s}" / "model_0.pt").is_file()


def test_a_batch_stops_together_at_its_time_budget(tmp_path, cpu, capsys):
    """stop_after_s: every seed stops after the same iteration with a checkpoint; resuming the seeds together
    (with no budget: it belonged to that command) continues them."""
    base = [a for a in TINY if not a.startswith(("seed=", "save_interval="))]
    dirs = batched.main(
        base + ["seeds=[1,2]", "max_iterations=5", "save_interval=50", "stop_after_s=0.001", f"run_dir={tmp_path}"]
    )
    out = capsys.readouterr().out
    for s, d in zip((1, 2), dirs):
        assert f"stopped s{s} after iteration 0 (time budget)" in out
        assert [int(r["iteration"]) for r in _rows(d / "metrics.csv")] == [0]
        assert (d / "model_0.pt").is_file() and not (d / "model_1.pt").exists()
    batched.resume_batched(dirs, ["max_iterations=2"])
    assert "stopped" not in capsys.readouterr().out
    for d in dirs:
        assert [int(r["iteration"]) for r in _rows(d / "metrics.csv")] == [0, 1]
        assert _ckpt(d / "model_1.pt")["iter"] == 1
