"""play.py and balance.evaluation / recording / export on the CPU: the evaluation protocol (exact episode counts,
the push schedule) on a stand-in env, then a tiny trained checkpoint end to end: eval.json, Table VI row, video,
USD, ONNX / TorchScript export, and clear errors."""

import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from _tiny_run import tiny_run
from tensordict import TensorDict

from balance import evaluation, outputs, player, runs
from balance.evaluation import PushSchedule

ROOT = Path(__file__).resolve().parents[1]


# ---------------------------------------------------------------------------------------------------- stand-in env
class FakeEnv:
    """VecEnv stand-in: ``episode(slot, t, force_history) -> 'fail' | None`` decides each step's outcome."""

    def __init__(self, num_envs, rule, time_out=True, max_len=1000):
        self.num_envs, self.rule, self.max_episode_length = num_envs, rule, max_len
        self.device, self.step_dt, self.num_obs = torch.device("cpu"), 1 / 60, 1
        self.cfg = SimpleNamespace(time_out=time_out)
        self.episode_length_buf = torch.zeros(num_envs, dtype=torch.long)
        self.push_force = torch.zeros(num_envs, 3)
        self.push_coverage = torch.ones(num_envs)  # part of the step the push lasts (the scene's)
        self.max_force = torch.zeros(num_envs)  # largest force felt in the running episode
        self.log = []  # (slot, t, |force|) for every step
        self.coverage_log = []  # (slot, t, coverage) of every pushed step

    def reset_all(self):
        self.episode_length_buf.zero_()
        self.max_force.zero_()

    def get_observations(self):
        return TensorDict({"policy": torch.zeros(self.num_envs, 1)}, batch_size=[self.num_envs])

    def step(self, actions):
        t = self.episode_length_buf.clone()
        f = self.push_force.norm(dim=1)
        self.max_force.copy_(torch.maximum(self.max_force, f))
        self.log += [(i, int(t[i]), float(f[i])) for i in range(self.num_envs)]
        self.coverage_log += [(i, int(t[i]), float(self.push_coverage[i])) for i in range(self.num_envs) if f[i] > 0]
        self.episode_length_buf += 1
        fail = torch.tensor([self.rule(i, int(t[i]), float(self.max_force[i])) for i in range(self.num_envs)])
        tout = self.cfg.time_out & (self.episode_length_buf >= self.max_episode_length) & ~fail
        done = fail | tout
        self.episode_length_buf[done] = 0
        self.max_force[done] = 0
        return self.get_observations(), torch.ones(self.num_envs), done.long(), {"time_outs": tout}


def policy(obs):
    return torch.zeros(obs["policy"].shape[0], 1)


def test_exactly_n_episodes_and_the_quota_is_unbiased():
    # slot 0 always falls after 3 steps, slot 1 always times out after 10
    env = FakeEnv(2, lambda i, t, f: i == 0 and t == 2, max_len=10)
    r = evaluation.collect_episodes(env, policy, 4)
    assert len(r["length"]) == 4 and sorted(r["length"].tolist()) == [3, 3, 10, 10]
    assert r["failed"].sum() == 2 and r["truncated"].sum() == 2
    np.testing.assert_allclose(r["reward"], r["length"])
    # "first 4 to finish" over-counts the short episodes
    first = evaluation.collect_episodes(env, policy, 4, sampling="first")
    assert sorted(first["length"].tolist()) == [3, 3, 3, 10]
    for n in (1, 3, 7):
        assert len(evaluation.collect_episodes(env, policy, n)["length"]) == n
    v = evaluation.validation_episodes(env, policy, 5)
    assert v["episodes"] == 5 and v["failures"] + v["time_outs"] == 5


def test_progress_lines():
    lines, now = [], [0.0]
    p = evaluation.Progress(
        "validation", 64, every_s=25, out=lambda line, flush: lines.append(line), clock=lambda: now[0]
    )
    for t, k in ((10, 1), (30, 2), (50, 3), (95, 4), (96, 5)):
        now[0] = t
        p(k)
    assert lines == ["validation: 2 of 64 episodes, 0:30 elapsed", "validation: 4 of 64 episodes, 1:35 elapsed"]
    silent = evaluation.Progress("x", 4, every_s=0, out=lambda *a, **k: lines.append(a), clock=lambda: now[0])
    now[0] = 1000
    silent(1)
    assert not silent.due() and len(lines) == 2


