"""Action mapping (paper §II-C, Table IV action noise): policy actions -> PD joint targets."""

import warp as wp


@wp.kernel
def map_actions(
    actions: wp.array2d(dtype=float),  # (worlds, num_actions) raw policy output
    noise_std: float,  # std of the additive Gaussian action noise (0: off)
    rng: wp.array(dtype=wp.uint32),  # per-world RNG state, advanced in place
    ctrl_joint: wp.array(dtype=int),  # (N,) canonical joint of each controlled joint
    ctrl_action: wp.array(dtype=int),  # (N,) action driving it
    ctrl_weight: wp.array(dtype=float),  # (N,) weight on the driving action's scaled value
    ctrl_scale: wp.array(dtype=float),  # (N,) half range of the driving joint [rad]
    ctrl_mid: wp.array(dtype=float),  # (N,) mid range of the controlled joint [rad]
    held_joint: wp.array(dtype=int),  # canonical joints held at a fixed target
    held_target: wp.array(dtype=float),  # their targets [rad]
    joint_coord: wp.array(dtype=int),  # (23,) local joint_q index of each canonical joint
    joint_lower: wp.array(dtype=float),  # (23,) limits [rad]
    joint_upper: wp.array(dtype=float),
    coords_per_world: int,
    target_q: wp.array(dtype=float),  # Control.joint_target_q (coordinate-sized)
    prev_target: wp.array2d(dtype=float),  # (worlds, N) mapped targets before clamping, for the observation
):
    """a <- clip(a, -1, 1) + N(0, noise_std); controlled joint i: target = mid_i + w_i * a[src_i] * half_src_i
    (free joints: w = 1, src = itself; parallel knee: w = -2, ankle pitch: w = +1, src = the same leg's hip
    pitch, giving hip = ankle = theta, knee = -2 theta, theta = (pi/8)(1 + a)); held joints at their targets;
    every target is clamped to its joint's limits."""
    w = wp.tid()
    state = rng[w]
    num_actions = actions.shape[1]
    # noise is drawn once per action (not per joint), so followers see the same noisy action as their leader
    for k in range(num_actions):
        a = wp.clamp(actions[w, k], -1.0, 1.0)
        if noise_std > 0.0:
            a = a + noise_std * wp.randn(state)
        for i in range(ctrl_joint.shape[0]):
            if ctrl_action[i] == k:
                t = ctrl_mid[i] + ctrl_weight[i] * a * ctrl_scale[i]
                prev_target[w, i] = t
                j = ctrl_joint[i]
                target_q[w * coords_per_world + joint_coord[j]] = wp.clamp(t, joint_lower[j], joint_upper[j])
    for h in range(held_joint.shape[0]):
        j = held_joint[h]
        target_q[w * coords_per_world + joint_coord[j]] = wp.clamp(held_target[h], joint_lower[j], joint_upper[j])
    rng[w] = state
