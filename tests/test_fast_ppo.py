"""ppo_update=sync_free (balance/fast_ppo.py) against rsl-rl's own PPO.update on the same rollout: the same
mini-batches, the same learning-rate schedule decisions (exactly), and losses and weights equal to rounding
(fused vs foreach Adam); end to end through train.py, and checkpoints resume with either update."""

import copy
import csv
import functools

import numpy as np
import pytest
import torch
from _tiny_run import TINY

from balance import fast_ppo, training
from balance.runner import BalanceRunner


def _rollout_alg(env_dir, desired_kl, schedule):
    """A BalanceRunner's rsl-rl PPO (``ppo_update=rsl_rl``, the reference here) with one rollout of a tiny env in
    its storage (returns computed)."""
    from balance import make_env

    cfg = training.compose(
        [
            "mode=PLS-R",
            "num_envs=4",
            "num_steps_per_env=8",
            "num_mini_batches=4",
            f"desired_kl={desired_kl}",
            f"schedule={schedule}",
            "learning_rate=3e-5",
            "ppo_update=rsl_rl",
        ]
    )
    env = make_env(mode="PLS-R", num_envs=4, device="cpu", seed=1)
    torch.manual_seed(0)
    runner = BalanceRunner(env, training.rslrl_config(cfg, 4), log_dir=str(env_dir), device="cpu")
    alg = runner.alg
    alg.train_mode()
    obs = env.get_observations()
    with torch.inference_mode():
        for _ in range(8):
            actions = alg.act(obs)
            obs, rew, dones, extras = env.step(actions)
            alg.process_env_step(obs, rew, dones, extras)
        alg.compute_returns(obs)
    return alg


def _as_sync_free(alg):
    fast = copy.deepcopy(alg)
    fast.__class__ = fast_ppo.SyncFreePPO
    params = list(fast.actor.parameters()) + list(fast.critic.parameters())
    fast.optimizer = torch.optim.Adam(params, lr=alg.learning_rate, fused=True)
    return fast


@pytest.mark.parametrize(
    "desired_kl,schedule", [(0.008, "adaptive"), (10.0, "adaptive"), (1e-9, "adaptive"), (0.008, "fixed")]
)
def test_sync_free_update_matches_rsl_rl(tmp_path, cpu, desired_kl, schedule):
    ref = _rollout_alg(tmp_path, desired_kl, schedule)
    from rsl_rl.algorithms import PPO

    assert type(ref) is PPO  # the reference is rsl-rl's own update, whatever train.py's default is
    fast = _as_sync_free(ref)
    lrs = []  # rsl-rl's learning rate after every mini-batch (it sets it on the optimizer before each step)
    step = ref.optimizer.step

    def logged_step(*a, **k):
        lrs.append(ref.optimizer.param_groups[0]["lr"])
        return step(*a, **k)

    ref.optimizer.step = logged_step
    torch.manual_seed(11)
    loss_ref = ref.update()
    torch.manual_seed(11)
    loss_fast = fast.update()
    assert len(lrs) == 16  # 4 epochs x 4 mini-batches
    if schedule == "fixed":
        assert set(lrs) == {3e-5}
    elif desired_kl == 10.0:
        assert lrs[-1] == 1e-2  # every KL is far below 5: the rate climbs to rsl-rl's cap
    elif desired_kl == 1e-9:
        assert lrs[-1] == 1e-5  # every KL is far above 2e-9: the rate falls to rsl-rl's floor
    else:
        assert len(set(lrs)) > 2, lrs  # a mix of steps up, down and none
    assert fast.learning_rate == ref.learning_rate == lrs[-1]  # the same decisions, the same float64 arithmetic
    assert isinstance(fast.learning_rate, float)
    assert all(isinstance(g["lr"], float) for g in fast.optimizer.param_groups)  # checkpoints stay plain
    for k in ("value", "surrogate", "entropy"):
        assert loss_fast[k] == pytest.approx(loss_ref[k], rel=1e-4, abs=1e-6), k
    for (n, a), b in zip(ref.actor.state_dict().items(), fast.actor.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=n)
    for (n, a), b in zip(ref.critic.state_dict().items(), fast.critic.state_dict().values()):
        torch.testing.assert_close(a, b, rtol=1e-4, atol=1e-6, msg=n)
    moved = max(
        (a - b).abs().max().item()
        for a, b in zip(
            ref.actor.parameters(), _rollout_alg(tmp_path / "fresh", desired_kl, schedule).actor.parameters()
        )
    )
    assert moved > 1e-6  # the update did change the weights (the comparison above is not vacuous)