class EveryCheck(evaluation.Progress):
    """Due at every check of collect_episodes: records the episodes counted."""

    def __init__(self, n):
        super().__init__("v", n, every_s=1)
        self.seen = []

    def due(self):
        return True

    def __call__(self, counted):
        self.seen.append(counted)


def test_progress_counts_the_episodes_collected():
    # slot i of 3 falls after 5 + 3 i steps; 7 episodes: quotas 3, 2, 2, met after 22 steps; counted every 2 steps
    env = FakeEnv(3, lambda i, t, f: t == 4 + 3 * i)
    p = EveryCheck(7)
    r = evaluation.collect_episodes(env, policy, 7, check_every=2, progress=p)
    assert len(r["length"]) == 7 and r["steps"] == 22
    steps = range(2, 22, 2)
    assert p.seen == [min(s // 5, 3) + min(s // 8, 2) + min(s // 11, 2) for s in steps]
    # sampling="first": told at every step, the finished episodes in order, up to the step before the 7th
    p = EveryCheck(7)
    r = evaluation.collect_episodes(env, policy, 7, sampling="first", progress=p)
    assert p.seen == [s // 5 + s // 8 + s // 11 for s in range(1, r["steps"])] and p.seen[-1] < 7


def test_push_schedule():
    s = PushSchedule(interval=120, increment=10.0, duration=1)
    dirs = torch.tensor([[1.0, 0.0, 0.0]] * 5)
    t = torch.tensor([0, 1, 120, 121, 245])
    np.testing.assert_allclose(s.force(t, dirs)[:, 0].numpy(), [0, 0, 10, 0, 0])
    np.testing.assert_allclose(s.force(torch.tensor([240]), dirs[:1])[:, 0].numpy(), [20])
    s3 = PushSchedule(duration=3)
    np.testing.assert_allclose(s3.force(torch.tensor([360, 362, 363]), dirs[:3])[:, 0].numpy(), [30, 30, 0])
    # failing during step t: pushed last with (t // 120) * 10 N, survived the one before
    np.testing.assert_allclose(s.survived(torch.tensor([5, 119, 120, 239, 240, 479])).numpy(), [0, 0, 0, 0, 10, 20])
    g = torch.Generator().manual_seed(0)
    h = s.directions(1000, g, "cpu")
    assert (h[:, 2] == 0).all() and torch.allclose(h.norm(dim=1), torch.ones(1000))
    d3 = PushSchedule(direction="3d").directions(1000, g, "cpu")
    assert torch.allclose(d3.norm(dim=1), torch.ones(1000)) and d3[:, 2].abs().mean() > 0.3
    with pytest.raises(ValueError):
        PushSchedule(direction="up")
    with pytest.raises(ValueError):
        PushSchedule(duration=0)


def test_run_episode_calls_after_step_once_per_step_taken():
    """evaluation.run_episode (sim2sim's episodes) on a one-world stand-in that fails during its 5th step:
    ``after_step(t)`` sees every step once, after the env took it, and the episode's length is unchanged by it."""
    from balance.task import FOOT_FAR

    class OneWorld:
        def __init__(self):
            self.t = 0

        def reset(self, rng):
            self.t = 0
            return np.zeros(3)

        def step(self, action, force, coverage=1.0):
            self.t += 1
            return np.zeros(3), 1.0, FOOT_FAR if self.t == 5 else 0

    env, seen = OneWorld(), []
    e = evaluation.run_episode(
        env, lambda obs: np.zeros(2), np.random.default_rng(0), after_step=lambda t: seen.append((t, env.t))
    )
    assert seen == [(t, t + 1) for t in range(5)]  # index t, read after the env's (t + 1)-th step
    assert e["length"] == 5 and e["failed"] and e["reward"] == 5.0
    assert evaluation.run_episode(env, lambda obs: np.zeros(2), np.random.default_rng(0)) == e  # no hook: the same


@pytest.mark.parametrize("delay", [0, 5])
def test_tolerance_is_the_last_force_survived_and_no_stale_push(delay):
    # the stand-in falls `delay` steps after it has felt a push of 35 N or more
    felt = {}

    def rule(i, t, fmax):
        if fmax >= 35 and i not in felt:
            felt[i] = t
        if i in felt and t >= felt[i] + delay:
            del felt[i]
            return True
        return False

    env = FakeEnv(3, rule, time_out=False)
    s = PushSchedule(interval=10, increment=10.0, duration=1)
    r = evaluation.tolerance_episodes(env, policy, 7, s, seed=1)
    assert r["episodes"] == 7 and r["censored"] == 0
    assert r["tolerance_mean"] == 30.0 and r["tolerance_std"] == 0.0  # survived 30 N, fell to the 40 N push
    assert r["fatal_force_mean"] == 40.0
    for slot, t, f in env.log:  # every push is the episode's own: 0 N at its start, k * 10 N at step 10 k
        assert f == pytest.approx(10.0 * (t // 10) if t % 10 == 0 else 0.0, abs=1e-5), (slot, t, f)
    assert env.push_force.abs().sum() == 0  # cleared afterwards


def test_tolerance_censors_what_never_falls():
    env = FakeEnv(2, lambda i, t, f: False, time_out=False)
    r = evaluation.tolerance_episodes(env, policy, 2, PushSchedule(interval=10), max_steps=55)
    assert r["censored"] == 2 and r["tolerance_mean"] == 40.0  # 5 windows done: 0, 10, 20, 30, 40 N survived
    with pytest.raises(ValueError, match="time_out=False"):
        evaluation.tolerance_episodes(FakeEnv(1, lambda *a: False), policy, 1, PushSchedule())


def test_reference_push_schedule():
    """The reference protocol: 3-D directions, pushes of duration_s from the start of the push step (its share of
    each step), and the reference's count: the next force after the last one applied."""
    half = PushSchedule(protocol="reference", direction="horizontal")  # the reference's direction is always 3d
    assert half.direction == "3d" and half.duration_s == pytest.approx(1 / 120) and half.label == "reference 1/120 s"
    t = torch.tensor([0, 1, 120, 121, 245])
    np.testing.assert_allclose(half.coverage(t).numpy(), [0.5, 0, 0.5, 0, 0])
    full = PushSchedule(protocol="reference", duration_s=1 / 60)
    assert full.label == "reference 1/60 s" and full.push_seconds == pytest.approx(1 / 60)
    np.testing.assert_allclose(full.coverage(t).numpy(), [1, 0, 1, 0, 0], atol=1e-6)
    long = PushSchedule(protocol="reference", duration_s=0.03)  # 1.8 control steps
    np.testing.assert_allclose([long.coverage(k) for k in (240, 241, 242)], [1, 0.8, 0], atol=1e-6)
    assert (
        long.label == "reference 0.03 s"
        and PushSchedule(protocol="reference", duration_s=0.025).label == "reference 1/40 s"
    )
    dirs = torch.tensor([[0.0, 0.0, 1.0]] * 5)
    np.testing.assert_allclose(half.force(t, dirs)[:, 2].numpy(), [0, 0, 10, 0, 0])
    # failing during step t: pushed last with (t // 120) * 10 N; the reference records 10 N more
    np.testing.assert_allclose(
        half.survived(torch.tensor([5, 119, 120, 239, 240, 479])).numpy(), [10, 10, 20, 20, 30, 40]
    )
    assert half.survived(480) == 50.0 and PushSchedule().survived(480) == 30.0
    assert PushSchedule().coverage(0) == 1.0 and PushSchedule().coverage(1) == 0.0 and PushSchedule().label == "ours"
    for bad in (
        dict(protocol="isaac"),
        dict(protocol="reference", duration_s=0.0),
        dict(protocol="reference", duration_s=3.0),
    ):
        with pytest.raises(ValueError, match="is not allowed"):
            PushSchedule(**bad)


def test_reference_tolerance_counts_the_next_force_and_sets_the_push_length():
    # the stand-in falls right after it has felt a push of 35 N or more: the 40 N push fells it
    env = FakeEnv(3, lambda i, t, fmax: fmax >= 35, time_out=False)
    s = PushSchedule(interval=10, increment=10.0, protocol="reference")
    r = evaluation.tolerance_episodes(env, policy, 6, s, seed=1)
    assert r["tolerance_mean"] == 50.0 and r["fatal_force_mean"] == 40.0 and r["push_protocol"] == "reference"
    assert r["protocol_label"] == "reference 1/120 s" and r["push_duration_s"] == pytest.approx(1 / 120)
    assert env.coverage_log and all(c == pytest.approx(0.5) for _, _, c in env.coverage_log)
    assert (env.push_coverage == 1).all()  # restored afterwards
    ours = evaluation.tolerance_episodes(env, policy, 6, PushSchedule(interval=10), seed=1)
    assert ours["tolerance_mean"] == 30.0 and ours["push_protocol"] == "ours"


def test_table_vi_row():
    v = {"reward_mean": 921.6, "reward_std": 14.2, "steps_mean": 974.4, "steps_std": 12.6}
    t = {"tolerance_mean": 104.2, "tolerance_std": 3.1}
    assert evaluation.table_vi_row("PLS-R", v, t) == "| PLS-R | 922 ± 14 | 974 ± 13 | 104 ± 3 |"
    assert evaluation.table_vi_row("FA", None, None) == "| FA | – | – | – |"


# ---------------------------------------------------------------------------------------------------- a real checkpoint
@pytest.fixture(scope="module")
def ckpt(tmp_path_factory, cpu):
    return tiny_run(tmp_path_factory.getbasetemp()) / "model_1.pt"


@pytest.fixture(scope="module")
def played(ckpt, tmp_path_factory):
    out = tmp_path_factory.mktemp("eval")
    opts = player.PlayConfig(
        episodes=6,
        tolerance_episodes=4,
        num_envs=4,
        push_interval=10,
        video=True,
        video_frames=24,
        record_usd=True,
        usd_frames=8,
        export=True,
        out_dir=str(out),
    )
    return player.run(ckpt, opts), out


def test_eval_json_has_every_field(played, ckpt):
    res, out = played
    data = json.loads((out / "eval.json").read_text())
    assert set(player.EVAL_FIELDS) <= set(data)
    assert data["mode"] == "PLS-RP" and data["iteration"] == 1
    assert (out / data["checkpoint"]).resolve() == ckpt.resolve() and data["checkpoint_sha256"] == outputs.sha256(ckpt)
    assert (out / data["run_dir"]).resolve() == ckpt.parent.resolve()
    assert data["options"]["episodes"] == 6 and data["options"]["video"] is True and "out_dir" not in data["options"]
    assert not _absolute_paths(data)
    assert data["randomize"] is False and data["deterministic"] is True and data["seed"] == 3
    v, t = data["validation"], data["tolerance"]
    assert v["episodes"] == 6 and t["episodes"] == 4
    for k in ("reward_mean", "reward_std", "steps_mean", "steps_std"):
        assert math.isfinite(v[k])
    assert 1 <= v["steps_mean"] <= 1000 and v["failures"] + v["time_outs"] + v["non_finite"] == 6
    assert math.isfinite(t["tolerance_mean"]) and t["tolerance_mean"] >= 0 and t["censored"] == 0
    assert t["push_dir"] == "horizontal" and t["push_duration_steps"] == 1 and t["push_protocol"] == "ours"
    # every evaluation also runs the reference protocol at both push lengths, on the same episodes' seed
    tols = data["tolerances"]
    assert list(tols) == ["ours", "reference 1/120 s", "reference 1/60 s"] and tols["ours"] == t
    for label, dur in (("reference 1/120 s", 1 / 120), ("reference 1/60 s", 1 / 60)):
        r = tols[label]
        assert r["episodes"] == 4 and r["push_protocol"] == "reference" and r["push_duration_s"] == pytest.approx(dur)
        assert r["tolerance_min"] % 10 == 0 and r["tolerance_min"] >= 10  # the next force: never 0 N
    table = (out / "table_vi.md").read_text().splitlines()
    assert table[0] == (
        "| Control mode | Reward | Steps | Tolerance [N], ours | Tolerance [N], reference 1/120 s | "
        "Tolerance [N], reference 1/60 s |"
    )
    row = table[-1]
    assert row == data["table_vi_row"] and re.fullmatch(
        r"\| PLS-RP \| -?\d+ ± \d+ \| \d+ ± \d+( \| \d+ ± \d+){3} \|", row
    )


def test_push_protocol_reference_is_the_headline(ckpt, tmp_path):
    opts = player.PlayConfig(
        episodes=0,
        tolerance_episodes=2,
        num_envs=2,
        push_interval=10,
        push_protocol="reference",
        push_duration_s=1 / 60,
        compare_protocols=False,
        out_dir=str(tmp_path),
    )
    res = player.run(ckpt, opts)
    assert list(res["tolerances"]) == ["reference 1/60 s"] and res["tolerance"]["push_protocol"] == "reference"
    assert (tmp_path / "table_vi.md").read_text().splitlines()[0].endswith("| Tolerance [N], reference 1/60 s |")


def test_video_has_the_requested_frames(played):
    import imageio

    res, out = played
    mp4 = out / res["video"]["mp4"]
    reader = imageio.get_reader(str(mp4), format="FFMPEG")
    frames = [f for f in reader]
    reader.close()
    assert len(frames) == 24 and frames[0].shape == (480, 640, 3)
    assert np.abs(frames[0].astype(int) - frames[-1].astype(int)).mean() > 0.5  # the robot moved
    from PIL import Image

    gif = Image.open(out / res["video"]["gif"])
    assert gif.n_frames >= 2 and gif.size[0] == 320


def test_usd_recording_has_time_samples(played):
    from pxr import Usd

    res, out = played
    stage = Usd.Stage.Open(str(out / res["usd"]["path"]))
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == 7 and stage.GetTimeCodesPerSecond() == 60
    moving = [
        a
        for p in stage.Traverse()
        for a in p.GetAttributes()
        if a.GetName() == "xformOp:translate" and a.GetNumTimeSamples() == 8
    ]
    assert moving
    assert any(a.Get(0) != a.Get(7) for a in moving)


@pytest.mark.filterwarnings("ignore:`torch.jit.load` is deprecated")
def test_export_matches_the_policy(played, ckpt):
    res, out = played
    e = res["export"]
    assert e["onnx_input_shape"][0] == "batch" and e["onnx_input_shape"][1] == 66
    assert not (out / "exported" / "policy.onnx.data").exists()  # a single file
    assert e["folder"] == "exported" and e["onnx"] == "exported/policy.onnx"
    man = json.loads((out / "exported" / "manifest.json").read_text())
    assert man["checkpoint"] == "model_1.pt" and man["checkpoint_sha256"] == outputs.sha256(ckpt)
    assert (out / "exported" / man["run_dir"]).resolve() == ckpt.parent.resolve() and man["iteration"] == 1
    assert man["mode"] == "PLS-RP" and man["normalizer_folded"] is True and man["num_obs"] == 66
    assert man["observation"]["size"] == 66 and man["observation"]["terms"][0] == {
        "name": "joint_pos",
        "start": 0,
        "stop": 14,
    }
    acts = man["actions"]
    assert acts["num_actions"] == e["num_actions"] == len(acts["actions"]) and len(acts["joint_names"]) == 23
    assert {f["joint"] for f in acts["parallel_followers"]} == {
        "l_knee_pitch_joint",
        "l_ankle_pitch_joint",
        "r_knee_pitch_joint",
        "r_ankle_pitch_joint",
    }
    for name in ("policy.onnx", "policy.pt", "policy.npz"):
        assert man["files"][name]["sha256"] == outputs.sha256(out / "exported" / name)
    assert man["versions"]["torch"] and not _absolute_paths(man)
    ck = torch.load(ckpt, weights_only=False)
    actor = player.build_actor(ck["infos"]["config"], "cpu")
    actor.load_state_dict(ck["actor_state_dict"])
    x = torch.randn(5, 66) * 2
    with torch.inference_mode():
        ref = actor(TensorDict({"policy": x}, batch_size=[5])).numpy()
    jit = torch.jit.load(str(out / "exported" / "policy.pt"))
    np.testing.assert_allclose(jit(x).detach().numpy(), ref, atol=1e-4)
    from balance.export import _onnx_run

    for batch in (x, x[:1]):
        y, _ = _onnx_run(out / "exported" / "policy.onnx", batch.numpy())
        np.testing.assert_allclose(y, ref[: len(batch)], atol=1e-4)


# ---------------------------------------------------------------------------------------------------- where results go
def _absolute_paths(data) -> list:
    """Every string in a JSON value that starts with ``/``."""
    if isinstance(data, dict):
        return [p for v in data.values() for p in _absolute_paths(v)]
    if isinstance(data, list):
        return [p for v in data for p in _absolute_paths(v)]
    return [data] if isinstance(data, str) and data.startswith("/") else []


@pytest.fixture
def run_copy(ckpt, tmp_path):
    """A copy of the tiny run's checkpoints and config in a folder of the test's own."""
    import shutil

    run = tmp_path / "run"
    run.mkdir()
    for name in ("model_0.pt", "model_1.pt", "config.yaml"):
        shutil.copy(ckpt.parent / name, run / name)
    return run


def _one_error(capsys) -> str:
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err
    return errors[0]


def test_evaluations_are_kept_apart_by_checkpoint_and_settings(run_copy):
    """Each evaluation in <run>/eval/<checkpoint>-<the options that differ>/: other settings or another checkpoint
    never replace it; the same settings again (on any device) replace their own folder."""
    few = ["episodes=2", "tolerance_episodes=0", "num_envs=2"]
    assert player.main([str(run_copy / "model_1.pt"), *few]) == 0
    assert player.main([str(run_copy / "model_1.pt"), *few, "scene.friction=0.7"]) == 0
    assert player.main([str(run_copy / "model_0.pt"), *few]) == 0
    name = "episodes=2,tolerance_episodes=0,num_envs=2"
    folders = {p.name for p in (run_copy / "eval").iterdir()}
    assert folders == {f"model_1-{name}", f"model_1-{name},scene.friction=0.7", f"model_0-{name}"}
    for folder, ckpt, scene in (
        (f"model_1-{name}", "model_1.pt", {}),
        (f"model_1-{name},scene.friction=0.7", "model_1.pt", {"friction": 0.7}),
        (f"model_0-{name}", "model_0.pt", {}),
    ):
        data = json.loads((run_copy / "eval" / folder / "eval.json").read_text())
        assert data["checkpoint"] == f"../../{ckpt}" and data["run_dir"] == "../.."
        assert data["checkpoint_sha256"] == outputs.sha256(run_copy / ckpt) and data["iteration"] == int(ckpt[6])
        assert data["options"]["scene"] == scene == data["scene_overrides"] and data["options"]["episodes"] == 2
        assert data["validation"]["episodes"] == 2 and not _absolute_paths(data)
        assert (run_copy / "eval" / folder / "table_vi.md").read_text().splitlines()[-1] == data["table_vi_row"]
    first = json.loads((run_copy / "eval" / f"model_1-{name}" / "eval.json").read_text())
    assert player.main([str(run_copy / "model_1.pt"), *few, "device=cpu"]) == 0  # the same settings: replaced
    assert {p.name for p in (run_copy / "eval").iterdir()} == folders  # no other folder, no temp folder left
    again = json.loads((run_copy / "eval" / f"model_1-{name}" / "eval.json").read_text())
    assert again["options"]["device"] == "cpu" and first["options"]["device"] is None
    for key in ("steps_mean", "reward_mean"):
        assert again["validation"][key] == first["validation"][key]
    assert outputs.folder_name("model_1", player.PlayConfig()) == "model_1"
    assert (
        outputs.folder_name(
            "model_1",
            player.PlayConfig(video=True, export=True, device="cpu", out_dir="x", progress_s=5),
            player.NOT_IN_NAME,
        )
        == "model_1"
    )
    assert (
        outputs.folder_name(
            "model_1", player.PlayConfig(push_protocol="reference", push_duration_s=1 / 60), player.NOT_IN_NAME
        )
        == "model_1-push_protocol=reference,push_duration_s=0.0166666666667"
    )


def test_a_best_checkpoints_folders_carry_its_iteration(run_copy):
    """model_best.pt is replaced whenever the run does better: each one evaluates and exports into a folder named
    by its iteration, so a later best never meets an earlier one's results."""
    import shutil

    few = ["episodes=2", "tolerance_episodes=0", "num_envs=2"]
    name = "episodes=2,tolerance_episodes=0,num_envs=2"
    for it in (0, 1):
        shutil.copy(run_copy / f"model_{it}.pt", run_copy / "model_best.pt")
        assert player.main([str(run_copy / "model_best.pt"), *few, "export=true"]) == 0
        data = json.loads((run_copy / "eval" / f"model_best_{it}-{name}" / "eval.json").read_text())
        assert data["iteration"] == it and data["checkpoint_sha256"] == outputs.sha256(run_copy / f"model_{it}.pt")
        assert (run_copy / "exported" / f"model_best_{it}" / "manifest.json").is_file()
    assert {p.name for p in (run_copy / "eval").iterdir()} == {f"model_best_0-{name}", f"model_best_1-{name}"}
    assert runs.checkpoint_stem(run_copy / "model_1.pt", 1) == "model_1"  # the name says it already
    # balance.sim2sim finds the export of the best checkpoint there and writes beside it by the same name
    from balance import sim2sim

    found = sim2sim.resolve(run_copy / "model_best.pt", sim2sim.Sim2SimConfig(episodes=1, tolerance_episodes=0))
    assert found["out_dir"] == run_copy / "sim2sim" / "model_best_1-episodes=1,tolerance_episodes=0"
    assert Path(found["policy"]).parent == run_copy / "exported" / "model_best_1"


def test_out_dir_refuses_another_checkpoints_or_settings_evaluation(run_copy, tmp_path, capsys):
    out = tmp_path / "out"
    few = ["episodes=1", "tolerance_episodes=0", "num_envs=1", f"out_dir={out}"]
    assert player.main([str(run_copy / "model_1.pt"), *few]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert set(before) == {"eval.json", "table_vi.md"}
    capsys.readouterr()
    assert player.main([str(run_copy / "model_0.pt"), *few]) == 2
    line = _one_error(capsys)
    assert str(out / "eval.json") in line and "another checkpoint" in line and "model_1.pt" in line, line
    assert player.main([str(run_copy / "model_1.pt"), *few, "episodes=3"]) == 2
    line = _one_error(capsys)
    assert "other settings: episodes=1 (now 3)" in line and str(out) in line, line
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before  # nothing written
    assert player.main([str(run_copy / "model_1.pt"), *few, "device=cpu"]) == 0  # the same numbers: allowed


def test_nothing_to_do_is_an_error(run_copy, capsys):
    capsys.readouterr()
    assert player.main([str(run_copy / "model_1.pt"), "episodes=0", "tolerance_episodes=0"]) == 2
    assert "nothing to do" in _one_error(capsys)
    assert sorted(p.name for p in run_copy.iterdir()) == ["config.yaml", "model_0.pt", "model_1.pt"]


# ---------------------------------------------------------------------------------------------------- subprocesses
def _play(*args, cwd):
    env = dict(os.environ, WARP_CACHE_PATH=os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warpcache")))
    return subprocess.run(
        [sys.executable, str(ROOT / "play.py"), *map(str, args)],
        cwd=cwd,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )


def test_play_in_other_physics(ckpt, tmp_path):
    """scene.<key>=<value> evaluates the policy in a scene other than its training one (here the cylinder roller
    for a run trained on the default capsule); eval.json records what was changed."""
    cfg = runs.checkpoint_config(runs.load_checkpoint(ckpt), ckpt)
    base = player.PlayConfig(episodes=2, tolerance_episodes=0, num_envs=2, out_dir=str(tmp_path))
    assert player._make_env(cfg, base, 2, "cpu", 0, True).scene.cfg.roller_shape == "capsule"
    _, opts = player.parse_args(
        [
            str(ckpt),
            "episodes=2",
            "tolerance_episodes=0",
            "num_envs=2",
            "scene.roller_shape=cylinder",
            "scene.friction=0.8",
            f"out_dir={tmp_path}",
        ]
    )
    env = player._make_env(cfg, opts, 2, "cpu", 0, True)
    assert (env.scene.cfg.roller_shape, env.scene.cfg.friction) == ("cylinder", 0.8)
    del env
    res = player.run(ckpt, opts)
    assert res["scene_overrides"] == {"roller_shape": "cylinder", "friction": 0.8}
    assert json.loads((tmp_path / "eval.json").read_text())["scene_overrides"] == res["scene_overrides"]
    assert res["validation"]["episodes"] == 2


def test_play_over_another_roller_inertia_range(ckpt):
    """roller_inertia_range= (with randomize=true) evaluates over a roller inertia range other than the run's (here
    the run's default [1, 1]); randomize=true alone keeps the run's."""
    cfg = runs.checkpoint_config(runs.load_checkpoint(ckpt), ckpt)
    _, opts = player.parse_args([str(ckpt), "randomize=true", "roller_inertia_range=[2,3]"])
    s = player._make_env(cfg, opts, 4, "cpu", 0, True).roller_inertia_scale.numpy()
    assert ((s >= 2) & (s <= 3)).all() and len(np.unique(s)) == 4
    _, opts = player.parse_args([str(ckpt), "randomize=true"])
    assert (player._make_env(cfg, opts, 4, "cpu", 0, True).roller_inertia_scale.numpy() == 1).all()


def test_play_script_needs_only_the_checkpoint(ckpt, tmp_path):
    r = _play(ckpt.parent, "episodes=2", "tolerance_episodes=0", "num_envs=2", f"out_dir={tmp_path}", cwd=tmp_path)
    assert r.returncode == 0, r.stderr[-2000:]
    assert re.search(r"^\| PLS-RP \| .+ \| .+ \| – \|$", r.stdout, re.M)  # the latest checkpoint of the run dir
    data = json.loads((tmp_path / "eval.json").read_text())
    assert data["iteration"] == 1 and data["validation"]["episodes"] == 2


@pytest.mark.parametrize(
    "case",
    [
        "missing",
        "corrupt",
        "truncated",
        "mode",
        "unknown",
        "value",
        "none",
        "scene_key",
        "scene_value",
        "protocol",
        "push_length",
    ],
)
def test_play_script_bad_input(case, ckpt, tmp_path):
    args, pattern = {
        "missing": ([tmp_path / "nope.pt"], r"does not exist"),
        "corrupt": ([tmp_path / "bad.pt"], r"corrupt"),
        "truncated": ([tmp_path / "cut.pt"], r"corrupt"),
        "mode": ([ckpt, "mode=FA"], r"mode=FA does not match .* PLS-RP"),
        "unknown": ([ckpt, "episods=3"], r"^error: unknown key 'episods'; did you mean episodes\?$"),
        "value": ([ckpt, "push_dir=up"], r"push_dir='up' is not allowed"),
        "none": ([], r"missing checkpoint"),
        "scene_key": ([ckpt, "scene.warp=1"], r"unknown key 'scene.warp'; allowed: scene.roller_fixed, "),
        "scene_value": (
            [ckpt, "episodes=1", "tolerance_episodes=0", "scene.roller_shape=box"],
            r"roller_shape='box' is not allowed; allowed: cylinder, capsule",
        ),
        "protocol": ([ckpt, "push_protocol=isaac"], r"push_protocol='isaac' is not allowed; allowed: ours, reference"),
        "push_length": ([ckpt, "push_protocol=reference", "push_duration_s=0"], r"push_duration_s=0.0 is not allowed"),
    }[case]
    (tmp_path / "bad.pt").write_bytes(b"not a checkpoint")
    (tmp_path / "cut.pt").write_bytes(ckpt.read_bytes()[:50000])
    r = _play(*args, cwd=tmp_path)
    assert r.returncode == 2
    errors = [ln for ln in r.stderr.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and re.search(pattern, errors[0]), r.stderr
    assert "Traceback" not in r.stderr
    assert not (tmp_path / "eval.json").exists()


# ---------------------------------------------------------------------------------------------------- analysis drivers
def test_checkpoint_env_and_drive_act_and_push_as_asked():
    """player.checkpoint_env builds a committed checkpoint's env and actor with its weights; player.drive steps it
    with the actor's deterministic actions on the last observation (or seeded uniform random actions), and pushes
    horizontally, N(0, push_std) per axis from a seeded generator, exactly on the scheduled steps."""
    path = "results/pls_r/run5_sub3_s42/model_1144.pt"
    env, actor, cfg, ckpt = player.checkpoint_env(ROOT / path, 2)
    assert cfg["mode"] == "PLS-R" and env.num_envs == 2 and env.cfg.seed == 3
    assert all(torch.equal(v, ckpt["actor_state_dict"][k]) for k, v in actor.state_dict().items())
    rng, prev, pushes = np.random.default_rng(0), env.get_observations(), []
    for _, a, obs, *_ in player.drive(env, actor, 7, push_std=40.0, push_every=3, push_at=1):
        with torch.no_grad():
            assert torch.equal(a, actor(prev))
        pushes.append(env.scene.push_force.numpy().copy())
        prev = obs
    pushes = np.array(pushes)
    assert not pushes[[0, 2, 3, 5, 6]].any() and not pushes[..., 2].any()
    np.testing.assert_array_equal(pushes[[1, 4], :, :2], np.float32([rng.normal(0.0, 40.0, (2, 2)) for _ in range(2)]))
    gen = torch.Generator().manual_seed(0)
    for _, a, *_ in player.drive(env, None, 3):
        assert torch.equal(a, torch.rand((2, env.num_actions), generator=gen) * 2 - 1)
    assert not env.scene.push_force.numpy().any()


def test_active_contacts_name_each_pair_by_its_bodies(cpu):
    """player.active_contacts after a step of 3 worlds: one world id per contact, in range, every pair sorted and named
    by bodies of the scene, and the roller on the ground in every world."""
    import balance
    from balance import player

    env = balance.make_env("PLS-R", 3, device="cpu", capture=False)
    env.reset_all()
    env.step(torch.zeros(3, env.num_actions))
    worlds, pairs = player.active_contacts(env)
    assert len(worlds) == len(pairs) > 0 and set(worlds.tolist()) <= {0, 1, 2}
    assert all(p == tuple(sorted(p)) for p in pairs)
    assert {w for w, p in zip(worlds.tolist(), pairs) if p == ("Roller", "ground")} == {0, 1, 2}
