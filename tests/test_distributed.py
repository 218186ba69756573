"""torchrun plumbing on the CPU: environment variables -> rank, device, seed, who writes (no NCCL here)."""

import pytest

from balance import distributed as D


def test_single_process_defaults():
    info = D.dist_info({})
    assert (info.rank, info.local_rank, info.world_size) == (0, 0, 1)
    assert not info.distributed and info.is_main
    assert D.rank_device(info, None, 0) is None  # unchanged: the usual device resolution applies
    assert D.rank_seed(42, info) == 42


def test_torchrun_ranks_get_their_gpu_and_seed():
    for rank in range(4):
        info = D.dist_info({"RANK": str(rank), "LOCAL_RANK": str(rank % 2), "WORLD_SIZE": "4"})
        assert info.distributed and info.is_main == (rank == 0)
        assert D.rank_device(info, None, cuda_count=2) == f"cuda:{rank % 2}"
        assert D.rank_device(info, "cuda", cuda_count=2) == f"cuda:{rank % 2}"
        assert D.rank_seed(42, info) == 42 + rank


def test_bad_torchrun_settings_are_one_clear_error():
    with pytest.raises(ValueError, match="RANK=3, LOCAL_RANK=0, WORLD_SIZE=2"):
        D.dist_info({"RANK": "3", "LOCAL_RANK": "0", "WORLD_SIZE": "2"})
    with pytest.raises(ValueError, match="WORLD_SIZE='x' is not an integer"):
        D.dist_info({"WORLD_SIZE": "x"})
    info = D.dist_info({"RANK": "1", "LOCAL_RANK": "1", "WORLD_SIZE": "2"})
    with pytest.raises(ValueError, match="cannot be used with torchrun: rank 1 runs on cuda:1"):
        D.rank_device(info, "cpu", cuda_count=2)
    with pytest.raises(ValueError, match="needs 2 GPUs; this host has 1"):
        D.rank_device(info, None, cuda_count=1)


def test_prepare_keeps_nvls_off(monkeypatch):
    monkeypatch.delenv("NCCL_NVLS_ENABLE", raising=False)
    D.prepare(D.DistInfo())  # single process: nothing set
    import os

    assert "NCCL_NVLS_ENABLE" not in os.environ


def test_train_cli_rejects_a_cpu_device_under_torchrun(tmp_path):
    import subprocess
    import sys

    env = {
        **__import__("os").environ,
        "RANK": "0",
        "LOCAL_RANK": "0",
        "WORLD_SIZE": "2",
        "MASTER_ADDR": "127.0.0.1",
        "MASTER_PORT": "29599",
    }
    r = subprocess.run(
        [sys.executable, "train.py", "num_envs=2", "max_iterations=1", "device=cpu", f"run_dir={tmp_path / 'r'}"],
        capture_output=True,
        text=True,
        env=env,
        cwd=__import__("pathlib").Path(__file__).resolve().parent.parent,
        timeout=300,
    )
    assert r.returncode == 2
    assert "error:" in r.stderr and "cannot be used with torchrun" in r.stderr and "Traceback" not in r.stderr
