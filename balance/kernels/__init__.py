"""Warp kernels of the environment, one module per concern; each kernel is a pure function of its arrays with
one thread per world. The observation layout, reason bits and reward terms they follow are :mod:`balance.task`'s
(re-exported here)."""

from .actions import map_actions
from .observations import (
    BOARD_IMU_TERMS,
    DEPLOYABLE_TERMS,
    ROLLER_SENSOR_TERMS,
    TAIL_TERMS,
    compute_deployable_observations,
    compute_observations,
    deployable_frame_size,
    deployable_layout,
    obs_layout,
    paper_actor_observations,
)
from .randomization import randomize_gains, scale_inertia, scale_masses
from .reset import count_steps, episode_bookkeeping, masks_from_done, reset_worlds
from .rewards import PAPER, REFERENCE, TERMS, compute_rewards
from .terminations import REASONS, compute_terminations

__all__ = [
    "map_actions",
    "compute_observations",
    "obs_layout",
    "TAIL_TERMS",
    "compute_deployable_observations",
    "paper_actor_observations",
    "deployable_layout",
    "deployable_frame_size",
    "DEPLOYABLE_TERMS",
    "BOARD_IMU_TERMS",
    "ROLLER_SENSOR_TERMS",
    "randomize_gains",
    "scale_masses",
    "scale_inertia",
    "count_steps",
    "episode_bookkeeping",
    "masks_from_done",
    "reset_worlds",
    "compute_rewards",
    "TERMS",
    "PAPER",
    "REFERENCE",
    "compute_terminations",
    "REASONS",
]