def test_train_with_the_sync_free_update_and_resume_with_rsl_rl(tmp_path, cpu):
    d = tmp_path / "sf"
    base = [a for a in TINY if not a.startswith("max_iterations=")]
    out = training.main(base + ["max_iterations=2", "ppo_update=sync_free", f"run_dir={d}"])
    ck = torch.load(out / "model_1.pt", weights_only=False)
    assert ck["infos"]["config"]["ppo_update"] == "sync_free"
    assert all(isinstance(g["lr"], float) for g in ck["optimizer_state_dict"]["param_groups"])
    training.main([f"resume={d}", "max_iterations=3", "ppo_update=rsl_rl"])
    with open(d / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert all(float(r["learning_rate"]) > 0 for r in rows)
    # and the other way: a run of rsl-rl's update continued with the sync-free one
    d2 = tmp_path / "rr"
    training.main(base + ["max_iterations=1", f"run_dir={d2}"])
    training.main([f"resume={d2}", "max_iterations=2", "ppo_update=sync_free"])
    with open(d2 / "metrics.csv") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [0, 1]
    # loading an rsl-rl optimizer state keeps the Adam fused (a foreach Adam refuses a tensor lr on CUDA)
    from balance import make_env

    cfg = training.compose(base + ["ppo_update=sync_free"])
    env = make_env(mode=cfg.mode, num_envs=cfg.num_envs, device="cpu", seed=1)
    runner = BalanceRunner(env, training.rslrl_config(cfg, cfg.num_envs), log_dir=str(tmp_path / "l"), device="cpu")
    runner.load(str(d2 / "model_0.pt"), map_location="cpu")
    groups = runner.alg.optimizer.param_groups
    assert all(g["fused"] is True and not g["foreach"] for g in groups)
    steps = [s["step"] for s in runner.alg.optimizer.state.values()]
    assert steps and all(s.dtype == torch.float32 and float(s) == 4.0 for s in steps)  # 4 epochs x 1 mini-batch
    with pytest.raises(
        training.UsageError, match=r"ppo_update='fast' is not allowed; allowed: rsl_rl, sync_free, graph"
    ):
        training.main(base + ["ppo_update=fast", f"run_dir={tmp_path / 'bad'}"])


# ---------------------------------------------------------------------------------------------------- ppo_update=graph
def _synthetic(cls, device, n=64, steps=8):
    """A PPO of class ``cls`` (small actor/critic with normalizers) and a seeded synthetic rollout source."""
    from rsl_rl.models import MLPModel
    from rsl_rl.storage import RolloutStorage
    from tensordict import TensorDict

    gen = torch.Generator().manual_seed(5)

    def obs():
        return TensorDict(
            {"policy": torch.randn(n, 12, generator=gen), "critic": torch.randn(n, 16, generator=gen)}, batch_size=[n]
        ).to(device)

    torch.manual_seed(0)
    o = obs()
    groups = {"actor": ["policy"], "critic": ["critic"]}
    actor = MLPModel(
        o,
        groups,
        "actor",
        4,
        hidden_dims=[32, 16],
        obs_normalization=True,
        distribution_cfg={"class_name": "GaussianDistribution", "init_std": 1.0, "std_type": "scalar"},
    )
    critic = MLPModel(o, groups, "critic", 1, hidden_dims=[32, 16], obs_normalization=True)
    storage = RolloutStorage("rl", n, steps, o, [4], device)
    alg = cls(
        actor.to(device),
        critic.to(device),
        storage,
        num_learning_epochs=2,
        num_mini_batches=4,
        learning_rate=3e-4,
        schedule="adaptive",
        desired_kl=0.01,
        entropy_coef=0.0,
        device=device,
    )
    alg.train_mode()

    def rollout(seed):
        torch.manual_seed(seed)
        x = obs()
        with torch.inference_mode():
            for _ in range(steps):
                alg.act(x)
                x = obs()
                rew = torch.randn(n, generator=gen).to(device)
                alg.process_env_step(
                    x,
                    rew,
                    (torch.rand(n, generator=gen) < 0.05).to(device),
                    {"time_outs": torch.zeros(n, device=device)},
                )
            alg.compute_returns(x)

    return alg, rollout


def _cycles(cls, device, k=3):
    alg, rollout = _synthetic(cls, device)
    out = []
    for c in range(k):
        rollout(100 + c)
        torch.manual_seed(200 + c)
        loss = alg.update()
        out.append(
            (
                loss,
                alg.learning_rate,
                [p.detach().clone() for p in alg.actor.parameters()],
                alg.actor.obs_normalizer._std.clone(),
            )
        )
    return alg, out


def _same(a, b, exact: bool):
    for (la, ra, pa, sa), (lb, rb, pb, sb) in zip(a, b):
        assert ra == rb  # the schedule's decisions, exactly
        for k in la:
            assert la[k] == (lb[k] if exact else pytest.approx(lb[k], rel=1e-4, abs=1e-6)), k
        for x, y in zip(pa + [sa], pb + [sb]):
            if exact:
                assert torch.equal(x, y)
            else:
                torch.testing.assert_close(x, y, rtol=1e-4, atol=1e-6)


def test_graph_update_is_the_sync_free_update_off_cuda(cpu):
    """On the CPU ppo_update=graph is the sync-free update, bit for bit over three rollout/update cycles."""
    _, ref = _cycles(fast_ppo.SyncFreePPO, "cpu")
    alg, got = _cycles(fast_ppo.GraphPPO, "cpu")
    assert alg._graph is None
    _same(ref, got, exact=True)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="CUDA graphs need a CUDA device")
