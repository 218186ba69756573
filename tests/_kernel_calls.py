"""One launch of an env kernel on host arrays, for the tests that check the kernels against numpy references and
the robot runtime: each kernel's argument list written once, in the order ``balance/kernels`` declares it.

``state`` is ``(body_q (worlds, bodies, 7), body_qd (worlds, bodies, 6), joint_q (worlds, coords), joint_qd
(worlds, dofs), prev_target (worlds, controlled))`` in an env's layout (``tests/test_kernels.random_state``)."""

import numpy as np
import warp as wp

from balance import kernels as K


def _f(a, device):
    return wp.array(np.ascontiguousarray(a, dtype=np.float32), dtype=float, device=device)


def _i(a, device):
    return wp.array(np.asarray(a, dtype=np.int32), dtype=int, device=device)


def _seeds(n, device):
    return wp.array(np.arange(1, n + 1, dtype=np.uint32), dtype=wp.uint32, device=device)


def state_inputs(env, device, state, mode=None) -> list:
    """The arguments both observation kernels start with: the state, the controlled joints of ``mode`` (the env's
    by default) and the per-world sizes."""
    bq, bqd, jq, jqd, prev = state
    lay, mode = env.scene.layout, mode or env.mode
    return [
        _f(jq.reshape(-1), device),
        _f(jqd.reshape(-1), device),
        wp.array(np.asarray(bq, np.float32).reshape(-1, 7), dtype=wp.transform, device=device),
        wp.array(np.asarray(bqd, np.float32).reshape(-1, 6), dtype=wp.spatial_vector, device=device),
        _f(prev, device),
        _i(lay.joint_coord[mode.ctrl_joint], device),
        _i(lay.joint_dof[mode.ctrl_joint], device),
        lay.coords_per_world,
        lay.dofs_per_world,
        lay.bodies_per_world,
    ]


def paper_observations(env, device, state, mode=None) -> np.ndarray:
    """``compute_observations`` (Table III) of ``state``: (worlds, num_obs)."""
    mode = mode or env.mode
    b, n = env.scene.layout.body, len(state[0])
    obs = wp.zeros((n, mode.num_obs), dtype=float, device=device)
    wp.launch(
        K.compute_observations,
        dim=n,
        device=device,
        inputs=state_inputs(env, device, state, mode)
        + [b["torso_link"], b["l_foot_link"], b["r_foot_link"], b["board"], b["roller"], env._ideal],
        outputs=[obs],
    )
    return obs.numpy()


def deployable_observations(
    env,
    device,
    state,
    *,
    board_imu=1,
    roller_sensor=0,
    history=1,
    noise=(0.0,) * 7,
    latency=0,
    reset=None,
    held=None,
    obs=None,
    mode=None,
) -> tuple[np.ndarray, np.ndarray]:
    """``compute_deployable_observations`` of ``state``, every world's noise stream seeded 1, 2, ...; ``held`` /
    ``obs``: the step before's buffers (None: zeros), ``reset``: the worlds that reset (None: all). Returns the new
    (obs, held)."""
    mode = mode or env.mode
    b, n = env.scene.layout.body, len(state[0])
    frame = 3 * mode.num_controlled + 6 + 2 * int(board_imu) + int(roller_sensor)
    held = _f(np.zeros((n, frame)) if held is None else held, device)
    out = _f(np.zeros((n, frame * history)) if obs is None else obs, device)
    wp.launch(
        K.compute_deployable_observations,
        dim=n,
        device=device,
        inputs=state_inputs(env, device, state, mode)
        + [
            b["torso_link"],
            b["board"],
            b["roller"],
            int(board_imu),
            int(roller_sensor),
            _f(noise, device),
            _seeds(n, device),
            latency,
            _i(np.ones(n) if reset is None else reset, device),
            held,
        ],
        outputs=[out],
    )
    return out.numpy(), held.numpy()


def paper_actor_observations(
    device, obs, held, reset, targets: slice, latency=1, noise=None, board_q=None, roller_begin=0
) -> tuple[np.ndarray, np.ndarray]:
    """``paper_actor_observations`` of ``obs`` (worlds, size) with the step before's ``held`` and the worlds that
    reset; ``targets``: the previous targets' entries; ``noise`` (size,) each entry's std (None: exact),
    ``board_q`` (worlds, 7) the board's pose (one body per world; None: identity), ``roller_begin`` the roller
    position's first entry. Returns (actor, held)."""
    worlds, size = np.shape(obs)
    if board_q is None:
        board_q = np.tile([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], (worlds, 1))
    held = _f(held, device)
    actor = wp.zeros((worlds, size), dtype=float, device=device)
    wp.launch(
        K.paper_actor_observations,
        dim=worlds,
        device=device,
        inputs=[
            _f(obs, device),
            wp.array(np.asarray(board_q, np.float32), dtype=wp.transform, device=device),
            1,
            0,
            _f(np.zeros(size) if noise is None else noise, device),
            roller_begin,
            _seeds(worlds, device),
            latency,
            _i(reset, device),
            targets.start,
            targets.stop,
            held,
        ],
        outputs=[actor],
    )
    return actor.numpy(), held.numpy()


#: the fields of a :class:`balance.modes.Mode` that map_actions reads
MAPPING = ("ctrl_joint", "ctrl_action", "ctrl_weight", "ctrl_scale", "ctrl_mid", "held_joint", "held_target")


def map_actions(device, actions, mode, joint_coord, lower, upper, coords, noise_std=0.0, **mapping):
    """``map_actions`` of ``actions`` (worlds, num_actions) onto a layout of ``coords`` coordinates per world with
    the canonical joints at ``joint_coord``; ``mapping`` replaces the mode's ``ctrl_joint``, ``ctrl_action``,
    ``ctrl_weight``, ``ctrl_scale``, ``ctrl_mid``, ``held_joint`` or ``held_target``. Returns (targets (worlds,
    coords), prev_target (worlds, controlled))."""
    n = len(actions)
    m = {k: mapping.get(k, getattr(mode, k)) for k in MAPPING}
    tq = wp.zeros(n * coords, dtype=float, device=device)
    prev = wp.zeros((n, len(m["ctrl_joint"])), dtype=float, device=device)
    wp.launch(
        K.map_actions,
        dim=n,
        device=device,
        inputs=[
            _f(actions, device),
            float(noise_std),
            _seeds(n, device) if noise_std else wp.zeros(n, dtype=wp.uint32, device=device),
            _i(m["ctrl_joint"], device),
            _i(m["ctrl_action"], device),
            _f(m["ctrl_weight"], device),
            _f(m["ctrl_scale"], device),
            _f(m["ctrl_mid"], device),
            _i(m["held_joint"], device),
            _f(m["held_target"], device),
            _i(joint_coord, device),
            _f(lower, device),
            _f(upper, device),
            coords,
        ],
        outputs=[tq, prev],
    )
    return tq.numpy().reshape(n, coords), prev.numpy()
