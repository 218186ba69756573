"""Data-parallel training under ``torchrun --nproc_per_node=N train.py ...``, one code path for GPUs and the CPU.

Each of the N processes (ranks) builds its own env of ``num_envs`` worlds with seed ``seed + RANK`` on its device:
``cuda:<LOCAL_RANK>``, or the CPU for every rank with ``device=cpu``. :func:`setup` joins the process group over
the device's backend (NCCL for CUDA, gloo for the CPU), which rsl-rl's ``OnPolicyRunner`` would hard-code as NCCL
(:class:`balance.runner.BalanceRunner` calls it instead). Then rsl-rl's PPO (and :class:`balance.fast_ppo.SyncFreePPO`)
broadcasts rank 0's parameters when ``learn`` starts, averages the gradients of every mini-batch over the ranks and,
under the adaptive schedule, the KL divergence, so the parameters stay identical on every rank; the observation
normalizers merge the statistics of every rank's rollout (rsl-rl's ``EmpiricalNormalization`` all-reduces when a
process group exists), so they stay identical too. Advantages are normalized per rank, as rsl-rl does.

:class:`balance.logger.RunLogger` pools each iteration's episode statistics and losses over the ranks and agrees on
stopping (a signal or ``stop_after_s`` on any rank) in one all-reduce, so every rank stops after the same
iteration. Rank 0 alone writes logs, metrics and checkpoints. NVLink multicast stays off (``NCCL_NVLS_ENABLE=0``)
unless the caller set it. ``docs/multi_gpu.md`` is the user's side of this.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass(frozen=True)
class DistInfo:
    rank: int = 0  # global rank (RANK)
    local_rank: int = 0  # rank on this host (LOCAL_RANK): the GPU ordinal
    world_size: int = 1  # processes in all (WORLD_SIZE)
    local_world_size: int = 1  # processes on this host (LOCAL_WORLD_SIZE)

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

    world = get("WORLD_SIZE", 1)
    info = DistInfo(
        rank=get("RANK", 0),
        local_rank=get("LOCAL_RANK", 0),
        world_size=world,
        local_world_size=get("LOCAL_WORLD_SIZE", world),
    )
    if info.world_size < 1 or not 0 <= info.rank < info.world_size or info.local_rank < 0:
        raise ValueError(
            f"inconsistent torchrun environment: RANK={info.rank}, LOCAL_RANK={info.local_rank}, "
            f"WORLD_SIZE={info.world_size}"
        )
    return info


def rank_device(info: DistInfo, device: str | None, cuda_count: int) -> str | None:
    """The device of this rank: ``cpu`` for every rank with ``device=cpu``, else ``cuda:<LOCAL_RANK>`` (another
    explicit device is an error); a single process keeps ``device`` as given."""
    if not info.distributed or device == "cpu":
        return device
    if device in (None, "", "auto") and cuda_count == 0:
        return None  # no GPU here: resolve_device's CPU fallback (and its warning) holds for every rank
    want = f"cuda:{info.local_rank}"
    if device not in (None, "", "auto", "cuda", want):
        raise ValueError(
            f"device={device!r} cannot be used with torchrun: rank {info.rank} runs on {want} "
            "(leave device unset, or device=cpu for every rank on the CPU)"
        )
    if info.local_rank >= cuda_count:
        raise ValueError(f"LOCAL_RANK={info.local_rank} needs {info.local_rank + 1} GPUs; this host has {cuda_count}")
    return want


def rank_seed(seed: int, info: DistInfo) -> int:
    """Each rank explores differently: seed + RANK."""
    return int(seed) + info.rank


def backend(device: str) -> str:
    """The collective backend of a device: NCCL for CUDA, gloo for the CPU."""
    return "nccl" if str(device).startswith("cuda") else "gloo"


def setup(info: DistInfo, device: str) -> None:
    """Join the process group of a torchrun launch over :func:`backend` of ``device`` (once; a group that exists
    is checked against it). On CUDA, ``device`` must be ``cuda:<LOCAL_RANK>``; it becomes the current device, and
    NVLink multicast is off unless the caller set ``NCCL_NVLS_ENABLE``. A single process: nothing."""
    if not info.distributed:
        return
    import torch
    import torch.distributed as dist

    dev = torch.device(device)
    if dev.type == "cuda":
        if dev != torch.device(f"cuda:{info.local_rank}"):
            raise ValueError(f"device {device!r} does not match LOCAL_RANK={info.local_rank} (cuda:{info.local_rank})")
        os.environ.setdefault("NCCL_NVLS_ENABLE", "0")
        torch.cuda.set_device(dev)
    elif dev.type != "cpu":
        raise ValueError(f"device {device!r} has no collective backend here; use cuda:<LOCAL_RANK> or cpu")
    want = backend(device)
    if not dist.is_initialized():
        dist.init_process_group(
            backend=want, rank=info.rank, world_size=info.world_size, device_id=dev if dev.type == "cuda" else None
        )
    elif dist.get_backend() != want:
        raise ValueError(f"the process group runs {dist.get_backend()}; device {device!r} needs {want}")


def active() -> bool:
    """Whether this process is one rank of several (a process group with more than one member exists)."""
    import torch.distributed as dist

    return dist.is_available() and dist.is_initialized() and dist.get_world_size() > 1


def from_rank0(obj):
    """Rank 0's ``obj`` (any picklable value) on every rank; ``obj`` itself in a single process."""
    if not active():
        return obj
    import torch.distributed as dist

    box = [obj]
    dist.broadcast_object_list(box, src=0)
    return box[0]


def sum_over_ranks(tensor):
    """``tensor`` summed over the ranks, in place (on the device of the backend); unchanged in a single process."""
    if active():
        import torch.distributed as dist

        dist.all_reduce(tensor, op=dist.ReduceOp.SUM)
    return tensor


def resume_command(info: DistInfo, run_dir) -> str:
    """The command that continues the run in ``run_dir``: ``python train.py resume=...``, or under torchrun the
    launch with as many processes per node."""
    if not info.distributed:
        return f"python train.py resume={run_dir}"
    if info.local_world_size == info.world_size:
        return f"torchrun --standalone --nproc_per_node={info.world_size} train.py resume={run_dir}"
    launch = f"torchrun <this launch's --nnodes and --rdzv options> --nproc_per_node={info.local_world_size}"
    return f"{launch} train.py resume={run_dir}"


def finish(info: DistInfo) -> None:
    """Wait for every rank (rank 0 may be writing a checkpoint), then leave the process group."""
    if not info.distributed:
        return
    import torch.distributed as dist

    if dist.is_available() and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()
