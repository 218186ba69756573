"""train.py and balance.training on the CPU: the PPO settings of Table II, a tiny run with checkpoints,
metrics.csv and TensorBoard events, resume, atomic saves and clear errors (the config tree: tests/test_config.py)."""

import csv
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from _tiny_run import tiny_run
from omegaconf import OmegaConf

from balance import logger, runs, training
from balance.env import EnvConfig

ROOT = Path(__file__).resolve().parents[1]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _script(script, *args, cwd):
    env = dict(os.environ, WARP_CACHE_PATH=os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warpcache")))
    return subprocess.run(
        [sys.executable, str(ROOT / script), *args], cwd=cwd, env=env, capture_output=True, text=True, timeout=300
    )


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory, cpu):
    return tiny_run(tmp_path_factory.getbasetemp())


# ---------------------------------------------------------------------------------------------------- config
def test_ppo_settings_follow_table_ii():
    cfg = training.compose(["mode=PLS-R"])
    rc = training.rslrl_config(cfg, 4096)
    alg = rc["algorithm"]
    assert rc["num_steps_per_env"] == 32 and rc["check_for_nan"] is False
    assert alg["learning_rate"] == 3e-5 and alg["clip_param"] == 0.2 and alg["entropy_coef"] == 0.0
    assert alg["gamma"] == 0.99 and alg["lam"] == 0.95 and alg["num_learning_epochs"] == 4
    assert alg["desired_kl"] == 0.008 and alg["schedule"] == "adaptive"
    assert alg["num_mini_batches"] == 4  # 4096 * 32 / 32768
    assert training.num_mini_batches(cfg, 8) == 1 and training.num_mini_batches(cfg, 16384) == 16
    for m in ("actor", "critic"):
        assert rc[m]["hidden_dims"] == [256, 128, 64] and rc[m]["activation"] == "elu"
        assert rc[m]["obs_normalization"] is True
    assert cfg.max_iterations == 2250
    assert training.rslrl_config(training.compose(["schedule=fixed"]), 4096)["algorithm"]["schedule"] == "fixed"
    over = training.compose(["reward=reference", "board_attach=none", "num_envs=8", "seed=7", "scene.substeps=2"])
    kw = training.env_overrides(over)
    assert kw["reward"] == "reference" and kw["scene"]["board_attach"] == "none" and kw["seed"] == 7
    assert kw["scene"]["substeps"] == 2
    EnvConfig.from_dict({"mode": "PLS-R", "num_envs": 8, **kw})  # every key is an EnvConfig field
    assert kw["scene"]["roller_shape"] == "capsule"  # the default
    old = OmegaConf.to_container(over)  # a config saved before scene.roller_shape existed: the cylinder
    del old["scene"]["roller_shape"]
    assert training.env_overrides(OmegaConf.create(old))["scene"]["roller_shape"] == "cylinder"
    assert training.rslrl_config(over, 8)["algorithm"]["class_name"] == "balance.fast_ppo:GraphPPO"  # the default
    del old["ppo_update"]  # ... and before ppo_update existed: rsl-rl's own update
    assert training.rslrl_config(OmegaConf.create(old), 8)["algorithm"]["class_name"] == "PPO"


def test_min_std_is_a_floor_under_every_actions_std():
    """min_std=s (not in the paper) gives the actor rsl-rl's std_range (s, 1e6): an action whose std parameter has
    fallen below s acts with std s, the others with their own; the default (0) leaves rsl-rl's 1e-6 floor."""
    from rsl_rl.models import MLPModel
    from tensordict import TensorDict

    def actor(overrides):
        rc = training.rslrl_config(training.compose(["mode=PLS-R", *overrides]), 8)
        obs = TensorDict({"policy": torch.randn(5, 7), "critic": torch.randn(5, 9)}, batch_size=[5])
        kw = {k: v for k, v in rc["actor"].items() if k != "class_name"}
        return MLPModel(obs, rc["obs_groups"], "actor", 4, **kw), obs

    model, obs = actor(["min_std=0.05"])
    with torch.no_grad():
        model.distribution.std_param.copy_(torch.tensor([1e-3, 0.04, 0.05, 0.3]))
        model(obs, stochastic_output=True)
    assert torch.equal(model.distribution.std, torch.tensor([0.05, 0.05, 0.05, 0.3]).expand(5, 4))
    model, obs = actor([])
    assert "std_range" not in training.rslrl_config(training.compose(["mode=PLS-R"]), 8)["actor"]["distribution_cfg"]
    with torch.no_grad():
        model.distribution.std_param.copy_(torch.tensor([1e-3, 0.04, 0.05, 0.3]))
        model(obs, stochastic_output=True)
    assert torch.allclose(model.distribution.std, torch.tensor([1e-3, 0.04, 0.05, 0.3]).expand(5, 4))


