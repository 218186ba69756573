"""BalanceEnv: the paper's task as an rsl-rl 5.5 ``VecEnv`` over N Newton worlds, stepped by Warp kernels.

One control step (``step``) is, on device and (by default) as one captured graph:
count steps -> map actions to PD targets -> physics substeps -> terminations -> rewards -> episode bookkeeping
-> masked reset of finished worlds (state, gains) -> observations. The Python side copies the actions in,
launches the graph and hands fresh torch tensors out; nothing on the hot path syncs with the host.
"""

from __future__ import annotations

import math
from collections.abc import MutableMapping

import numpy as np
import torch
import warp as wp

from . import kernels as K
from . import robot_spec as spec
from . import task
from .config import EnvConfig, draws_roller_inertia  # the settings, their defaults and checks
from .modes import get_mode
from .scene import Scene

#: the env's own Warp modules, compiled with the physics' in one parallel batch (:func:`balance.scene.preload`)
TASK_MODULES = tuple(
    f"balance.kernels.{m}" for m in ("actions", "observations", "randomization", "reset", "rewards", "terminations")
)
OBS = task.OBS
#: the default sensor noise std of the deployable observation (sensor_noise=true; env.sensor_noise_std sets each):
#: joint encoder position [rad], velocity
#: [rad/s], gyro [rad/s], gravity direction [-], board IMU angle [rad], board IMU rate [rad/s], roller range
#: finder [m] (balance.task.SENSOR_NOISE_STD)
SENSOR_NOISE = task.SENSOR_NOISE
#: the longest observation history of the deployable actor (obs_history)
MAX_OBS_HISTORY = task.MAX_OBS_HISTORY


def policy_obs_size(cfg: EnvConfig) -> int:
    """Size of the actor ("policy") observation for a config: 3 N + 24 (Table III) or the deployable
    (3 N + 6, + 2 with the board IMU, + 1 with the roller range finder) x obs_history (:mod:`balance.task`)."""
    return task.policy_obs_size(
        get_mode(cfg.mode).num_controlled, cfg.obs, cfg.board_imu, cfg.roller_sensor, cfg.obs_history
    )


def _torch_device(device: wp.context.Device) -> torch.device:
    return torch.device(f"cuda:{device.ordinal}" if device.is_cuda else "cpu")


from rsl_rl.env import VecEnv  # noqa: E402

#: the entries of extras["log"], in the order of their vector: the last finished episode's total and per-term
#: rewards and its length (``last_sum`` columns), then the episode ends of the step per reason
_LOG_NAMES = (
    ("Episode_Reward/total",)
    + tuple(f"Episode_Reward/{t}" for t in K.TERMS)
    + ("Episode/length_last",)
    + tuple(f"Episode_Termination/{r}" for r in K.REASONS.values())
)


class PackedLog(MutableMapping):
    """``extras["log"]``: named 0-d entries that are views of one device vector, made by one ``torch.cat`` per
    step. rsl-rl reads (and rewrites: it unsqueezes 0-d entries in place) it as the dict of tensors it expects;
    :class:`balance.logger.RunLogger` sums :attr:`vector` on the device instead of keeping a dict per step."""

    __slots__ = ("names", "vector", "_index", "_set")

    def __init__(self, names: tuple[str, ...], vector: torch.Tensor):
        self.names, self.vector = names, vector
        self._index = {n: i for i, n in enumerate(names)}
        self._set = {}  # entries written by a reader

    def __getitem__(self, name: str) -> torch.Tensor:
        return self._set[name] if name in self._set else self.vector[self._index[name]]

    def __setitem__(self, name: str, value) -> None:
        if name not in self._index:
            raise KeyError(f"{name!r} is not an entry of this log")
        self._set[name] = value

    def __delitem__(self, name: str) -> None:
        raise TypeError("the entries of a PackedLog cannot be removed")

    def __iter__(self):
        return iter(self.names)

    def __len__(self) -> int:
        return len(self.names)


