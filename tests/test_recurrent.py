"""A recurrent actor (``rnn_type=gru|lstm``: rsl-rl's RNNModel) on the CPU: its config, PPO and distillation
with it (seed-batched too), the evaluation loop clearing each world's memory when its episode ends, play.py's
evaluation and export, MuJoCo C through the exported policy, and one-line errors."""

import copy
import re

import pytest
import torch
import yaml
from _tiny_run import TEACHER, tiny_teacher
from tensordict import TensorDict

from balance import evaluation, player, sim2sim, training
from balance.cli import UsageError
from balance.config import ConfigError

RNN = ["rnn_type=gru", "rnn_hidden_dim=16", "hidden_dims=[32,16]"]
STUDENT = [
    "mode=PLS-R",
    "obs=deployable",
    "train=distill",
    "num_envs=16",
    "num_steps_per_env=8",
    "max_iterations=5",
    "save_interval=2",
    "gradient_length=4",
    "learning_rate=3e-3",
    "device=cpu",
    "seed=5",
    *RNN,
]


@pytest.fixture(scope="module")
def runs(tmp_path_factory, cpu):
    base = tmp_path_factory.mktemp("recurrent")
    teacher = tiny_teacher(tmp_path_factory.getbasetemp())
    student = training.main(STUDENT + [f"teacher={teacher}", f"run_dir={base / 'student'}"])
    return base, teacher, student


# ---------------------------------------------------------------------------------------------------- config
def test_the_actor_model_follows_rnn_type():
    mlp = training.rslrl_config(training.compose(["mode=PLS-R"]), 4096)
    assert mlp["actor"]["class_name"] == "MLPModel" and "rnn_type" not in mlp["actor"]
    cfg = training.compose(["mode=PLS-R", "rnn_type=lstm", "rnn_hidden_dim=64", "rnn_num_layers=2"])
    rc = training.rslrl_config(cfg, 4096)
    assert rc["actor"] == dict(
        mlp["actor"], class_name="RNNModel", rnn_type="lstm", rnn_hidden_dim=64, rnn_num_layers=2
    )
    assert rc["critic"] == mlp["critic"]  # the privileged critic stays an MLP
    from balance.train_config import actor_model

    student = actor_model(training.compose(STUDENT + ["teacher=x"]))  # distill_config's student
    assert student["class_name"] == "RNNModel" and student["rnn_type"] == "gru"


@pytest.mark.parametrize(
    "extra, message",
    [
        (["rnn_type=rnn"], "rnn_type='rnn' is not allowed; allowed: null, gru, lstm"),
        (["rnn_type=gru", "rnn_hidden_dim=0"], "rnn_hidden_dim=0 is not allowed"),
        (["rnn_type=gru", "rnn_num_layers=0"], "rnn_num_layers=0 is not allowed"),
    ],
)
def test_bad_rnn_settings_are_one_error(extra, message):
    with pytest.raises(ConfigError, match=re.escape(message)):
        training.compose(["mode=PLS-R", *extra])


# ---------------------------------------------------------------------------------------------------- the loop
class _EpisodeEnv:
    """A stand-in env for collect_episodes: random observations, world w's episodes last ``lengths[w]`` steps."""

    def __init__(self, lengths, num_obs, num_actions, seed=0):
        self.num_envs, self.device = len(lengths), "cpu"
        self.lengths = torch.tensor(lengths)
        self.episode_length_buf = torch.zeros(self.num_envs, dtype=torch.long)
        self.push_force = torch.zeros(self.num_envs, 3)
        self.g = torch.Generator().manual_seed(seed)
        self.num_obs, self.num_actions = num_obs, num_actions
        self.seen = []  # per step: (observation given to the policy, action it returned)
        self._obs = None

    def _draw(self):
        self._obs = torch.randn(self.num_envs, self.num_obs, generator=self.g)
        return TensorDict({"policy": self._obs}, batch_size=[self.num_envs])

    def reset_all(self):
        self.episode_length_buf.zero_()

    def get_observations(self):
        return self._draw()

    def step(self, action):
        self.seen.append((self._obs.clone(), action.clone()))
        self.episode_length_buf += 1
        dones = self.episode_length_buf >= self.lengths
        self.episode_length_buf[dones] = 0
        extras = {"time_outs": torch.zeros(self.num_envs, dtype=torch.bool)}
        return self._draw(), torch.ones(self.num_envs), dones.float(), extras