def test_torch_compile_mode_reaches_rsl_rl():
    assert training.rslrl_config(training.compose([]), 8)["torch_compile_mode"] is None
    cfg = training.compose(["torch_compile_mode=default"])
    assert training.rslrl_config(cfg, 8)["torch_compile_mode"] == "default"
    with pytest.raises(training.UsageError, match="torch_compile_mode='reduce-overhead' is not allowed"):
        training.compose(["torch_compile_mode=reduce-overhead"])


def test_default_run_dir_and_device():
    cfg = training.compose(["mode=PL", "seed=5"])
    d = runs.default_run_dir(cfg)
    assert d.parent == ROOT / "runs" / "PL" and re.fullmatch(r"\d{8}-\d{6}_s5", d.name)
    if not torch.cuda.is_available():
        assert training.resolve_device(None) == "cpu"
        with pytest.raises(training.UsageError, match="not available"):
            training.resolve_device("cuda:0")


def test_atomic_write_keeps_the_old_file_when_a_save_dies(tmp_path):
    p = tmp_path / "model_0.pt"
    runs.atomic_write(p, lambda tmp: torch.save({"a": 1}, tmp))

    def dying(tmp):
        with open(tmp, "wb") as f:
            f.write(b"half a checkpoint")
        raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        runs.atomic_write(p, dying)
    assert torch.load(p) == {"a": 1}
    assert [f.name for f in tmp_path.iterdir()] == ["model_0.pt"]


def test_resume_from_an_earlier_checkpoint_drops_the_later_rows(tmp_path):
    p = tmp_path / "metrics.csv"
    p.write_text("iteration,env_steps\n0,32\n1,64\n2,96\n3,128\n")
    runs.truncate_metrics(p, 2)
    assert p.read_text().split() == ["iteration,env_steps", "0,32", "1,64"]
    assert runs.find_checkpoint(tmp_path / "metrics.csv") == tmp_path / "metrics.csv"
    for it in (2, 10, 9):
        (tmp_path / f"model_{it}.pt").write_bytes(b"")
    assert runs.find_checkpoint(tmp_path).name == "model_10.pt"  # by number, not by name


