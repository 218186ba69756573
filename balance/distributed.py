"""Multi-GPU plumbing for ``torchrun --nproc_per_node=N train.py ...`` (rsl-rl's data-parallel PPO over NCCL).

One process per GPU, each with its own env of ``num_envs`` worlds on ``cuda:<LOCAL_RANK>`` and seed
``seed + RANK``; rsl-rl initialises the process group (``WORLD_SIZE > 1``), broadcasts the parameters from rank 0,
all-reduces gradients, the KL and the observation normalizers. Rank 0 alone writes logs, metrics and checkpoints.
NVLink multicast stays off (``NCCL_NVLS_ENABLE=0``) unless the caller set it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0  # global rank (RANK)
    local_rank: int = 0  # rank on this host (LOCAL_RANK): the GPU ordinal
    world_size: int = 1  # processes in all (WORLD_SIZE)

    @property
    def distributed(self) -> bool:
        return self.world_size > 1

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def dist_info(environ=None) -> DistInfo:
    """Read torchrun's environment variables (all absent: a single process)."""
    env = os.environ if environ is None else environ

    def get(name, default):
        v = env.get(name, default)
        try:
            return int(v)
        except (TypeError, ValueError):
            raise ValueError(f"environment variable {name}={v!r} is not an integer") from None

    info = DistInfo(rank=get("RANK", 0), local_rank=get("LOCAL_RANK", 0), world_size=get("WORLD_SIZE", 1))
    if info.world_size < 1 or not 0 <= info.rank < info.world_size or info.local_rank < 0:
        raise ValueError(
            f"inconsistent torchrun environment: RANK={info.rank}, LOCAL_RANK={info.local_rank}, "
            f"WORLD_SIZE={info.world_size}"
        )
    return info


def rank_device(info: DistInfo, device: str | None, cuda_count: int) -> str | None:
    """The device of this rank: ``cuda:<LOCAL_RANK>`` when distributed (an explicit other device is an error)."""
    if not info.distributed:
        return device
    want = f"cuda:{info.local_rank}"
    if device not in (None, "", "auto", "cuda", want):
        raise ValueError(
            f"device={device!r} cannot be used with torchrun: rank {info.rank} runs on {want} (leave device unset)"
        )
    if info.local_rank >= cuda_count:
        raise ValueError(f"LOCAL_RANK={info.local_rank} needs {info.local_rank + 1} GPUs; this host has {cuda_count}")
    return want


def rank_seed(seed: int, info: DistInfo) -> int:
    """Each rank explores differently: seed + RANK."""
    return int(seed) + info.rank


def prepare(info: DistInfo) -> None:
    """Per-process set-up before the env is built: NCCL settings and the current CUDA device."""
    if not info.distributed:
        return
    os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
    import torch

    torch.cuda.set_device(info.local_rank)


def finish(info: DistInfo) -> None:
    """Tear down the process group rsl-rl created (it does not)."""
    if not info.distributed:
        return
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
