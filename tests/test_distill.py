"""train=distill on the CPU: a deployable student distilled from a privileged PPO teacher (rsl-rl's Distillation),
its checkpoint, metrics, resume, play.py's evaluation and ONNX export, MuJoCo C, and one-line errors."""

import csv
import dataclasses
import math
import re
import shutil

import pytest
import torch
import yaml
from _tiny_run import tiny_teacher

from balance import training
from balance.cli import UsageError
from balance.config import ConfigError
from balance.outputs import sha256
from balance.runner import BalanceRunner

STUDENT = [
    "mode=PLS-R",
    "obs=deployable",
    "env.obs_history=2",
    "train=distill",
    "num_envs=16",
    "num_steps_per_env=8",
    "max_iterations=5",
    "save_interval=2",
    "device=cpu",
    "seed=5",
]


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _first_weight(sd):
    return next(v for k, v in sd.items() if k.endswith("weight") and v.dim() == 2)


@pytest.fixture(scope="module")
def runs(tmp_path_factory, cpu):
    base = tmp_path_factory.mktemp("distill")
    teacher = tiny_teacher(tmp_path_factory.getbasetemp())
    student = training.main(STUDENT + [f"teacher={teacher}", f"run_dir={base / 'student'}"])
    return base, teacher, student


def test_the_student_learns_the_teachers_actions(runs):
    base, teacher, student = runs
    ckpt = torch.load(student / "model_4.pt", weights_only=False)
    assert {"student_state_dict", "teacher_state_dict", "optimizer_state_dict", "iter"} <= set(ckpt)
    assert _first_weight(ckpt["student_state_dict"]).shape[1] == 2 * 44  # PLS-R deployable x history 2
    assert _first_weight(ckpt["teacher_state_dict"]).shape[1] == 60  # the privileged Table III state
    t = torch.load(teacher / "model_1.pt", weights_only=False)["actor_state_dict"]
    assert all(torch.equal(ckpt["teacher_state_dict"][k], v) for k, v in t.items())  # the teacher stays as it was
    cfg = yaml.safe_load((student / "config.yaml").read_text())
    assert cfg["algo"] == "distill" and cfg["teacher"] == str((teacher / "model_1.pt").resolve())
    assert cfg["teacher_model"] == {
        "hidden_dims": [256, 128, 64],
        "activation": "elu",
        "obs_normalization": True,
        "init_std": 1.0,
    }
    rows = _rows(student / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2, 3, 4]
    loss = [float(r["loss_behavior"]) for r in rows]
    assert all(math.isfinite(x) and x >= 0 for x in loss) and all(math.isnan(float(r["loss_value"])) for r in rows)
    print("behavior loss per iteration:", [f"{x:.4f}" for x in loss])
    assert loss[-1] < 0.5 * loss[0]  # the regression onto the teacher's actions works
    # the student's action noise is fixed at init_std (the loss trains the mean only)
    assert all(float(r["action_std"]) == pytest.approx(0.1) for r in rows)


def test_the_teachers_actions_are_the_labels(runs):
    """What the student regresses onto: the teacher run's actor on the env's privileged ("critic") observation,
    which is the observation that actor was trained on."""
    base, teacher, student = runs
    from omegaconf import OmegaConf

    from balance import make_env, player

    tcfg = yaml.safe_load((teacher / "config.yaml").read_text())
    actor = player.build_actor(tcfg, "cpu")
    actor.load_state_dict(torch.load(teacher / "model_1.pt", weights_only=False)["actor_state_dict"])
    scfg = OmegaConf.create(yaml.safe_load((student / "config.yaml").read_text()))
    env = make_env(mode="PLS-R", num_envs=4, device="cpu", **training.env_overrides(scfg))
    runner = BalanceRunner(env, training.rslrl_config(scfg, 4), log_dir=None, device="cpu")
    runner.load(str(student / "model_4.pt"))
    obs = env.get_observations()
    with torch.inference_mode():
        want = actor(obs.__class__({"policy": obs["critic"]}, batch_size=obs.batch_size))
        runner.alg.act(obs)
        got = runner.alg.transition.privileged_actions
    assert torch.allclose(got, want, atol=1e-6)


