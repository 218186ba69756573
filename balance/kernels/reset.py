"""Masked resets (reference §8, Table IV initial-state noise): only worlds flagged done, on device, no host sync."""

import warp as wp


@wp.kernel
def masks_from_done(
    done: wp.array(dtype=int),
    articulation_world: wp.array(dtype=int),
    world_mask: wp.array(dtype=wp.bool),  # (worlds + 1,) for SolverMuJoCo.reset; the last entry (world -1) stays off
    articulation_mask: wp.array(dtype=wp.bool),  # (articulations,) for eval_fk
):
    a = wp.tid()
    w = articulation_world[a]
    articulation_mask[a] = done[w] != 0
    if a < done.shape[0]:
        world_mask[a] = done[a] != 0


@wp.kernel
def reset_worlds(
    done: wp.array(dtype=int),
    rng: wp.array(dtype=wp.uint32),
    default_q: wp.array(dtype=float),  # (coords_per_world,) the initial state of one world
    joint_coord: wp.array(dtype=int),  # (23,) local joint_q index of each canonical joint
    joint_dof: wp.array(dtype=int),  # (23,) local joint_qd index
    joint_lower: wp.array(dtype=float),
    joint_upper: wp.array(dtype=float),
    pos_noise: float,  # [rad] joint positions + U(-pos_noise, pos_noise), clamped to the limits
    vel_noise: float,  # [rad/s] joint velocities U(-vel_noise, vel_noise)
    coords_per_world: int,
    dofs_per_world: int,
    ctrl_coord: wp.array(dtype=int),  # (N,) controlled joints' local joint_q index
    joint_q: wp.array(dtype=float),
    joint_qd: wp.array(dtype=float),
    episode_length: wp.array(dtype=int),
    prev_target: wp.array2d(dtype=float),
):
    """Robot, board and roller back to the initial state (zero velocity), then joint noise (Table IV)."""
    w = wp.tid()
    if done[w] == 0:
        return
    state = rng[w]
    for i in range(coords_per_world):
        joint_q[w * coords_per_world + i] = default_q[i]
    for i in range(dofs_per_world):
        joint_qd[w * dofs_per_world + i] = 0.0
    for j in range(joint_coord.shape[0]):
        c = w * coords_per_world + joint_coord[j]
        joint_q[c] = wp.clamp(
            default_q[joint_coord[j]] + wp.randf(state, -pos_noise, pos_noise), joint_lower[j], joint_upper[j]
        )
        joint_qd[w * dofs_per_world + joint_dof[j]] = wp.randf(state, -vel_noise, vel_noise)
    for i in range(ctrl_coord.shape[0]):
        prev_target[w, i] = joint_q[w * coords_per_world + ctrl_coord[i]]
    episode_length[w] = 0
    rng[w] = state


@wp.kernel
def count_steps(episode_length: wp.array(dtype=int)):
    episode_length[wp.tid()] += 1


@wp.kernel
def episode_bookkeeping(
    done: wp.array(dtype=int),
    reason: wp.array(dtype=int),
    reward: wp.array(dtype=float),
    terms: wp.array2d(dtype=float),
    episode_length: wp.array(dtype=int),
    ep_sum: wp.array2d(dtype=float),  # (worlds, 5): running sums of reward and the 4 terms
    last_sum: wp.array2d(dtype=float),  # (worlds, 6): those sums and the length of the last finished episode
    counts: wp.array2d(dtype=int),  # (worlds, 8): per-reason end counts (bit k -> column k) + NaN resets
):
    w = wp.tid()
    ep_sum[w, 0] = ep_sum[w, 0] + reward[w]
    for k in range(4):
        ep_sum[w, k + 1] = ep_sum[w, k + 1] + terms[w, k]
    if done[w] != 0:
        for k in range(5):
            last_sum[w, k] = ep_sum[w, k]
            ep_sum[w, k] = 0.0
        last_sum[w, 5] = float(episode_length[w])
        r = reason[w]
        for k in range(7):
            if (r & (1 << k)) != 0:
                counts[w, k] = counts[w, k] + 1
