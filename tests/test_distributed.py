"""Data-parallel training under torchrun, proven on the CPU with two processes over gloo (the code path NCCL takes
on GPUs): the ranks' parameters stay identical, one update equals the single-process update of both ranks' batches,
the observation normalizers merge both ranks' rollouts, the ranks draw different worlds, rank 0 logs the episodes
of both, a stop reaches both after the same iteration; ``train.py`` under torchrun trains, writes from rank 0
alone, stops on a SIGTERM to the launcher with a checkpoint and resumes. Plus the plumbing, in one process."""

import contextlib
import copy
import csv
import io
import os
import re
import shutil
import signal
import subprocess
import sys
import threading
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from balance import distributed as D
from balance import training

ROOT = Path(__file__).resolve().parents[1]
UPDATES = ["rsl_rl", "graph"]  # graph: the sync-free update on the CPU


def _env() -> dict:
    """This process's environment for a launch, without torchrun's variables, with this checkout first on the path."""
    env = {k: v for k, v in os.environ.items() if k not in ("RANK", "LOCAL_RANK", "WORLD_SIZE", "LOCAL_WORLD_SIZE")}
    return dict(env, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")


def _torchrun(*args) -> list[str]:
    return [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", *map(str, args)]


# ---------------------------------------------------------------------------------------------------- plumbing
def test_single_process_defaults():
    info = D.dist_info({})
    assert (info.rank, info.local_rank, info.world_size) == (0, 0, 1)
    assert not info.distributed and info.is_main
    assert D.rank_device(info, None, 0) is None  # unchanged: the usual device resolution applies
    assert D.rank_seed(42, info) == 42
    assert D.resume_command(info, "runs/x") == "python train.py resume=runs/x"
    D.setup(info, "cpu")  # nothing to join
    assert not D.active() and D.from_rank0(("a", 1)) == ("a", 1)
    t = torch.ones(3)
    assert D.sum_over_ranks(t) is t and torch.equal(t, torch.ones(3))


def test_torchrun_ranks_get_their_device_and_seed():
    for rank in range(4):
        info = D.dist_info({"RANK": str(rank), "LOCAL_RANK": str(rank % 2), "WORLD_SIZE": "4", "LOCAL_WORLD_SIZE": "2"})
        assert info.distributed and info.is_main == (rank == 0)
        assert D.rank_device(info, None, cuda_count=2) == f"cuda:{rank % 2}"
        assert D.rank_device(info, "cuda", cuda_count=2) == f"cuda:{rank % 2}"
        assert D.rank_device(info, "cpu", cuda_count=2) == "cpu"  # every rank on the CPU (gloo)
        assert D.rank_device(info, None, cuda_count=0) is None  # no GPU: the CPU fallback with its warning
        assert D.rank_seed(42, info) == 42 + rank
    assert (D.backend("cuda:1"), D.backend("cpu")) == ("nccl", "gloo")
    one_node = D.dist_info({"RANK": "0", "LOCAL_RANK": "0", "WORLD_SIZE": "2"})
    assert D.resume_command(one_node, "r") == "torchrun --standalone --nproc_per_node=2 train.py resume=r"
    assert D.resume_command(info, "r").endswith("--nproc_per_node=2 train.py resume=r")
    assert "--rdzv" in D.resume_command(info, "r")


def test_bad_torchrun_settings_are_one_clear_error(monkeypatch):
    with pytest.raises(ValueError, match="RANK=3, LOCAL_RANK=0, WORLD_SIZE=2"):
        D.dist_info({"RANK": "3", "LOCAL_RANK": "0", "WORLD_SIZE": "2"})
    with pytest.raises(ValueError, match="WORLD_SIZE='x' is not an integer"):
        D.dist_info({"WORLD_SIZE": "x"})
    info = D.dist_info({"RANK": "1", "LOCAL_RANK": "1", "WORLD_SIZE": "2"})
    with pytest.raises(ValueError, match="cannot be used with torchrun: rank 1 runs on cuda:1"):
        D.rank_device(info, "cuda:0", cuda_count=2)
    with pytest.raises(ValueError, match="needs 2 GPUs; this host has 1"):
        D.rank_device(info, None, cuda_count=1)
    with pytest.raises(ValueError, match=r"'cuda:0' does not match LOCAL_RANK=1 \(cuda:1\)"):
        D.setup(info, "cuda:0")
    # train.py under torchrun: the same as one error line (UsageError), before any env is built
    for k, v in {"RANK": "1", "LOCAL_RANK": "1", "WORLD_SIZE": "2"}.items():
        monkeypatch.setenv(k, v)
    with pytest.raises(training.UsageError, match="cannot be used with torchrun"):
        training.main(["num_envs=2", "device=cuda:0"])
    with pytest.raises(training.UsageError, match=r"seeds=\[\.\.\.\] .* cannot be combined with torchrun"):
        training.main(["num_envs=2", "seeds=[1,2]"])


def test_setup_in_one_process_sets_nothing(monkeypatch):
    monkeypatch.delenv("NCCL_NVLS_ENABLE", raising=False)
    D.setup(D.DistInfo(), "cuda:0")  # single process: nothing set
    assert "NCCL_NVLS_ENABLE" not in os.environ


# ---------------------------------------------------------------------------------------------------- two ranks
@pytest.fixture(scope="module")
def ranks(tmp_path_factory):
    """Two ranks of tests/_two_ranks.py (what each records: its docstring); returns (OUT, [rank 0's, rank 1's])."""
    out = tmp_path_factory.mktemp("two_ranks")
    r = subprocess.run(
        _torchrun(ROOT / "tests" / "_two_ranks.py", out),
        env=_env(),
        cwd=out,
        capture_output=True,
        text=True,
        timeout=300,  # a rank left waiting in a collective would wait for gloo's 30 minutes
    )
    assert r.returncode == 0, (r.stdout[-3000:], r.stderr[-3000:])
    return out, [torch.load(out / f"rank{k}.pt", weights_only=False) for k in range(2)]


MODELS = ("actor_state_dict", "critic_state_dict")


def _tensors(state: dict):
    """The actor's and critic's tensors (normalizers included) and the optimizer's, by name."""
    for m in MODELS:
        yield from ((f"{m}.{n}", t) for n, t in state[m].items())
    for i, s in state["optimizer_state_dict"]["state"].items():
        yield from ((f"optimizer.{i}.{n}", t) for n, t in s.items())


def test_the_ranks_draw_different_worlds(ranks):
    _, (r0, r1) = ranks
    assert (r0["seed"], r1["seed"]) == (3, 4)  # seed + rank
    for group in r0["first_obs"].keys():
        assert not torch.allclose(r0["first_obs"][group], r1["first_obs"][group]), group
    for u in UPDATES:
        for a, b in zip(r0["updates"][u], r1["updates"][u]):
            assert not torch.allclose(a["batch"]["obs"]["policy"], b["batch"]["obs"]["policy"])
            assert not torch.allclose(a["batch"]["returns"], b["batch"]["returns"])


@pytest.mark.parametrize("update", UPDATES)
def test_actor_and_critic_are_identical_on_both_ranks_after_every_update(ranks, update):
    _, (r0, r1) = ranks
    assert len(r0["updates"][update]) == len(r1["updates"][update]) == 2
    for k, (a, b) in enumerate(zip(r0["updates"][update], r1["updates"][update])):
        for when in ("state", "after"):  # before: rank 0's, broadcast when learn() starts (rank 1 drew its own)
            x, y = dict(_tensors(a[when])), dict(_tensors(b[when]))
            assert x.keys() == y.keys() and x
            differ = [n for n in x if not torch.equal(x[n], y[n])]
            assert not differ, (update, k, when, differ[:5])
        assert a["lr_after"] == b["lr_after"]


def test_the_observation_normalizers_merge_both_ranks_rollouts(ranks):
    """Identical on both ranks (above), and the statistics of both ranks' observations: after the first update
    (from an empty normalizer) the mean and variance of the two batches together; counts grow by both batches."""
    _, (r0, r1) = ranks
    for u in UPDATES:
        first = r0["updates"][u][0]
        groups = first["cfg"]["obs_groups"]
        for m, model in (("actor_state_dict", "actor"), ("critic_state_dict", "critic")):
            both = torch.cat(
                [
                    torch.cat([r["updates"][u][0]["batch"]["obs"][g] for g in groups[model]], dim=-1).flatten(0, 1)
                    for r in (r0, r1)
                ]
            )
            norm = first["after"][m]
            torch.testing.assert_close(norm["obs_normalizer._mean"][0], both.mean(0), rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(
                norm["obs_normalizer._var"][0], both.var(0, unbiased=False), rtol=1e-4, atol=1e-5
            )
            for k, rec in enumerate(r0["updates"][u]):
                assert int(rec["after"][m]["obs_normalizer.count"]) == (k + 1) * both.shape[0]


def _single_process_update(a: dict, b: dict, monkeypatch) -> tuple[dict, dict, float]:
    """The update of rank 0's algorithm on both ranks' batches as one batch of 2 x num_envs worlds, in this
    process, drawing the mini-batches the two ranks drew (mini-batch i = rank 0's i-th and rank 1's i-th)."""
    from rsl_rl.utils import resolve_callable

    cfg = copy.deepcopy(a["cfg"])
    cfg["multi_gpu"] = None
    ba, bb = a["batch"], b["batch"]
    steps, n = ba["actions"].shape[:2]
    obs = torch.cat([ba["obs"], bb["obs"]], dim=1)
    env = SimpleNamespace(num_envs=2 * n, num_actions=ba["actions"].shape[-1])
    with contextlib.redirect_stdout(io.StringIO()):
        alg = resolve_callable(cfg["algorithm"]["class_name"]).construct_algorithm(obs[0], env, cfg, "cpu")
    alg.load(copy.deepcopy(a["state"]), None, True)
    alg.learning_rate = a["lr"]
    st = alg.storage
    st.observations = obs
    for key in ("actions", "values", "returns", "actions_log_prob", "advantages"):
        setattr(st, key, torch.cat([ba[key], bb[key]], dim=1))
    st.distribution_params = tuple(
        torch.cat(pq, dim=1) for pq in zip(ba["distribution_params"], bb["distribution_params"])
    )
    mini = cfg["algorithm"]["num_mini_batches"]
    size = steps * n // mini
    perms = []
    for rec in (a, b):
        torch.set_rng_state(rec["rng"])
        perms.append(torch.randperm(mini * size))

    def joint(idx, rank):  # rank's flat index t * n + e -> the joint batch's t * 2n + rank * n + e
        return (idx // n) * 2 * n + rank * n + idx % n

    order = torch.cat([joint(perms[r][i * size : (i + 1) * size], r) for i in range(mini) for r in (0, 1)])
    randperm = torch.randperm

    def drawn(count, **kwargs):
        assert count == order.numel()
        return order.clone()

    monkeypatch.setattr(torch, "randperm", drawn)
    try:
        losses = alg.update()
    finally:
        monkeypatch.setattr(torch, "randperm", randperm)
    return alg.save(), losses, alg.learning_rate


@pytest.mark.parametrize("update", UPDATES)
def test_one_update_is_the_single_process_update_of_both_batches(ranks, update, monkeypatch):
    """The gradients averaged over the ranks are those of the joint mini-batch, the KL of the adaptive schedule
    its mean, the normalizers learn both rollouts: the parameters after each update are, to rounding, those of one
    process updating on the two batches concatenated; its losses are the means of the ranks' losses."""
    _, (r0, r1) = ranks
    for a, b in zip(r0["updates"][update], r1["updates"][update]):
        state, losses, lr = _single_process_update(a, b, monkeypatch)
        for m in MODELS:
            for name, t in state[m].items():
                torch.testing.assert_close(t, a["after"][m][name], rtol=1e-5, atol=1e-6, msg=f"{m}.{name}")
        assert lr == pytest.approx(a["lr_after"], rel=1e-6)  # rsl-rl broadcasts it as a float32 tensor
        for k, v in losses.items():
            assert v == pytest.approx((a["losses"][k] + b["losses"][k]) / 2, rel=1e-5, abs=1e-7), k


def _episodes(steps: list) -> tuple[list, list]:
    """Returns and lengths of the episodes that end in ``steps``, counted from the first step (as a new logger)."""
    ret = torch.zeros_like(steps[0]["rewards"])
    length = torch.zeros_like(ret)
    returns, lengths = [], []
    for s in steps:
        ret += s["rewards"]
        length += 1
        done = s["dones"] > 0
        returns += ret[done].tolist()
        lengths += length[done].tolist()
        ret[done], length[done] = 0.0, 0.0
    return returns, lengths


@pytest.mark.parametrize("update", UPDATES)
def test_rank_0_logs_the_episodes_of_both_ranks(ranks, update):
    """metrics.csv (rank 0's) counts both ranks' episodes, failures, time-outs and episode ends per reason, its
    reward terms are means over both ranks' steps, mean reward and length over both ranks' last episodes, its
    losses the means over the ranks, its env steps both ranks'."""
    from balance.env import _LOG_NAMES

    out, recs = ranks
    with open(out / update / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    horizon = recs[0]["updates"][update][0]["batch"]["actions"].shape[0]
    n = recs[0]["updates"][update][0]["batch"]["actions"].shape[1]
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    for it, row in enumerate(rows):
        part = [r["steps"][update][it * horizon : (it + 1) * horizon] for r in recs]
        assert int(row["env_steps"]) == 2 * n * horizon * (it + 1)
        dones = sum(int(s["dones"].sum()) for p in part for s in p)
        time_outs = sum(int(s["time_outs"].sum()) for p in part for s in p)
        assert dones > sum(int(s["dones"].sum()) for s in part[0])  # rank 1 ended episodes too
        assert (int(row["episodes"]), int(row["time_outs"])) == (dones, time_outs)
        assert int(row["failures"]) == dones - time_outs
        logs = torch.stack([s["log"] for p in part for s in p]).double()
        for k, name in enumerate(_LOG_NAMES):
            group, what = name.split("/")
            if group == "Episode_Termination":
                assert int(row[f"ends_{what}"]) == int(logs[:, k].sum()), name
            elif group == "Episode_Reward":
                assert float(row[f"reward_{what}"]) == pytest.approx(float(logs[:, k].mean()), rel=1e-5, abs=1e-6)
        upto = [_episodes(r["steps"][update][: (it + 1) * horizon]) for r in recs]
        returns = [x for ret, _ in upto for x in ret[-100:]]
        lengths = [x for _, ln in upto for x in ln[-100:]]
        assert float(row["mean_reward"]) == pytest.approx(sum(returns) / len(returns), rel=1e-5)
        assert float(row["mean_episode_length"]) == pytest.approx(sum(lengths) / len(lengths), rel=1e-5)
        losses = [r["updates"][update][it]["losses"] for r in recs]
        for col, key in (("loss_value", "value"), ("loss_surrogate", "surrogate"), ("loss_entropy", "entropy")):
            assert float(row[col]) == pytest.approx((losses[0][key] + losses[1][key]) / 2, rel=1e-5), col


def test_a_stop_on_one_rank_stops_both_after_the_same_iteration(ranks):
    """A SIGTERM that reached rank 1 alone during iteration 1, or rank 0 alone past stop_after_s: both ranks
    raise StopTraining after the same iteration, with the same reason (no rank is left waiting in a collective)."""
    _, (r0, r1) = ranks
    assert r0["stopped"] == r1["stopped"] == (1, "SIGTERM")
    assert r0["stopped_budget"] == r1["stopped_budget"] == (0, None)


# ---------------------------------------------------------------------------------------------------- train.py
@pytest.fixture(scope="module")
def tiny(tmp_path_factory, cpu):
    """The tests' tiny single-process run (tests/_tiny_run.py: 4 envs x 8 steps, seed 3, model_0.pt and model_1.pt)."""
    from _tiny_run import tiny_run

    return tiny_run(tmp_path_factory.getbasetemp())


def _until_sigterm(cmd, cwd, line: str):
    """Run ``cmd``; SIGTERM to it (the launcher) once a stdout line matches ``line``. Returns (rc, out, err)."""
    p = subprocess.Popen(cmd, cwd=cwd, env=_env(), text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    err = []
    reader = threading.Thread(target=lambda: err.append(p.stderr.read()))
    reader.start()
    out, sent = [], False
    for ln in p.stdout:
        out.append(ln)
        if not sent and re.match(line, ln):
            p.send_signal(signal.SIGTERM)
            sent = True
    rc = p.wait(timeout=300)
    reader.join()
    return rc, "".join(out), "".join(err)


def test_train_py_under_torchrun_resumes_writes_from_rank_0_alone_and_stops_both_ranks_on_sigterm(
    tiny, tmp_path, capsys
):
    """``torchrun --standalone --nproc_per_node=2 train.py resume=<run>`` on the CPU: two processes over gloo, each
    with 4 worlds of its own (seeds 3 and 4), continue the run from model_1.pt; rank 0 alone writes (one row per
    iteration counting both ranks' steps, one more TensorBoard file, the config with its 2 processes). A SIGTERM
    to the launcher, which forwards it to both ranks, stops both after the same iteration, with rank 0's
    checkpoint and the torchrun command that continues it; a single process continues from that checkpoint."""
    import yaml

    run = tmp_path / "run"
    shutil.copytree(tiny, run)
    rc, out, err = _until_sigterm(
        _torchrun(ROOT / "train.py", f"resume={run}", "max_iterations=400", "save_interval=1000"),
        tmp_path,
        r"^it\s+3/399",
    )
    assert rc != 0  # the launcher's own report of the signal
    assert re.search(r"torchrun: 2 processes of 4 envs over gloo, seeds 3\.\.4", out), (out[-2000:], err[-2000:])
    assert re.search(
        r"\(resumed from model_1\.pt\) \(not an exact continuation: torchrun saves no world state; the worlds "
        r"start from a reset\)",
        out,
    ), out[-2000:]
    m = re.search(
        rf"^stopped after iteration (\d+) \(SIGTERM\); checkpoint .*model_(\d+)\.pt; continue with: "
        rf"torchrun --standalone --nproc_per_node=2 train\.py resume={re.escape(str(run))}$",
        out,
        re.M,
    )
    assert m and m[1] == m[2], (out[-2000:], err[-2000:])
    it = int(m[1])
    assert re.search(rf"^rank 1: stopped after iteration {it}$", out, re.M), out[-2000:]  # not left in a collective
    assert err.count("SIGTERM: stopping at the end of this iteration") == 1  # rank 0 says it
    assert str(ROOT / "balance") not in err and 'train.py", line' not in err  # no traceback of ours
    assert 3 <= it < 399
    assert sorted(int(f.name[6:-3]) for f in run.glob("model_*.pt")) == [0, 1, it]
    rows = [r.split(",") for r in (run / "metrics.csv").read_text().splitlines()[1:]]
    assert [int(r[0]) for r in rows] == list(range(it + 1))
    steps = [int(r[1]) for r in rows]
    assert [b - a for a, b in zip(steps[1:], steps[2:])] == [2 * 4 * 8] * (it - 1)  # both ranks' worlds
    assert len(list(run.glob("events.out.tfevents.*"))) == 2  # the single-process run's and rank 0's
    cfg = yaml.safe_load((run / "config.yaml").read_text())
    assert (cfg["world_size"], cfg["device"], cfg["num_envs"], cfg["seed"]) == (2, "cpu", 4, 3)
    # rank 0's checkpoint goes on in a single process too (from reset worlds: no rank saved its worlds)
    training.main([f"resume={run}", f"max_iterations={it + 2}"])
    assert f"not an exact continuation: state_{it}.pt is not there" in capsys.readouterr().out
    rows = (run / "metrics.csv").read_text().splitlines()[1:]
    assert [int(r.split(",")[0]) for r in rows] == list(range(it + 2))