def test_graph_update_matches_the_sync_free_update_on_cuda():
    """On CUDA: the first update eager, the second records the graph, the third replays it; losses, weights, the
    learning rate and the (re-pinned) normalizer buffers equal the eager sync-free update's to rounding."""
    _, ref = _cycles(fast_ppo.SyncFreePPO, "cuda")
    alg, got = _cycles(fast_ppo.GraphPPO, "cuda")
    assert alg._graph is not None
    assert alg.actor.obs_normalizer._std is alg._norm_std[0]  # the recorded tensor, with the new values
    _same(ref, got, exact=False)
    saved = alg.save()["optimizer_state_dict"]["param_groups"]
    assert all(g["lr"] == alg.learning_rate and g["capturable"] is False for g in saved)  # the current rate
    ck = alg.save()
    alg.load(ck, None, True)
    assert alg._graph is None  # recorded anew after a load


def test_bounds_loss_against_a_numpy_reference():
    """rl_games' bounds loss: the squared excess of each mean beyond +-1.1, summed over actions, averaged over
    samples; zero inside the bound, with the gradient pointing back inside."""
    rng = np.random.default_rng(7)
    for _ in range(20):
        mu = rng.normal(0.0, 2.0, size=(int(rng.integers(1, 300)), int(rng.integers(1, 12))))
        excess = np.maximum(np.abs(mu) - 1.1, 0.0)
        want = (excess**2).sum(axis=1).mean()
        x = torch.tensor(mu, requires_grad=True)
        got = fast_ppo.bounds_loss(x)
        assert got.item() == pytest.approx(want, rel=1e-12, abs=1e-15)
        got.backward()
        np.testing.assert_allclose(x.grad.numpy(), 2.0 * np.sign(mu) * excess / len(mu), rtol=1e-12, atol=1e-15)
    assert fast_ppo.bounds_loss(torch.full((5, 3), 1.1)).item() == 0.0


def _means_beyond_the_bound(cls, coef, cycles=3):
    """The synthetic PPO with every action's mean pushed to ~+3 (the actor's last bias), ``cycles`` updates; the
    loss dicts and the mean's bounds loss on fixed observations before and after."""
    alg, rollout = _synthetic(functools.partial(cls, bounds_loss_coef=coef) if coef else cls, "cpu")
    last = [m for m in alg.actor.mlp.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.bias.fill_(3.0)
    probe, losses, before = None, [], None
    for c in range(cycles):
        rollout(300 + c)
        if before is None:
            probe = alg.storage.observations.flatten(0, 1).clone()
            before = fast_ppo.bounds_loss(alg.actor(probe)).item()
        torch.manual_seed(400 + c)
        losses.append(alg.update())
    with torch.no_grad():
        after = fast_ppo.bounds_loss(alg.actor(probe)).item()
    return alg, losses, before, after


def test_the_bounds_loss_pulls_clipped_means_back(cpu):
    """With bounds_loss_coef the update pulls means beyond +-1.1 back (PPO alone leaves them there), logs the term
    as 'bounds', and ppo_update=graph is still the sync-free update bit for bit off CUDA."""
    _, plain, before, after_plain = _means_beyond_the_bound(fast_ppo.SyncFreePPO, 0.0)
    alg, bounded, before_b, after_b = _means_beyond_the_bound(fast_ppo.SyncFreePPO, 1.0)
    assert before == pytest.approx(before_b) and before > 4 * 1.9**2 * 0.9  # 4 actions, ~1.9 beyond the bound
    assert all("bounds" not in x for x in plain) and all(x["bounds"] > 0.0 for x in bounded)
    assert bounded[0]["bounds"] == pytest.approx(before, rel=0.2)  # the update's mean of the term, first update
    # Adam moves each weight by ~lr a step: in 3 updates the means are pulled back, not yet inside
    assert after_b < 0.75 * after_plain and after_plain > 0.9 * before, (before, after_plain, after_b)
    graph, g_losses, _, g_after = _means_beyond_the_bound(fast_ppo.GraphPPO, 1.0)
    assert graph._graph is None and g_losses == bounded and g_after == after_b


def test_train_with_the_bounds_loss_logs_it_and_resumes(tmp_path, cpu):
    """train.py with bounds_loss_coef: the run's config keeps it, metrics.csv's loss_bounds holds the term (NaN in
    a run without it), and a resume goes on with it."""
    d = tmp_path / "b"
    base = [a for a in TINY if not a.startswith("max_iterations=")]
    out = training.main(base + ["max_iterations=1", "bounds_loss_coef=1e-4", f"run_dir={d}"])
    assert torch.load(out / "model_0.pt", weights_only=False)["infos"]["config"]["bounds_loss_coef"] == 1e-4
    training.main([f"resume={d}", "max_iterations=2"])
    with open(d / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1] and all(float(r["loss_bounds"]) >= 0.0 for r in rows)
    plain = training.main(base + ["max_iterations=1", f"run_dir={tmp_path / 'p'}"])
    with open(plain / "metrics.csv") as f:
        assert all(r["loss_bounds"] == "nan" for r in csv.DictReader(f))