def test_resume_continues_the_distillation(runs, tmp_path):
    base, teacher, student = runs
    d = tmp_path / "resumed"
    shutil.copytree(student, d)
    before = torch.load(d / "model_4.pt", weights_only=False)
    training.main([f"resume={d}", "max_iterations=7"])
    rows = _rows(d / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == list(range(7))
    after = torch.load(d / "model_6.pt", weights_only=False)
    assert all(torch.equal(after["teacher_state_dict"][k], v) for k, v in before["teacher_state_dict"].items())
    key = "obs_normalizer.count"  # the student's normalizer went on from its saved statistics
    assert int(after["student_state_dict"][key]) > int(before["student_state_dict"][key]) > 0
    assert float(rows[5]["loss_behavior"]) < 0.5 * float(rows[0]["loss_behavior"])


def test_play_exports_the_student_and_mujoco_runs_it(runs, tmp_path):
    base, teacher, student = runs
    from balance import player, sim2sim

    res = player.run(
        student / "model_4.pt",
        player.PlayConfig(episodes=2, tolerance_episodes=1, num_envs=2, export=True, out_dir=str(tmp_path / "play")),
    )
    assert res["validation"]["episodes"] == 2 and res["tolerance"]["episodes"] == 1
    assert res["export"]["num_obs"] == 88
    out = sim2sim.run(
        tmp_path / "play" / "exported",
        sim2sim.Sim2SimConfig(episodes=1, tolerance_episodes=0, config=str(student / "config.yaml")),
    )
    assert out["obs"] == "deployable" and out["validation"]["episodes"] == 1


def test_play_and_sim2sim_evaluate_with_other_sensors(runs, tmp_path):
    """sensor_noise / obs_latency at evaluation (play.py and the MuJoCo C check) of a deployable policy trained
    without them: the env is built with them, the results say so; a privileged policy takes the latency, and is
    refused the noise."""
    base, teacher, student = runs
    import numpy as np
    import yaml as _yaml

    from balance import player, sim2sim

    cfg = _yaml.safe_load((student / "config.yaml").read_text())
    opts = player.PlayConfig(
        episodes=2,
        tolerance_episodes=0,
        num_envs=2,
        sensor_noise=True,
        obs_latency=1,
        export=True,
        out_dir=str(tmp_path / "play"),
    )
    env = player._make_env(cfg, opts, 2, "cpu", 0, time_out=True)
    assert env.cfg.sensor_noise is True and env.cfg.obs_latency == 1
    assert env.cfg.obs_history == 2 and env.cfg.obs == "deployable"  # the rest as trained
    res = player.run(student / "model_4.pt", opts)
    assert res["sensor_overrides"] == {"sensor_noise": True, "obs_latency": 1}
    # one sensor's noise other than the run's (the others as trained), in the env and in eval.json
    quieter = dataclasses.replace(opts, sensor_noise_std={"joint_vel": 0.5}, export=False, out_dir=str(tmp_path / "q"))
    env = player._make_env(cfg, quieter, 2, "cpu", 0, time_out=True)
    assert env.cfg.sensor_noise_std.joint_vel == 0.5 and env.cfg.sensor_noise_std.joint_pos == 0.005
    res = player.run(student / "model_4.pt", quieter)
    assert res["sensor_overrides"]["sensor_noise_std"]["joint_vel"] == 0.5
    assert (
        player.run(
            student / "model_4.pt",
            player.PlayConfig(episodes=1, tolerance_episodes=0, num_envs=1, out_dir=str(tmp_path / "plain")),
        )["sensor_overrides"]
        == {}
    )
    path, o = sim2sim.parse_args(
        [
            str(tmp_path / "play" / "exported"),
            "episodes=1",
            "tolerance_episodes=0",
            "sensor_noise=true",
            "obs_latency=1",
            f"config={student / 'config.yaml'}",
        ]
    )
    out = sim2sim.run(path, o)
    assert out["sensor_overrides"] == {"sensor_noise": True, "obs_latency": 1} and out["validation"]["episodes"] == 1
    path, o = sim2sim.parse_args(
        [str(path), "episodes=1", "tolerance_episodes=0", "sensor_noise=true", "sensor_noise_std.joint_vel=0.5"]
        + [f"config={student / 'config.yaml'}", f"out_dir={tmp_path / 'mj_q'}"]
    )
    assert sim2sim.run(path, o)["sensor_overrides"]["sensor_noise_std"]["joint_vel"] == 0.5
    # the MuJoCo env reads them: the same reset with and without noise differs in the noisy sensors only
    quiet = sim2sim.MujocoBalanceEnv(sim2sim.env_config(cfg, 1000, True))
    noisy = sim2sim.MujocoBalanceEnv(sim2sim.env_config(cfg, 1000, True, {"sensor_noise": True}), model=quiet.model)
    a, b = quiet.reset(np.random.default_rng(3)), noisy.reset(np.random.default_rng(3))
    assert a.shape == b.shape and not np.allclose(a, b)
    late = dataclasses.replace(opts, sensor_noise=None, export=False, out_dir=str(tmp_path / "late"))
    teacher_cfg = _yaml.safe_load((teacher / "config.yaml").read_text())
    assert player._make_env(teacher_cfg, late, 2, "cpu", 0, time_out=True).paper_actor
    assert player.run(teacher / "model_1.pt", late)["sensor_overrides"] == {"obs_latency": 1}
    noisy = player.PlayConfig(  # the privileged teacher with its sensed terms noisy (task.PAPER_SENSORS)
        episodes=1, tolerance_episodes=0, num_envs=1, sensor_noise=True, out_dir=str(tmp_path / "t")
    )
    assert player._make_env(teacher_cfg, noisy, 2, "cpu", 0, time_out=True).paper_actor
    assert player.run(teacher / "model_1.pt", noisy)["sensor_overrides"] == {"sensor_noise": True}
    with pytest.raises(ConfigError, match="obs_latency=2 is not allowed; allowed: 0, 1"):  # refused by the options
        player.PlayConfig(episodes=1, tolerance_episodes=0, num_envs=1, obs_latency=2, out_dir=str(tmp_path / "t"))
    with pytest.raises(ConfigError, match="sensor_noise='maybe' is not allowed; allowed: true, false"):
        sim2sim.parse_args([str(tmp_path / "play" / "exported"), "sensor_noise=maybe"])


@pytest.mark.parametrize(
    "extra, message",
    [
        ([], "algo=distill needs teacher="),
        (["teacher=<teacher>", "mode=PLS-RP"], "was trained in mode PLS-R, this run is mode=PLS-RP"),
        (["teacher=<deployable>"], "was trained with obs=deployable; a teacher must read the privileged"),
        (["teacher=<late>"], "was trained with env.obs_latency=1; the distillation's teacher reads the current"),
        (["teacher=<student>"], "is not a PPO checkpoint"),
        (
            ["teacher=<teacher>", "gradient_length=3"],
            "gradient_length=3 must divide num_learning_epochs x num_steps_per_env = 16",
        ),
        (["teacher=<teacher>", "loss_type=l1"], "loss_type='l1' is not allowed; allowed: mse, huber"),
        (["teacher=<teacher>", "seeds=[1,2]"], "seed-batched training) trains PPO only"),
        (["teacher=<teacher>", "algo=foo"], "algo='foo' is not allowed; allowed: ppo, distill"),
        (
            ["teacher=<teacher>", "learning_rate_final=0"],
            "learning_rate_final=0 is not allowed; it must be a number > 0",
        ),
        (["teacher=<teacher>", "learning_rate_final=fast"], "learning_rate_final='fast' is not allowed"),
    ],
)
def test_bad_distillation_input_is_one_error(runs, tmp_path, extra, message):
    base, teacher, student = runs
    subst = {"<teacher>": str(teacher), "<student>": str(student)}
    for name, over in {"deployable": "obs=deployable", "late": "env.obs_latency=1"}.items():  # teachers it refuses
        d = subst[f"<{name}>"] = base / f"{name}_teacher"
        if f"teacher=<{name}>" in extra and not d.exists():
            training.main([over, "num_envs=2", "num_steps_per_env=4", "max_iterations=1", "device=cpu", f"run_dir={d}"])
    args = [a for a in STUDENT if not any(a.startswith(e.split("=")[0] + "=") for e in extra)]
    extra = [re.sub(r"<\w+>", lambda m: str(subst[m.group(0)]), e) for e in extra]
    with pytest.raises(UsageError, match=re.escape(message)):
        training.main(args + extra + [f"run_dir={tmp_path / 'bad'}"])


def test_the_learning_rate_decays_linearly_and_resume_keeps_the_schedule(runs, tmp_path):
    """learning_rate_final: linear from learning_rate (iteration 0) to learning_rate_final (the last iteration),
    in the optimizer and in metrics.csv, and a run resumed from the middle goes on along the same line."""
    base, teacher, student = runs
    d = tmp_path / "decay"
    args = STUDENT + [f"teacher={teacher}", "learning_rate=1e-3", "learning_rate_final=1e-4", f"run_dir={d}"]
    training.main(args)
    want = [1e-3 + (1e-4 - 1e-3) * i / 4 for i in range(5)]  # max_iterations=5
    rows = _rows(d / "metrics.csv")
    assert [float(r["learning_rate"]) for r in rows] == pytest.approx(want, rel=1e-5)
    ckpt = torch.load(d / "model_2.pt", weights_only=False)
    assert ckpt["optimizer_state_dict"]["param_groups"][0]["lr"] == pytest.approx(want[3])  # the next iteration's
    # resumed from iteration 2 with a longer run: iterations 3.. follow the line to the new last iteration (the
    # rate is set after the checkpoint's optimizer state is loaded, which carried the old schedule's 3rd rate)
    r = tmp_path / "resumed"
    shutil.copytree(d, r)
    (r / "model_4.pt").unlink()
    training.main([f"resume={r / 'model_2.pt'}", "max_iterations=9"])
    longer = want[:3] + [1e-3 + (1e-4 - 1e-3) * i / 8 for i in range(3, 9)]
    assert [float(x["learning_rate"]) for x in _rows(r / "metrics.csv")] == pytest.approx(longer, rel=1e-5)
    # the default stays constant
    assert {float(x["learning_rate"]) for x in _rows(student / "metrics.csv")} == {1e-3}


def test_learning_rate_final_is_for_distillation_only(tmp_path, cpu):
    with pytest.raises(UsageError, match="learning_rate_final is for train=distill only"):
        training.main(
            [
                "num_envs=2",
                "num_steps_per_env=4",
                "max_iterations=1",
                "device=cpu",
                "+learning_rate_final=1e-4",
                f"run_dir={tmp_path / 'ppo'}",
            ]
        )


def test_a_resumed_run_keeps_the_columns_of_its_metrics_file(tmp_path, cpu):
    """metrics.csv written before a column existed (loss_behavior) gets rows in its own columns on resume."""
    d = tmp_path / "old"
    training.main(["mode=PLS-R", "num_envs=2", "num_steps_per_env=4", "max_iterations=1", "device=cpu", f"run_dir={d}"])
    rows = _rows(d / "metrics.csv")
    old = [c for c in rows[0] if c != "loss_behavior"]
    with open(d / "metrics.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=old, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    training.main([f"resume={d}", "max_iterations=2"])
    with open(d / "metrics.csv", newline="") as f:
        lines = list(csv.reader(f))
    assert lines[0] == old and len(lines) == 3 and all(len(ln) == len(old) for ln in lines)
    assert lines[2][0] == "1"


# ---------------------------------------------------------------------------------------------------- fine-tuning
FINETUNE = [
    "mode=PLS-R",
    "obs=deployable",
    "env.obs_history=2",
    "num_envs=8",
    "num_steps_per_env=8",
    "max_iterations=1",
    "device=cpu",
    "seed=6",
    "schedule=fixed",
    "learning_rate=1e-12",  # the networks stay (to ~1e-9) where they started
    "init_std=0.3",
]


def _mlp(sd):
    return {k: v for k, v in sd.items() if k.startswith("mlp.")}


def test_ppo_fine_tunes_a_student_with_the_teachers_critic(runs, tmp_path):
    """init_actor=<student> init_critic=<teacher>: PPO on the deployable observation starts from the distilled
    student's actor (its normalizer too) and the privileged teacher's critic; the action std is init_std's; the
    config records both checkpoints with their sha256 (control: a run without them starts elsewhere)."""
    base, teacher, student = runs
    d = training.main(FINETUNE + [f"init_actor={student}", f"init_critic={teacher}", f"run_dir={tmp_path / 'ft'}"])
    ckpt = torch.load(d / "model_0.pt", weights_only=False)
    s = torch.load(student / "model_4.pt", weights_only=False)["student_state_dict"]
    t = torch.load(teacher / "model_1.pt", weights_only=False)["critic_state_dict"]
    for own, src in ((ckpt["actor_state_dict"], s), (ckpt["critic_state_dict"], t)):
        for k, v in _mlp(src).items():
            torch.testing.assert_close(own[k], v, rtol=0, atol=1e-6)
    assert torch.allclose(ckpt["actor_state_dict"]["distribution.std_param"], torch.tensor(0.3))
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    assert cfg["init_actor"] == str((student / "model_4.pt").resolve())
    assert cfg["init_critic"] == str((teacher / "model_1.pt").resolve())
    assert cfg["init_actor_sha256"] == sha256(student / "model_4.pt") and len(cfg["init_critic_sha256"]) == 64
    fresh = training.main(FINETUNE + [f"run_dir={tmp_path / 'fresh'}"])
    other = torch.load(fresh / "model_0.pt", weights_only=False)["actor_state_dict"]
    assert not torch.allclose(other["mlp.0.weight"], s["mlp.0.weight"])
    # seed-batched: every seed starts from them
    for r in training.main(FINETUNE + ["seeds=[1,2]", f"init_actor={student}", f"run_dir={tmp_path / 'batch'}"]):
        own = torch.load(r / "model_0.pt", weights_only=False)["actor_state_dict"]
        torch.testing.assert_close(own["mlp.0.weight"], s["mlp.0.weight"], rtol=0, atol=1e-6)
        assert yaml.safe_load((r / "config.yaml").read_text())["init_actor"] == str((student / "model_4.pt").resolve())
    # a resumed fine-tuning continues from its own weights (the checkpoint's), not the init's again
    training.main([f"resume={d}", "max_iterations=2"])
    assert (d / "model_1.pt").exists()


@pytest.mark.parametrize(
    "extra, message",
    [
        (
            ["init_actor=<teacher>"],
            "init_actor <teacher>/model_1.pt does not fit this run's actor: actor.obs_normalizer._mean: saved [1, 60], this config [1, 88]",
        ),
        (["init_critic=<student>"], "init_critic <student>/model_4.pt has no critic (a distilled student)"),
        (["init_actor=<student>", "mode=PLS-RP"], "was trained in mode PLS-R, this run is mode=PLS-RP"),
        (["init_actor=<nowhere>"], "<nowhere>"),
    ],
)
def test_bad_fine_tuning_input_is_one_error(runs, tmp_path, extra, message):
    base, teacher, student = runs
    subst = {
        "<teacher>": str(teacher.resolve()),
        "<student>": str(student.resolve()),
        "<nowhere>": str(tmp_path / "no"),
    }
    sub = lambda x: re.sub(r"<\w+>", lambda m: subst[m.group(0)], x)  # noqa: E731
    args = [a for a in FINETUNE if not any(a.startswith(e.split("=")[0] + "=") for e in extra)]
    with pytest.raises(UsageError, match=re.escape(sub(message))) as e:
        training.main(args + [sub(x) for x in extra] + [f"run_dir={tmp_path / 'bad'}"])
    assert "\n" not in str(e.value)
    assert not (tmp_path / "bad").exists()  # nothing written


def test_init_with_resume_or_distill_is_refused(runs, tmp_path):
    base, teacher, student = runs
    with pytest.raises(UsageError, match="init_actor and init_critic cannot be combined with resume"):
        training.main([f"resume={student}", f"init_actor={student}"])
    with pytest.raises(ConfigError, match=re.escape("init_critic is not allowed with train=distill")):
        training.main(STUDENT + [f"teacher={teacher}", f"init_critic={teacher}", f"run_dir={tmp_path / 'x'}"])