@pytest.mark.parametrize("rnn_type", ["gru", "lstm"])
def test_each_episode_starts_with_an_empty_memory(rnn_type):
    """collect_episodes with a recurrent actor: every action equals that of a fresh copy of the actor run over
    that world's episode alone from a zero state (an independent replay per episode)."""
    from rsl_rl.models import RNNModel

    torch.manual_seed(0)
    lengths, n_obs, n_act = [3, 5, 4], 6, 2
    obs0 = TensorDict({"policy": torch.zeros(1, n_obs)}, batch_size=[1])
    actor = RNNModel(obs0, {"actor": ["policy"]}, "actor", n_act, hidden_dims=[8], rnn_type=rnn_type, rnn_hidden_dim=5)
    actor.eval()
    env = _EpisodeEnv(lengths, n_obs, n_act)
    res = evaluation.collect_episodes(env, actor, 6, check_every=1)
    assert sorted(res["length"].tolist()) == sorted([3, 3, 5, 5, 4, 4])
    replayed = 0
    for w, n in enumerate(lengths):
        steps = [(o[w], a[w]) for o, a in env.seen]
        for start in range(0, len(steps) - n + 1, n):
            fresh = copy.deepcopy(actor)
            fresh.reset()
            with torch.inference_mode():
                for o, a in steps[start : start + n]:
                    want = fresh(TensorDict({"policy": o[None]}, batch_size=[1]))[0]
                    assert torch.allclose(a, want, atol=1e-6)
                    replayed += 1
    assert replayed >= sum(2 * n for n in lengths)
    # without the resets the memory would carry over: the second episode's first action differs from a replay
    # that keeps the state, so the test above can fail
    keep = copy.deepcopy(actor)
    keep.reset()
    with torch.inference_mode():
        for o, _ in env.seen[: lengths[0]]:
            keep(TensorDict({"policy": o[0][None]}, batch_size=[1]))
        carried = keep(TensorDict({"policy": env.seen[lengths[0]][0][0][None]}, batch_size=[1]))[0]
    assert not torch.allclose(carried, env.seen[lengths[0]][1][0], atol=1e-4)


def test_reset_memory_leaves_a_feed_forward_policy_alone():
    calls = []

    class Mlp:
        is_recurrent = False

        def reset(self, dones=None):
            calls.append(dones)

    evaluation.reset_memory(Mlp(), torch.ones(2))
    evaluation.reset_memory(lambda obs: obs)
    assert calls == []


# ---------------------------------------------------------------------------------------------------- training
def test_ppo_trains_a_recurrent_actor(tmp_path, cpu):
    d = training.main(
        ["mode=PLS-RP", "num_envs=4", "num_steps_per_env=8", "max_iterations=2", "device=cpu", "seed=3"]
        + RNN
        + [f"run_dir={tmp_path / 'ppo'}"]
    )
    ckpt = torch.load(d / "model_1.pt", weights_only=False)
    sd = ckpt["actor_state_dict"]
    assert sd["rnn.rnn.weight_ih_l0"].shape == (3 * 16, 66)  # GRU gates x the PLS-RP Table III observation
    assert not any(k.startswith("rnn.") for k in ckpt["critic_state_dict"])
    cfg = yaml.safe_load((d / "config.yaml").read_text())
    assert (cfg["rnn_type"], cfg["rnn_hidden_dim"], cfg["rnn_num_layers"]) == ("gru", 16, 1)
    training.main([f"resume={d}", "max_iterations=3"])  # the saved config rebuilds the recurrent actor
    assert (d / "model_2.pt").is_file()