# ---------------------------------------------------------------------------------------------------- a tiny run
def test_train_writes_config_checkpoints_metrics_and_events(run_dir):
    files = {f.name for f in run_dir.iterdir()}
    assert {"config.yaml", "metrics.csv", "model_0.pt", "model_1.pt"} <= files
    assert any(f.startswith("events.out.tfevents.") for f in files)
    assert not any(f.startswith(".") and "tmp" in f for f in files)  # no stray temp files
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text())
    assert cfg["mode"] == "PLS-RP" and cfg["num_envs"] == 4 and cfg["device"] in ("cpu", "cuda:0")
    assert cfg["num_mini_batches"] == 1 and cfg["run_dir"] == str(run_dir.resolve()) and cfg["seed"] == 3
    ckpt = torch.load(run_dir / "model_1.pt", weights_only=False)
    assert ckpt["iter"] == 1 and ckpt["infos"]["config"] == cfg
    assert ckpt["infos"]["env_cfg"]["mode"] == "PLS-RP" and ckpt["infos"]["env_steps"] == 2 * 4 * 8
    rows = _rows(run_dir / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert list(rows[0]) == logger.METRIC_COLUMNS
    assert [int(r["env_steps"]) for r in rows] == [32, 64]
    for r in rows:
        assert float(r["steps_per_s"]) > 0 and float(r["wall_time_s"]) > 0
        assert int(r["episodes"]) == int(r["failures"]) + int(r["time_outs"])
        assert math.isfinite(float(r["reward_board_level"]))
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    ea = EventAccumulator(str(run_dir))
    ea.Reload()
    tags = set(ea.Tags()["scalars"])
    assert {"Loss/value", "Perf/total_fps", "Episode_Reward/total", "Episode_Termination/board_ground"} <= tags


def test_stop_after_s_checkpoints_and_stops(run_dir, tmp_path, capsys):
    import shutil

    d = tmp_path / "stopped"
    shutil.copytree(run_dir, d)
    out = training.main([f"resume={d}", "max_iterations=10", "save_interval=50", "stop_after_s=0.001"])
    assert out == d
    assert "stopped after iteration 2 (stop_after_s=0.001)" in capsys.readouterr().out
    ckpt = torch.load(d / "model_2.pt", weights_only=False)  # saved though 2 is no multiple of save_interval
    assert ckpt["iter"] == 2 and ckpt["infos"]["env_steps"] == 3 * 4 * 8
    assert [int(r["iteration"]) for r in _rows(d / "metrics.csv")] == [0, 1, 2]
    assert not (d / "model_3.pt").exists()
    assert yaml.safe_load((d / "config.yaml").read_text())["stop_after_s"] == 0.001
    with pytest.raises(training.UsageError, match=r"stop_after_s='soon' is not allowed"):
        training.main([f"resume={d}", "stop_after_s=soon"])
    # the budget was that command's: a plain resume runs to max_iterations
    training.main([f"resume={d}", "max_iterations=4"])
    assert "stopped after" not in capsys.readouterr().out
    assert [int(r["iteration"]) for r in _rows(d / "metrics.csv")] == [0, 1, 2, 3]


def test_resume_continues_the_run(run_dir, tmp_path):
    import shutil

    d = tmp_path / "resumed"
    shutil.copytree(run_dir, d)
    before = torch.load(d / "model_1.pt", weights_only=False)
    out = training.main([f"resume={d}", "max_iterations=4"])
    assert out == d
    rows = _rows(d / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3]  # appended, not restarted
    assert [int(r["env_steps"]) for r in rows] == [32, 64, 96, 128]
    assert float(rows[2]["wall_time_s"]) >= float(rows[1]["wall_time_s"])
    after = torch.load(d / "model_3.pt", weights_only=False)
    assert after["iter"] == 3 and after["infos"]["config"]["max_iterations"] == 4
    assert after["infos"]["config"]["resume"] == str(d / "model_1.pt")
    # the normalizer kept its statistics (its count grew from the resumed value)
    key = "obs_normalizer.count"
    assert int(after["actor_state_dict"][key]) > int(before["actor_state_dict"][key]) > 0
    saved = yaml.safe_load((d / "config.yaml").read_text())
    assert saved["max_iterations"] == 4 and saved["run_dir"] == str(d.resolve()) and saved["num_envs"] == 4
    # a resume that has nothing left to do is a no-op
    training.main([f"resume={d / 'model_3.pt'}", "max_iterations=4"])
    assert len(_rows(d / "metrics.csv")) == 4


def test_resume_from_an_earlier_checkpoint_starts_a_new_run(run_dir, tmp_path, capsys):
    """resume=<model_0.pt> of a 2-iteration run: a new run <run>-from0 whose metrics.csv is the parent's row 0 and
    its own iteration 1, its config naming the parent checkpoint; every byte of the parent is kept."""
    import hashlib
    import shutil

    d = tmp_path / "earlier"
    shutil.copytree(run_dir, d)
    before = {f.name: f.read_bytes() for f in d.iterdir() if f.is_file()}
    out = training.main([f"resume={d / 'model_0.pt'}", "max_iterations=3"])
    assert out == tmp_path / "earlier-from0"
    assert "a new run from model_0.pt of" in capsys.readouterr().out
    assert {f.name: f.read_bytes() for f in d.iterdir() if f.is_file()} == before
    rows = _rows(out / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]  # one unbroken line: 0 from the parent, then its own
    assert rows[0] == _rows(d / "metrics.csv")[0] and [int(r["env_steps"]) for r in rows] == [32, 64, 96]
    assert sorted(f.name for f in out.glob("model_*.pt")) == ["model_1.pt", "model_2.pt"]
    cfg = yaml.safe_load((out / "config.yaml").read_text())
    assert cfg["parent"] == "../earlier/model_0.pt" and cfg["run_dir"] == str(out.resolve())
    assert cfg["parent_sha256"] == hashlib.sha256((d / "model_0.pt").read_bytes()).hexdigest()
    # again from the same checkpoint: a second branch beside the first
    assert training.main([f"resume={d / 'model_0.pt'}", "max_iterations=2"]) == tmp_path / "earlier-from0-2"
    # the branch's latest checkpoint continues the branch
    assert training.main([f"resume={out}", "max_iterations=4"]) == out
    assert [int(r["iteration"]) for r in _rows(out / "metrics.csv")] == [0, 1, 2, 3]
    assert {f.name: f.read_bytes() for f in d.iterdir() if f.is_file()} == before


def test_save_best_after_keeps_the_checkpoint_of_the_highest_mean_reward(tmp_path):
    """save_best_after=1: model_best.pt is the checkpoint of the iteration (1 or later) whose mean training reward
    is the first maximum of metrics.csv's, best.json names it; a resume in the same directory goes on comparing
    with it; resume=model_best.pt starts a new run from it; a resume that restarts every world waits
    save_best_after iterations again; save_best_after=null keeps none."""
    from _tiny_run import TINY

    d = tmp_path / "best"
    training.main([*TINY, "max_iterations=5", "save_best_after=1", f"run_dir={d}"])
    rows = _rows(d / "metrics.csv")
    rewards = {int(r["iteration"]): float(r["mean_reward"]) for r in rows}
    eligible = {it: r for it, r in rewards.items() if it >= 1 and math.isfinite(r)}
    assert eligible, "the tiny run finished no episode"
    top = max(eligible.values())
    it = min(i for i, r in eligible.items() if r == top)  # a tie keeps the earlier one
    best = json.loads((d / "best.json").read_text())
    assert best["iteration"] == it and best["mean_reward"] == pytest.approx(top, rel=1e-5)
    assert best["env_steps"] == int(rows[it]["env_steps"]) and best["checkpoint"] == "model_best.pt"
    saved = torch.load(d / "model_best.pt", weights_only=False)
    same = torch.load(d / f"model_{it}.pt", weights_only=False)  # save_interval=1: every iteration's checkpoint
    assert saved["iter"] == it and saved["infos"]["config"]["save_best_after"] == 1
    for k, v in same["actor_state_dict"].items():
        assert torch.equal(saved["actor_state_dict"][k], v), k
    assert runs.latest_checkpoint(d).name == "model_4.pt"  # the best is not the run's latest
    # a resume goes on from best.json: a lower reward later does not replace it
    (d / "best.json").write_text(json.dumps({**best, "mean_reward": 1e9}))
    mtime = (d / "model_best.pt").stat().st_mtime_ns
    training.main([f"resume={d}", "max_iterations=6"])
    assert (d / "model_best.pt").stat().st_mtime_ns == mtime
    assert json.loads((d / "best.json").read_text())["mean_reward"] == 1e9
    # resume=model_best.pt: a new run from it, the parent untouched
    out = training.main([f"resume={d / 'model_best.pt'}", f"max_iterations={it + 2}"])
    assert out == tmp_path / f"best-from{it}"
    assert [int(r["iteration"]) for r in _rows(out / "metrics.csv")] == list(range(it + 2))
    # a resume without the worlds' state restarts every world: the rule waits save_best_after iterations again
    w = tmp_path / "reset"
    training.main([*TINY, "max_iterations=2", "save_best_after=1", f"run_dir={w}"])
    assert json.loads((w / "best.json").read_text())["iteration"] == 1
    (w / "best.json").write_text(json.dumps({**json.loads((w / "best.json").read_text()), "mean_reward": -1e9}))
    (w / "state_1.pt").unlink()  # as a checkpoint from git or another machine
    training.main([f"resume={w}", "max_iterations=3"])
    assert json.loads((w / "best.json").read_text())["iteration"] == 1  # iteration 2 is the restart's first
    assert torch.load(w / "state_2.pt", weights_only=False)["worlds_reset_at"] == 2  # an exact resume keeps it
    training.main([f"resume={w}", "max_iterations=4"])
    assert json.loads((w / "best.json").read_text())["iteration"] == 3  # save_best_after=1 iteration after it
    # null: no best checkpoint
    n = tmp_path / "none"
    training.main([*TINY, "save_best_after=null", f"run_dir={n}"])
    assert not (n / "model_best.pt").exists() and not (n / "best.json").exists()


# ---------------------------------------------------------------------------------------------------- subprocesses
def test_train_script_runs_without_writing_into_the_cwd(tmp_path, cpu):
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    run = tmp_path / "sub_run"
    r = _script(
        "train.py",
        "task=balance",
        "mode=PLS-R",
        "num_envs=2",
        "num_steps_per_env=4",
        "max_iterations=1",
        "board_attach=none",
        f"run_dir={run}",
        cwd=cwd,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert "steps/s" in r.stdout and "ETA" in r.stdout
    assert re.search(r"^it +0/0 ", r.stdout, re.M)
    assert list(cwd.iterdir()) == []  # no outputs/, .hydra/ or log file
    assert (run / "model_0.pt").is_file()
    assert yaml.safe_load((run / "config.yaml").read_text())["board_attach"] == "none"


def test_train_script_help_lists_the_groups_and_every_setting(tmp_path):
    """``train.py --help`` (and ``-h``) is ours: the config groups with their options and defaults, every setting
    with its default and one-line description, then what train=distill sets otherwise; ``--cfg job`` stays
    Hydra's."""
    import dataclasses

    from balance import config as C

    r = _script("train.py", "--help", cwd=tmp_path)
    assert r.returncode == 0 and "Traceback" not in r.stderr, r.stderr[-2000:]
    out = r.stdout
    assert "Hydra" not in out.split("\n", 3)[3] and "== Flags ==" not in out
    assert re.search(r"^  task=balance +default balance: the task", out, re.M)
    assert re.search(r"^  mode=FA\|FL\|PA\|PL\|PLS-R\|PLS-RP +default PLS-R: control mode", out, re.M)
    assert re.search(r"^  train=distill\|ppo +default ppo: the training algorithm", out, re.M)
    settings, distill = out.split("settings (key=default):\n")[1].split("train=distill: ")
    keys = [ln.split()[0].split("=")[0] for ln in settings.splitlines() if re.match(r"  \S", ln)]

    def flat(obj, prefix=""):  # every setting's dotted key, nested groups (env.sensor_noise_std.*) spelled out
        out = []
        for f in dataclasses.fields(obj):
            v = getattr(obj, f.name)
            out += flat(v, f"{prefix}{f.name}.") if dataclasses.is_dataclass(v) else [prefix + f.name]
        return out

    assert keys == flat(C.TrainConfig())
    assert "env.sensor_noise_std.roller_offset" in keys
    assert re.search(r"^  scene\.roller_inertia_scale=12\.0 +x the true solid-cylinder inertia", settings, re.M)
    assert re.search(r"^  num_envs=4096 +parallel worlds$", settings, re.M)
    assert re.search(r"^  max_iterations=300 +300 x 32", distill, re.M)
    assert re.search(r"^  teacher=null +required: a checkpoint", distill, re.M) and "  seed=" not in distill
    assert _script("train.py", "-h", cwd=tmp_path).stdout == out
    job = _script("train.py", "--cfg", "job", "mode=FA", "num_envs=8", cwd=tmp_path)
    assert job.returncode == 0, job.stderr[-2000:]
    composed = yaml.safe_load(job.stdout)
    assert composed["mode"] == "FA" and composed["num_envs"] == 8 and composed["ppo_update"] == "graph"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args, message",
    [
        (["mode=XX"], r"mode/XX.*FA, FL, PA, PL, PLS-R, PLS-RP"),
        (["foo=1"], r"foo"),
        (["resume=/nonexistent/model_9.pt"], r"does not exist"),
        (["reward=bad", "num_envs=1"], r"reward='bad' is not allowed"),
        (["num_env=8"], r"^error: unknown key 'num_env'; did you mean num_envs\?$"),
        (["+num_env=8"], r"^error: unknown key 'num_env'; did you mean num_envs\?$"),
        (["env.sensor_nois=true"], r"^error: unknown key 'env.sensor_nois'; did you mean env.sensor_noise\?$"),
    ],
)
def test_train_script_bad_input(args, message, tmp_path):
    r = _script("train.py", *args, cwd=tmp_path)
    assert r.returncode == 2
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and re.search(message, errors[0]), r.stderr
    assert "Traceback" not in r.stderr


def test_buffer_overflow_stops_training_with_one_clear_line(tmp_path):
    import subprocess
    import sys

    r = subprocess.run(
        [
            sys.executable,
            "train.py",
            "num_envs=2",
            "max_iterations=2",
            "num_steps_per_env=8",
            "device=cpu",
            "scene.njmax=4",
            "env.capacity_check_every=4",
            f"run_dir={tmp_path / 'r'}",
        ],
        capture_output=True,
        text=True,
        cwd=ROOT,
        timeout=600,
    )
    assert r.returncode == 2, r.stderr[-2000:]
    err = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(err) == 1 and "raise scene.njmax" in err[0] and "no checkpoint was written" in err[0]
    assert "Traceback" not in r.stderr
    assert not list((tmp_path / "r").glob("model_*.pt"))  # the first rollout overflowed: nothing was trained on it


def _run_logger(folder, cfg: dict, n: int):
    """A single-process CPU :class:`~balance.logger.RunLogger` of ``n`` worlds writing into ``folder``."""
    from balance.logger import RunLogger

    return RunLogger(
        log_dir=str(folder),
        cfg=cfg,
        env_cfg={},
        num_envs=n,
        is_distributed=False,
        gpu_world_size=1,
        gpu_global_rank=0,
        device="cpu",
        csv_path=Path(folder) / "m.csv",
        console="line",
    )


def test_sync_free_logger_keeps_the_last_episodes(tmp_path):
    """The device ring behind mean reward / episode length holds what rsl-rl's deque of the last 100 episodes
    holds (same multiset), and the per-env sums restart at each episode end; random rewards and dones."""
    from collections import deque

    import numpy as np

    from balance.logger import RunLogger

    n, steps = 16, 400
    cfg = {"algorithm": {}, "num_steps_per_env": 8}
    lg = _run_logger(tmp_path, cfg, n)
    lg.writer = object()  # as after init_logging_writer
    gen = torch.Generator().manual_seed(3)
    ref_r, ref_l = deque(maxlen=RunLogger.RING), deque(maxlen=RunLogger.RING)
    cur_r, cur_l = torch.zeros(n), torch.zeros(n)
    total = 0
    for _ in range(steps):
        rew = torch.randn(n, generator=gen)
        dones = (torch.rand(n, generator=gen) < 0.1).long()
        lg.process_env_step(rew, dones, {"time_outs": torch.zeros(n, dtype=torch.bool), "log": {}})
        cur_r += rew
        cur_l += 1
        for i in torch.nonzero(dones).flatten().tolist():
            ref_r.append(float(cur_r[i]))
            ref_l.append(float(cur_l[i]))
        total += int(dones.sum())
        cur_r[dones > 0] = 0
        cur_l[dones > 0] = 0
    count = int(lg._ring_count)
    assert count == RunLogger.RING == len(ref_r)
    got_r, got_l = lg._ring[0, :count].numpy(), lg._ring[1, :count].numpy()
    np.testing.assert_allclose(np.sort(got_r), np.sort(np.asarray(ref_r)), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(np.sort(got_l), np.sort(np.asarray(ref_l)))
    np.testing.assert_allclose(lg.cur_reward_sum.numpy(), cur_r.numpy(), rtol=1e-5, atol=1e-4)
    assert int(lg._dones) == total


def test_sync_free_logger_sums_the_env_log_on_the_device(tmp_path):
    """The per-iteration reward-term means and termination counts in metrics.csv (and the TensorBoard scalars
    rsl-rl writes) are the same whether the env's PackedLog entries are summed on the device (sync-free path) or
    kept as rsl-rl's list of dicts (stock path), over random logs of two iterations."""
    import numpy as np
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    from balance.env import _LOG_NAMES, PackedLog

    n = 8
    cfg = {"algorithm": {}, "num_steps_per_env": 8, "logger": "tensorboard"}
    gen = torch.Generator().manual_seed(4)
    logs = [
        PackedLog(
            _LOG_NAMES,
            torch.cat([torch.randn(6, generator=gen) * 10, torch.randint(0, 5, (7,), generator=gen).float()]),
        )
        for _ in range(16)
    ]
    rows, scalars = {}, {}
    for free in (True, False):
        d = tmp_path / str(free)
        lg = _run_logger(d, cfg, n)
        lg.init_logging_writer()
        lg.sync_free = free
        for it in range(2):
            for k in range(8):
                log = logs[8 * it + k]
                lg.process_env_step(
                    torch.zeros(n),
                    torch.zeros(n, dtype=torch.long),
                    {"time_outs": torch.zeros(n, dtype=torch.bool), "log": PackedLog(log.names, log.vector.clone())},
                )
            lg.log(it, 0, 2, 1.0, 1.0, {"value": 1.0, "surrogate": 0.0, "entropy": 0.0}, 1e-3, torch.ones(2), None)
        lg.writer.flush()
        with open(d / "m.csv") as f:
            rows[free] = list(csv.DictReader(f))
        ea = EventAccumulator(str(d))
        ea.Reload()
        scalars[free] = {t: [e.value for e in ea.Scalars(t)] for t in ea.Tags()["scalars"] if t.startswith("Episode")}
    vec = torch.stack([log.vector for log in logs]).double()
    for it in range(2):
        a, b = rows[True][it], rows[False][it]
        part = vec[8 * it : 8 * it + 8]
        for k, name in enumerate(_LOG_NAMES):
            if name.startswith("Episode_Termination/"):
                col = "ends_" + name.split("/")[1]
                assert int(a[col]) == int(b[col]) == int(part[:, k].sum()), col
            elif name.startswith("Episode_Reward/") and name != "Episode_Reward/total":
                col = "reward_" + name.split("/")[1]
                assert float(a[col]) == pytest.approx(float(b[col]), rel=1e-5)
                assert float(a[col]) == pytest.approx(float(part[:, k].mean()), rel=1e-5)
    assert scalars[True].keys() == scalars[False].keys() and len(scalars[True]) == len(_LOG_NAMES)
    for t in scalars[True]:
        np.testing.assert_allclose(scalars[True][t], scalars[False][t], rtol=1e-5, atol=1e-6, err_msg=t)


def test_sync_free_logger_updates_its_tensors_in_place(tmp_path):
    """Every tensor the sync-free per-step bookkeeping writes (episode sums, the finished-episode ring and its head
    and count, the iteration's episode, time-out and env-log sums) stays the same tensor over the steps and across
    an iteration's log(), which reads and resets them: what a CUDA graph capturing a rollout's steps needs."""
    from balance.env import _LOG_NAMES, PackedLog

    n = 8
    cfg = {"algorithm": {}, "num_steps_per_env": 4, "logger": "tensorboard"}
    lg = _run_logger(tmp_path, cfg, n)
    lg.init_logging_writer()
    gen = torch.Generator().manual_seed(5)
    names = ("cur_reward_sum", "cur_episode_length", "_ring", "_ring_head", "_ring_count", "_dones", "_time_outs")

    def step():  # as in rsl-rl's rollout: in inference mode (log() runs outside it)
        with torch.inference_mode():
            dones = (torch.rand(n, generator=gen) < 0.3).long()
            log = PackedLog(_LOG_NAMES, torch.rand(len(_LOG_NAMES), generator=gen))
            lg.process_env_step(torch.randn(n, generator=gen), dones, {"time_outs": dones.bool(), "log": log})

    step()
    ptrs = {k: getattr(lg, k).data_ptr() for k in (*names, "_log_sum")}
    ended = 0
    for it in range(3):
        for _ in range(4):
            step()
        ended += int(lg._dones)
        assert {k: getattr(lg, k).data_ptr() for k in ptrs} == ptrs
        lg.log(it, 0, 3, 1.0, 1.0, {"value": 1.0, "surrogate": 0.0, "entropy": 0.0}, 1e-3, torch.ones(2), None)
        assert {k: getattr(lg, k).data_ptr() for k in ptrs} == ptrs
        assert int(lg._dones) == int(lg._time_outs) == 0 and lg._log_steps == 0 and float(lg._log_sum.abs().sum()) == 0
    assert ended > 0 and 0 < int(lg._ring_count) <= lg.RING