class BalanceEnv(VecEnv):
    """rsl-rl ``VecEnv`` (5.5.1): ``get_observations() -> TensorDict``, ``step(a) -> (obs, rew, dones, extras)``
    with auto-reset inside ``step``. Observation groups: ``policy`` for the actor (Table III, 3 N + 24, or the
    deployable on-board-sensor set with ``obs="deployable"``) and ``critic``, the full privileged Table III state."""

    def __init__(self, cfg: EnvConfig, device: str | None = None):
        self.cfg = cfg
        self.mode = get_mode(cfg.mode)
        wp.init()
        self.wp_device = wp.get_device(device or ("cuda:0" if wp.is_cuda_available() else "cpu"))
        self.device = _torch_device(self.wp_device)
        self.scene = Scene(cfg.scene, num_worlds=cfg.num_envs, device=self.wp_device, preload_modules=TASK_MODULES)
        if self.scene.layout.robot_root_coord < 0 or "board" not in self.scene.layout.body:
            raise ValueError("the balance task needs scene.contents='all'")
        self.num_envs = cfg.num_envs
        self.num_actions = self.mode.num_actions
        self.num_obs = policy_obs_size(cfg)
        self.num_privileged_obs = self.mode.num_obs
        self.max_episode_length = cfg.max_episode_length
        self.step_dt = self.scene.cfg.control_dt
        self._build_buffers()
        self._init_randomization()
        self._graph = None
        self._side_stream = None
        self._steps = 0
        if cfg.capture:
            self._capture()  # restores every state it touched, so capturing changes no result
        self.reset_all()  # also clears MuJoCo's warm-start of the capture's warm-up steps

    # ------------------------------------------------------------------ set-up
    def _build_buffers(self):
        d, n, m, lay = self.wp_device, self.num_envs, self.mode, self.scene.layout
        ctrl = m.ctrl_joint
        ints = lambda a: wp.array(np.asarray(a, dtype=np.int32), dtype=int, device=d)  # noqa: E731
        floats = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=float, device=d)  # noqa: E731
        self._m = dict(
            ctrl_joint=ints(ctrl),
            ctrl_action=ints(m.ctrl_action),
            ctrl_weight=floats(m.ctrl_weight),
            ctrl_scale=floats(m.ctrl_scale),
            ctrl_mid=floats(m.ctrl_mid),
            held_joint=ints(m.held_joint),
            held_target=floats(m.held_target),
            ctrl_coord=ints(lay.joint_coord[ctrl]),
            ctrl_dof=ints(lay.joint_dof[ctrl]),
            joint_coord=ints(lay.joint_coord),
            joint_dof=ints(lay.joint_dof),
            lower=floats([j.lower for j in spec.REVOLUTE_JOINTS]),
            upper=floats([j.upper for j in spec.REVOLUTE_JOINTS]),
        )
        kp, kd = m.gains()
        self.base_kp, self.base_kd = floats(kp), floats(kd)
        # robot collision shapes other than the feet, for the "body touches the ground" termination
        shapes = task.body_ground_shapes()
        self._shapes = dict(
            body=ints([lay.body[s[0]] for s in shapes]),
            kind=ints([s[1] for s in shapes]),
            pos=wp.array([s[2] for s in shapes], dtype=wp.vec3, device=d),
            size=wp.array([tuple(map(float, s[3])) for s in shapes], dtype=wp.vec3, device=d),
        )
        b = spec.BOARD
        self._board_center, self._board_half = wp.vec3(*b.com), wp.vec3(*b.half_extents)
        self._ideal = wp.vec3(*spec.IDEAL_LEFT_FOOT_IN_BOARD)
        self.default_q = wp.array(self.scene.model.joint_q.numpy()[: lay.coords_per_world], dtype=float, device=d)
        # per-world RNG streams, seeded from the env seed (or per block of worlds from cfg.seeds)
        seeds, block = ([self.cfg.seed], n) if self.cfg.seeds is None else (self.cfg.seeds, n // len(self.cfg.seeds))
        streams = np.concatenate(
            [np.random.default_rng(s).integers(1, 2**32 - 1, block, dtype=np.uint32) for s in seeds]
        )
        self.rng = wp.array(streams, dtype=wp.uint32, device=d)
        z = lambda *shape, dtype=float: wp.zeros(shape, dtype=dtype, device=d)  # noqa: E731
        self.actions = z(n, self.num_actions)
        self.prev_target = z(n, m.num_controlled)
        self.obs = z(n, self.num_privileged_obs)  # the Table III state (the critic's, and the paper actor's)
        cfg = self.cfg
        self.deployable = cfg.obs == "deployable"
        # obs=paper with latency and/or sensor noise: the actor reads the Table III state of the step before and/or
        # its sensed terms noisy (kernels/observations.py paper_actor_observations), the critic the exact, current one
        self.paper_actor = not self.deployable and (cfg.obs_latency > 0 or cfg.sensor_noise)
        self._prev_targets = self.critic_obs_layout["prev_target"]  # never late (the controller's own)
        self.actor_obs = z(n, self.num_obs) if (self.deployable or self.paper_actor) else self.obs
        frame = (
            task.deployable_frame_size(self.mode.num_controlled, cfg.board_imu, cfg.roller_sensor)
            if self.deployable
            else self.num_obs
        )
        self.held_obs = z(n, frame)  # the last readings (one frame) the latency holds back
        self.sensor_noise = floats(cfg.sensor_noise_std.vector() if cfg.sensor_noise else (0.0,) * len(SENSOR_NOISE))
        self.paper_noise = floats(  # obs=paper: each Table III entry's std (0 without sensor_noise)
            task.noise_vector(task.frame_terms(self.mode.num_controlled), "paper", cfg.sensor_noise_std.to_dict())
            if cfg.sensor_noise and not self.deployable
            else (0.0,) * self.num_privileged_obs
        )
        self.reward = z(n)
        self.terms = z(n, 4)
        self.reason = z(n, dtype=int)
        self.failed = z(n, dtype=int)
        self.done = z(n, dtype=int)
        self.time_out = z(n, dtype=int)
        self.ep_len = z(n, dtype=int)
        self.ep_sum = z(n, 5)
        self.last_sum = z(n, 6)
        self.counts = z(n, 8, dtype=int)
        self.world_mask = wp.zeros(n + 1, dtype=wp.bool, device=d)
        self.art_mask = wp.zeros(self.scene.model.articulation_count, dtype=wp.bool, device=d)
        self.all_worlds = wp.array(np.ones(n, dtype=np.int32), dtype=int, device=d)
        t = wp.to_torch
        self._actions_t, self._obs_t, self._rew_t = t(self.actions), t(self.obs), t(self.reward)
        self._actor_obs_t = t(self.actor_obs)
        self._done_t, self._timeout_t, self._reason_t = t(self.done), t(self.time_out), t(self.reason)
        self._eplen_t, self._last_t, self._terms_t = t(self.ep_len), t(self.last_sum), t(self.terms)
        self.push_force = t(self.scene.push_force)  # (N, 3) [N] at the torso COM, world frame; read every substep
        self.push_coverage = t(self.scene.push_coverage)  # (N,) part of the control step the push lasts (1: all)
        self.episode_length_buf = torch.zeros(n, dtype=torch.long, device=self.device)
        self._reason_bits = torch.tensor(list(K.REASONS), dtype=torch.int32, device=self.device)

    def _init_randomization(self):
        sc, lay, n, d = self.scene, self.scene.layout, self.num_envs, self.wp_device
        model = sc.model
        self.mass_scale = wp.ones((n, lay.bodies_per_world), dtype=float, device=d)
        self.roller_inertia_scale = wp.ones(n, dtype=float, device=d)  # x scene.roller_inertia_scale
        if self.cfg.randomize:
            randomized = np.zeros(lay.bodies_per_world, dtype=np.int32)
            randomized[lay.robot_bodies] = 1
            randomized[lay.body["board"]] = 1
            lo, hi = self.cfg.mass_range
            wp.launch(
                K.scale_masses,
                dim=n,
                device=d,
                inputs=[self.rng, wp.array(randomized, dtype=int, device=d), lo, hi, lay.bodies_per_world],
                outputs=[
                    model.body_mass,
                    model.body_inertia,
                    model.body_inv_mass,
                    model.body_inv_inertia,
                    self.mass_scale,
                ],
            )
            if draws_roller_inertia(self.cfg.roller_inertia_range) and "roller" in lay.body:
                lo, hi = self.cfg.roller_inertia_range
                wp.launch(
                    K.scale_inertia,
                    dim=n,
                    device=d,
                    inputs=[self.rng, lay.body["roller"], lo, hi, lay.bodies_per_world],
                    outputs=[model.body_inertia, model.body_inv_inertia, self.roller_inertia_scale],
                )
            import newton

            sc.solver.notify_model_changed(newton.ModelFlags.BODY_INERTIAL_PROPERTIES)
        self.scene.set_gains(self.mode.gains()[0], self.mode.gains()[1])
        if self.cfg.randomize:
            self._launch_gains(self.all_worlds)

    def _launch_gains(self, mask):
        import newton

        c, lay = self.cfg, self.scene.layout
        wp.launch(
            K.randomize_gains,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[
                mask,
                self.rng,
                self.base_kp,
                self.base_kd,
                c.kp_range[0],
                c.kp_range[1],
                c.kd_range[0],
                c.kd_range[1],
                self._m["joint_dof"],
                lay.dofs_per_world,
            ],
            outputs=[self.scene.model.joint_target_ke, self.scene.model.joint_target_kd],
        )
        self.scene.solver.notify_model_changed(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)

    # ------------------------------------------------------------------ the step, as kernels
    def _launch_actions(self):
        m, lay = self._m, self.scene.layout
        noise = self.cfg.action_noise if self.cfg.randomize else 0.0
        wp.launch(
            K.map_actions,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[
                self.actions,
                noise,
                self.rng,
                m["ctrl_joint"],
                m["ctrl_action"],
                m["ctrl_weight"],
                m["ctrl_scale"],
                m["ctrl_mid"],
                m["held_joint"],
                m["held_target"],
                m["joint_coord"],
                m["lower"],
                m["upper"],
                lay.coords_per_world,
            ],
            outputs=[self.scene.control.joint_target_q, self.prev_target],
        )

    def _launch_post(self):
        c, lay, s = self.cfg, self.scene.layout, self.scene.state_0
        b = lay.body
        wp.launch(
            K.compute_terminations,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[
                s.joint_q,
                s.joint_qd,
                s.body_q,
                self.ep_len,
                c.max_episode_length,
                lay.coords_per_world,
                lay.dofs_per_world,
                lay.bodies_per_world,
                b["torso_link"],
                b["l_foot_link"],
                b["board"],
                self._ideal,
                self._board_center,
                self._board_half,
                self._shapes["body"],
                self._shapes["kind"],
                self._shapes["pos"],
                self._shapes["size"],
                c.torso_min_z,
                c.foot_max_dist,
                math.radians(c.board_max_yaw_deg),
                c.ground_eps,
                int(c.time_out),
            ],
            outputs=[self.reason, self.failed, self.done, self.time_out],
        )
        wp.launch(
            K.compute_rewards,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[
                s.body_q,
                s.body_qd,
                self.failed,
                self.reason,
                lay.bodies_per_world,
                b["torso_link"],
                b["l_foot_link"],
                b["board"],
                self._ideal,
                K.REFERENCE if c.reward == "reference" else K.PAPER,
                c.board_weight,
                c.foot_weight,
                c.foot_penalty,
                c.failure_reward,
            ],
            outputs=[self.reward, self.terms],
        )
        wp.launch(
            K.episode_bookkeeping,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[self.done, self.reason, self.reward, self.terms, self.ep_len],
            outputs=[self.ep_sum, self.last_sum, self.counts],
        )

    def _launch_reset(self, mask):
        import newton

        c, lay, m, sc = self.cfg, self.scene.layout, self._m, self.scene
        wp.launch(
            K.masks_from_done,
            dim=sc.model.articulation_count,
            device=self.wp_device,
            inputs=[mask, sc.model.articulation_world],
            outputs=[self.world_mask, self.art_mask],
        )
        sc.solver.reset(sc.state_0, self.world_mask)
        wp.launch(
            K.reset_worlds,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[
                mask,
                self.rng,
                self.default_q,
                m["joint_coord"],
                m["joint_dof"],
                m["lower"],
                m["upper"],
                c.joint_pos_noise,
                c.joint_vel_noise,
                lay.coords_per_world,
                lay.dofs_per_world,
                m["ctrl_coord"],
            ],
            outputs=[sc.state_0.joint_q, sc.state_0.joint_qd, self.ep_len, self.prev_target],
        )
        if c.randomize:
            self._launch_gains(mask)
        newton.eval_fk(sc.model, sc.state_0.joint_q, sc.state_0.joint_qd, sc.state_0, mask=self.art_mask)

    def _launch_obs(self, reset):
        lay, s, m, b = self.scene.layout, self.scene.state_0, self._m, self.scene.layout.body
        wp.launch(
            K.compute_observations,
            dim=self.num_envs,
            device=self.wp_device,
            inputs=[
                s.joint_q,
                s.joint_qd,
                s.body_q,
                s.body_qd,
                self.prev_target,
                m["ctrl_coord"],
                m["ctrl_dof"],
                lay.coords_per_world,
                lay.dofs_per_world,
                lay.bodies_per_world,
                b["torso_link"],
                b["l_foot_link"],
                b["r_foot_link"],
                b["board"],
                b["roller"],
                self._ideal,
            ],
            outputs=[self.obs],
        )
        if self.deployable:
            wp.launch(
                K.compute_deployable_observations,
                dim=self.num_envs,
                device=self.wp_device,
                inputs=[
                    s.joint_q,
                    s.joint_qd,
                    s.body_q,
                    s.body_qd,
                    self.prev_target,
                    m["ctrl_coord"],
                    m["ctrl_dof"],
                    lay.coords_per_world,
                    lay.dofs_per_world,
                    lay.bodies_per_world,
                    b["torso_link"],
                    b["board"],
                    b["roller"],
                    int(self.cfg.board_imu),
                    int(self.cfg.roller_sensor),
                    self.sensor_noise,
                    self.rng,
                    int(self.cfg.obs_latency),
                    reset,
                    self.held_obs,
                ],
                outputs=[self.actor_obs],
            )
        elif self.paper_actor:
            t = self._prev_targets
            wp.launch(
                K.paper_actor_observations,
                dim=self.num_envs,
                device=self.wp_device,
                inputs=[
                    self.obs,
                    s.body_q,
                    lay.bodies_per_world,
                    b["board"],
                    self.paper_noise,
                    self.critic_obs_layout["roller_pos"].start,
                    self.rng,
                    int(self.cfg.obs_latency),
                    reset,
                    t.start,
                    t.stop,
                    self.held_obs,
                ],
                outputs=[self.actor_obs],
            )

    def _step_body(self):
        wp.launch(K.count_steps, dim=self.num_envs, inputs=[self.ep_len], device=self.wp_device)
        self._launch_actions()
        self.scene._simulate()
        self._launch_post()
        self._launch_reset(self.done)
        self._launch_obs(self.done)

    def _stream(self):
        """Where the env's Warp work runs: Warp's own stream of the device, which is a *blocking* CUDA stream and
        so is ordered with torch's legacy default stream both ways without any event or host sync. Only when torch
        runs on a side stream (``torch.cuda.stream(s)``) does the work move onto that stream. (CUDA cannot capture
        on the legacy default stream, so the graph is always recorded on Warp's stream; it replays on any.)"""
        import contextlib

        if self.wp_device.is_cuda:
            ts = torch.cuda.current_stream(self.device)
            if ts.cuda_stream != 0:
                if self._side_stream is None or self._side_stream._torch_stream != ts:
                    self._side_stream = wp.stream_from_torch(ts)
                return wp.ScopedStream(self._side_stream)
        return contextlib.nullcontext()

    def _capture(self):
        saved = self._snapshot()
        self._step_body()  # warm-up: compile and allocate outside the capture
        with wp.ScopedCapture(device=self.wp_device) as cap:
            self._step_body()
        self._graph = cap.graph
        self._restore(saved)
        wp.synchronize_device(self.wp_device)

    def _snapshot(self) -> list:
        """Copies of every array a step carries to the next (:meth:`_world_arrays`), for :meth:`_restore`."""
        return [(a, a.clone() if isinstance(a, torch.Tensor) else wp.clone(a)) for a in self._world_arrays().values()]

    @staticmethod
    def _restore(saved) -> None:
        """Copy a :meth:`_snapshot` back into the same arrays (a recorded graph keeps their addresses)."""
        for dst, src in saved:
            if isinstance(dst, torch.Tensor):
                dst.copy_(src)
            else:
                wp.copy(dst, src)

    #: the MuJoCo Warp data that carries over from one physics step to the next (the solver's warm start above all)
    SOLVER_STATE = ("qpos", "qvel", "qacc", "qacc_warmstart", "act", "ctrl", "time", "qfrc_applied", "xfrc_applied")

    def _world_arrays(self) -> dict:
        """Every array that a step carries over to the next, by name, each with its worlds along the first axis (a
        multiple of ``num_envs`` rows): the physics state, the solver's warm start, the per-world RNG streams, the
        randomized gains, the action and sensor buffers, the observations and the episode bookkeeping. What is fixed
        at construction (the randomized masses come from the seed) is not here."""
        s, d = self.scene, self.scene.solver.mjw_data
        arrays = {
            "joint_q": s.state_0.joint_q,
            "joint_qd": s.state_0.joint_qd,
            "body_q": s.state_0.body_q,
            "body_qd": s.state_0.body_qd,
            "joint_target_q": s.control.joint_target_q,
            "joint_target_ke": s.model.joint_target_ke,
            "joint_target_kd": s.model.joint_target_kd,
            "push_force": s.push_force,
            "push_coverage": s.push_coverage,
            "rng": self.rng,
            "prev_target": self.prev_target,
            "obs": self.obs,
            "actor_obs": self.actor_obs,
            "held_obs": self.held_obs,
            "ep_len": self.ep_len,
            "ep_sum": self.ep_sum,
            "last_sum": self.last_sum,
            "counts": self.counts,
            "episode_length_buf": self.episode_length_buf,
        }
        arrays.update({f"solver.{k}": getattr(d, k) for k in self.SOLVER_STATE})
        return arrays

    def world_state(self, rows: slice = slice(None)) -> dict[str, np.ndarray]:
        """The state of the worlds ``rows`` (all by default) after the last step, as host arrays (one host sync):
        with :meth:`load_world_state` into an env of the same config, the next steps are those this env would take.
        A resumed training run continues from it exactly (:mod:`balance.runner`)."""
        return {name: _host_rows(a, self.num_envs, rows) for name, a in self._world_arrays().items()}

    def load_world_state(self, state: dict[str, np.ndarray], rows: slice = slice(None)) -> None:
        """Put :meth:`world_state` back into the worlds ``rows``. A state of another config (other arrays or
        shapes) is a ``ValueError`` naming the first difference; nothing is changed then."""
        arrays = self._world_arrays()
        n = self.num_envs
        if set(state) != set(arrays):
            extra, missing = sorted(set(state) - set(arrays)), sorted(set(arrays) - set(state))
            raise ValueError(f"the saved world state has {extra or 'no extra arrays'}, lacks {missing or 'nothing'}")
        staged = []
        for name, a in arrays.items():
            host = _host(a)
            full = host.reshape(n, -1).copy()
            if full[rows].shape != np.shape(state[name]):
                raise ValueError(
                    f"the saved world state's {name} is {list(np.shape(state[name]))}, this env's {list(full[rows].shape)}"
                )
            full[rows] = state[name]
            staged.append((a, full.reshape(host.shape)))
        for a, full in staged:
            if isinstance(a, torch.Tensor):
                a.copy_(torch.from_numpy(full))
            else:
                a.assign(full)
        import newton

        self.scene.solver.notify_model_changed(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)  # the loaded gains

    # ------------------------------------------------------------------ VecEnv API
    def reset_all(self):
        """Reset every world (start of training / evaluation)."""
        with self._stream():
            self._launch_reset(self.all_worlds)
            self._launch_obs(self.all_worlds)
        self.episode_length_buf.zero_()

    def _obs_dict(self):
        from tensordict import TensorDict

        critic = self._obs_t.clone()
        policy = self._actor_obs_t.clone() if self.actor_obs is not self.obs else critic
        return TensorDict({"policy": policy, "critic": critic}, batch_size=[self.num_envs], device=self.device)

    def get_observations(self):
        return self._obs_dict()

    def step(self, actions: torch.Tensor):
        self._actions_t.copy_(actions.reshape(self.num_envs, self.num_actions))
        self._eplen_t.copy_(self.episode_length_buf)
        with self._stream():
            if self._graph is not None:
                wp.capture_launch(self._graph)
            else:
                self._step_body()
        self.episode_length_buf.copy_(self._eplen_t)
        self._steps += 1
        if self.cfg.capacity_check_every and self._steps % self.cfg.capacity_check_every == 0:
            self.scene.check_capacity()
        obs = self._obs_dict()
        dones = self._done_t.clone().to(torch.long)
        extras = {"time_outs": self._timeout_t.clone().to(torch.bool), "log": self.episode_log()}
        return obs, self._rew_t.clone(), dones, extras

    def check_capacity(self) -> None:
        """The scene's buffer-overflow check (:class:`~balance.scene.CapacityError`; one host sync), called at the end
        of every rollout and evaluation besides every ``capacity_check_every`` steps; nothing when that is 0."""
        if self.cfg.capacity_check_every:
            self.scene.check_capacity()

    def episode_log(self, rows: slice = slice(None)) -> PackedLog:
        """``extras["log"]`` of the last step over the worlds ``rows`` (0-d tensors, no host sync): each reward
        term summed over each world's last finished episode (mean over worlds), that episode's length, and the
        number of worlds whose episode ended this step, per reason."""
        ended = (self._reason_t[rows].unsqueeze(1) & self._reason_bits) != 0
        vector = torch.cat([self._last_t[rows].mean(0), ended.sum(0).to(torch.float32)])
        return PackedLog(_LOG_NAMES, vector)

    # ------------------------------------------------------------------ helpers for tools and tests
    def termination_counts(self) -> dict[str, int]:
        """Cumulative number of episode ends per reason since start-up (host sync)."""
        c = self.counts.numpy().sum(0)
        return {name: int(c[k]) for k, name in enumerate(K.REASONS.values())}

    @property
    def obs_layout(self) -> dict[str, slice]:
        """Named slices of the ``policy`` observation (:func:`balance.task.layout`)."""
        c = self.cfg
        return task.layout(self.mode.num_controlled, c.obs, c.board_imu, c.roller_sensor, c.obs_history)

    @property
    def critic_obs_layout(self) -> dict[str, slice]:
        return task.obs_layout(self.mode.num_controlled)

    @property
    def unwrapped(self):
        return self


def _host(a) -> np.ndarray:
    """A Warp array or torch tensor as a host numpy array."""
    return a.cpu().numpy() if isinstance(a, torch.Tensor) else a.numpy()


def _host_rows(a, n: int, rows: slice) -> np.ndarray:
    """The worlds ``rows`` (a slice of ``range(n)``) of an array with its worlds along the first axis, as a host
    array of one row per world; only those worlds leave the device (a seed block's checkpoint copies its own)."""
    lo, hi, step = rows.indices(n)
    per = a.shape[0] // n
    empty = (a.numel() if isinstance(a, torch.Tensor) else a.size) == 0  # e.g. MuJoCo's act: no actuator states
    if step != 1 or empty:
        return _host(a).reshape(n, -1)[rows].copy()
    return _host(a[lo * per : hi * per]).reshape(hi - lo, -1).copy()


def make_env(
    mode: str = EnvConfig.mode, num_envs: int = EnvConfig.num_envs, device: str | None = "cuda:0", **overrides
) -> BalanceEnv:
    """Build the balance env: ``make_env(mode="PLS-R", num_envs=4096, device="cuda:0", reward="reference")``.
    ``device=None`` picks ``cuda:0`` when there is one, else ``cpu``. Overrides are :class:`EnvConfig` fields
    (``scene={...}`` for :class:`balance.scene.SceneConfig`)."""
    cfg = EnvConfig.from_dict({"mode": mode, "num_envs": num_envs, **overrides})
    return BalanceEnv(cfg, device=device)