def test_seed_batched_training_takes_a_recurrent_actor(tmp_path, cpu):
    out = training.main(
        ["mode=PLS-RP", "num_envs=4", "num_steps_per_env=8", "max_iterations=1", "device=cpu", "seeds=[1,2]"]
        + RNN
        + [f"run_dir={tmp_path / 'b'}"]
    )
    a, b = (torch.load(d / "model_0.pt", weights_only=False)["actor_state_dict"] for d in out)
    assert "rnn.rnn.weight_hh_l0" in a and not torch.equal(a["rnn.rnn.weight_hh_l0"], b["rnn.rnn.weight_hh_l0"])


def test_a_recurrent_student_learns_the_teachers_actions(runs):
    base, teacher, student = runs
    ckpt = torch.load(student / "model_4.pt", weights_only=False)
    assert ckpt["student_state_dict"]["rnn.rnn.weight_ih_l0"].shape == (3 * 16, 44)  # PLS-R deployable, 1 frame
    assert not any(k.startswith("rnn.") for k in ckpt["teacher_state_dict"])
    import csv

    with open(student / "metrics.csv", newline="") as f:
        loss = [float(r["loss_behavior"]) for r in csv.DictReader(f)]
    print("behavior loss per iteration:", [f"{x:.4f}" for x in loss])
    assert loss[-1] < 0.5 * loss[0]  # backpropagation through time over gradient_length steps works


def test_play_evaluates_and_exports_the_recurrent_student_and_mujoco_runs_it(runs, tmp_path):
    base, teacher, student = runs
    res = player.run(
        student / "model_4.pt",
        player.PlayConfig(episodes=2, tolerance_episodes=1, num_envs=2, export=True, out_dir=str(tmp_path / "play")),
    )
    assert res["validation"]["episodes"] == 2 and res["tolerance"]["episodes"] == 1
    ex = res["export"]
    assert ex["recurrent"] == {
        "type": "gru",
        "hidden_dim": 16,
        "num_layers": 1,
        "state": ["h"],
        "state_shape": [1, "batch", 16],
    }
    assert max(ex["max_abs_error"].values()) < 1e-4
    out = sim2sim.run(
        tmp_path / "play" / "exported",
        sim2sim.Sim2SimConfig(episodes=2, tolerance_episodes=0, config=str(student / "config.yaml")),
    )
    assert out["obs"] == "deployable" and out["validation"]["episodes"] == 2


def test_a_recurrent_teacher_and_an_mlp_init_are_refused(runs, tmp_path):
    base, teacher, student = runs
    rnn_teacher = training.main(TEACHER + RNN + ["max_iterations=1", f"run_dir={base / 'rnn_teacher'}"])
    with pytest.raises(UsageError, match=r"has a recurrent actor \(rnn_type=gru\); a distillation's teacher is an MLP"):
        training.main(STUDENT + [f"teacher={rnn_teacher}", f"run_dir={tmp_path / 'bad'}"])
    with pytest.raises(UsageError, match=r"^init_actor .* does not fit this run's actor"):
        training.main(TEACHER + RNN + [f"init_actor={teacher}", f"run_dir={tmp_path / 'bad2'}"])
    assert not (tmp_path / "bad").exists() and not (tmp_path / "bad2").exists()


def test_the_recordings_clear_the_memory_when_an_episode_ends(runs, tmp_path, monkeypatch):
    """play.py's video and USD rollouts of a recurrent policy: the memory cleared at the start and for every world
    whose episode ended (the untrained student falls within a few steps, so episodes end during the rollout)."""
    from balance import recording

    base, teacher, student = runs
    calls = []

    def spy(policy, dones=None):
        calls.append(None if dones is None else int(dones.sum()))
        evaluation.reset_memory(policy, dones)

    monkeypatch.setattr(recording, "reset_memory", spy)
    opts = player.PlayConfig(
        episodes=0,
        tolerance_episodes=0,
        video=True,
        video_frames=150,
        video_width=64,
        video_height=48,
        record_usd=True,
        usd_frames=150,
        num_envs=2,
        out_dir=str(tmp_path / "rec"),
    )
    res = player.run(student / "model_4.pt", opts)
    assert res["video"]["episodes_ended"] >= 1
    assert calls.count(None) == 2  # the video's rollout and the USD's each start from an empty memory
    assert len(calls) == 2 + 149 + 149 and sum(c for c in calls if c) >= 2
