"""Domain randomization (paper Table IV): link masses at start-up, PD gains at every reset of a world; beyond the
paper, the roller's inertia at start-up."""

import warp as wp


@wp.kernel
def scale_masses(
    rng: wp.array(dtype=wp.uint32),
    randomized: wp.array(dtype=int),  # (bodies_per_world,) 1 for bodies whose mass is randomized
    lo: float,
    hi: float,
    bodies_per_world: int,
    body_mass: wp.array(dtype=float),  # in/out
    body_inertia: wp.array(dtype=wp.mat33),  # in/out (scaled with the mass: same shape, denser material)
    body_inv_mass: wp.array(dtype=float),  # out
    body_inv_inertia: wp.array(dtype=wp.mat33),  # out
    scale_out: wp.array2d(dtype=float),  # out (worlds, bodies_per_world): the factor drawn
):
    """mass_b *= U[lo, hi] (and the inertia with it) per world and body, once at start-up."""
    w = wp.tid()
    state = rng[w]
    for i in range(bodies_per_world):
        s = float(1.0)
        if randomized[i] != 0:
            s = wp.randf(state, lo, hi)
        b = w * bodies_per_world + i
        m = body_mass[b] * s
        body_mass[b] = m
        body_inertia[b] = body_inertia[b] * s
        if m > 0.0:
            body_inv_mass[b] = 1.0 / m
            body_inv_inertia[b] = wp.inverse(body_inertia[b])
        scale_out[w, i] = s
    rng[w] = state


@wp.kernel
def scale_inertia(
    rng: wp.array(dtype=wp.uint32),
    body: int,  # local index of the body
    lo: float,
    hi: float,
    bodies_per_world: int,
    body_inertia: wp.array(dtype=wp.mat33),  # in/out
    body_inv_inertia: wp.array(dtype=wp.mat33),  # out
    scale_out: wp.array(dtype=float),  # out (worlds,): the factor drawn
):
    """inertia_body *= U[lo, hi] per world (its mass unchanged), once at start-up."""
    w = wp.tid()
    state = rng[w]
    s = wp.randf(state, lo, hi)
    b = w * bodies_per_world + body
    body_inertia[b] = body_inertia[b] * s
    body_inv_inertia[b] = wp.inverse(body_inertia[b])
    scale_out[w] = s
    rng[w] = state


@wp.kernel
def randomize_gains(
    done: wp.array(dtype=int),  # worlds to re-draw (all of them at start-up)
    rng: wp.array(dtype=wp.uint32),
    base_kp: wp.array(dtype=float),  # (23,) the mode's gains per canonical joint
    base_kd: wp.array(dtype=float),
    kp_lo: float,
    kp_hi: float,
    kd_lo: float,
    kd_hi: float,
    joint_dof: wp.array(dtype=int),  # (23,) local dof index
    dofs_per_world: int,
    target_ke: wp.array(dtype=float),  # Model.joint_target_ke
    target_kd: wp.array(dtype=float),
):
    """kp_j = base_kp_j * U[kp_lo, kp_hi], kd_j = base_kd_j * U[kd_lo, kd_hi], per world and joint."""
    w = wp.tid()
    if done[w] == 0:
        return
    state = rng[w]
    for j in range(joint_dof.shape[0]):
        d = w * dofs_per_world + joint_dof[j]
        target_ke[d] = base_kp[j] * wp.randf(state, kp_lo, kp_hi)
        target_kd[d] = base_kd[j] * wp.randf(state, kd_lo, kd_hi)
    rng[w] = state
