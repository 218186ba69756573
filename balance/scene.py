"""The simulated scene: Robinion2 on the board over the roller, in N parallel Newton worlds.

One world is built from the committed USD assets with Newton's USD importer (robot, board, roller), replicated
N times with zero spacing (worlds never interact), over one global ground plane, and stepped by
``SolverMuJoCo`` on the mujoco_warp backend with MuJoCo's own contacts. The same code runs on ``cpu`` and
``cuda``.

Two variants (``SceneConfig.board_attach``):

* ``right_foot`` (default): the right foot is welded to the board, as in the reference code that produced the
  paper's numbers; the left foot rests on the board by contact.
* ``none``: a free board; both feet stand on it by contact, as the paper's text describes.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from . import assets
from . import robot_spec as spec
from .config import ConfigError, RobotContacts, SceneConfig  # the settings, their defaults and checks

# mujoco_warp.OverflowType bits that mean lost contacts or constraints (ITERATIONS / LS_ITERATIONS only say the
# solver hit its iteration cap, which is not an error), plus Newton's SOLVER_NCONMAX bit.
_OVERFLOW_SETTINGS = {
    1 << 0: "njmax (constraint rows per world)",
    1 << 1: "njmax (its non-zero budget, njmax_nnz)",
    1 << 2: "nconmax (the broadphase ran out of pair slots)",
    1 << 3: "nconmax (contacts per world)",
    1 << 4: "nconmax (CCD contact buffer)",
    1 << 17: "nconmax (contacts per world)",
}
OVERFLOW_MASK = sum(_OVERFLOW_SETTINGS)

#: The Warp modules (named after their Python modules) whose kernels one scene step runs, compiled together by
#: :func:`preload` before the first launch. Warp compiles a module on its first launch, one after the other; on
#: an empty kernel cache that is most of a first run's start-up. The procedural kernels that mujoco_warp and Newton
#: build per model (``..._locals__...``) cannot be named in advance and still compile on first use.
#: tests/test_env.py checks that this list is exactly the named modules a default env step loads.
PHYSICS_MODULES = (
    "balance.scene",
    "newton._src.geometry.bvh",
    "newton._src.sim.articulation",
    "newton._src.solvers.mujoco.kernels",
    "mujoco_warp._src.constraint",
    "mujoco_warp._src.derivative",
    "mujoco_warp._src.forward",
    "mujoco_warp._src.passive",
    "mujoco_warp._src.set_const",
    "mujoco_warp._src.smooth",
    "mujoco_warp._src.solver",
    "mujoco_warp._src.support",
)


def preload(device, names, max_workers: int | None = None) -> dict:
    """Compile and load the Warp modules ``names`` on ``device`` in parallel (``max_workers`` threads, default one
    per CPU core up to 16); modules already loaded or cached cost a hash each. Returns ``{name: [module hash of
    each variant loaded on the device]}``."""
    import importlib
    import os

    device = wp.get_device(device)
    modules = [wp.get_module(importlib.import_module(n).__name__) for n in names]
    workers = max_workers if max_workers is not None else min(os.cpu_count() or 1, 16)
    wp.force_load(device=device, modules=modules, max_workers=workers)
    return {m.name: [e.module_hash for (ctx, _), e in m.execs.items() if ctx == device.context] for m in modules}


class CapacityError(RuntimeError):
    """A contact or constraint buffer overflowed: contacts would be dropped silently."""


def check_minimum_sizes(cfg: SceneConfig, mj_data) -> None:
    """Refuse ``nconmax`` / ``njmax`` below what MuJoCo Warp requires: Newton's ``SolverMuJoCo`` raises a size
    below the contacts (``ncon``) or constraint rows (``nefc``) of the scene's first ``mj_forward`` (``mj_data``,
    one world in its initial state) to that count, so ``config.yaml`` would not hold what ran."""
    for key, need in (("nconmax", int(mj_data.ncon)), ("njmax", int(mj_data.nefc))):
        if getattr(cfg, key) < need:
            raise ConfigError(
                f"scene.{key}={getattr(cfg, key)} is below MuJoCo Warp's minimum for this scene: the initial state "
                f"has {need} {'contacts' if key == 'nconmax' else 'constraint rows'} per world; use scene.{key}>={need}"
            )


@wp.kernel
def _accumulate_overflow(step_flags: wp.array(dtype=wp.int32), mask: int, acc: wp.array(dtype=wp.int32)):
    w = wp.tid()
    acc[w] = acc[w] | (step_flags[w] & mask)


@wp.kernel
def _flag_contact_saturation(nacon: wp.array(dtype=wp.int32), naconmax: int, acc: wp.array(dtype=wp.int32)):
    """MuJoCo Warp fills one shared contact pool of ``nconmax * worlds`` slots; a full pool means contacts were
    (or may have been) dropped, which its own overflow bits do not always report."""
    w = wp.tid()
    if nacon[0] >= naconmax:
        acc[w] = acc[w] | (1 << 3)


@wp.kernel
def _apply_push(
    body_f: wp.array(dtype=wp.spatial_vector),
    push: wp.array(dtype=wp.vec3),
    coverage: wp.array(dtype=float),
    substep: float,
    substeps: float,
    root_body: int,
    bodies_per_world: int,
):
    """External force at the torso COM (world frame) of each world, re-written before every physics substep.

    ``coverage[w]`` is the part of the control step, from its start, that the push of world ``w`` lasts (1: the
    whole step). Substep ``j`` of ``S`` covers ``[j / S, (j + 1) / S]`` of the step, so it carries the force times
    its covered fraction ``clamp(coverage * S - j, 0, 1)``: the impulse over the step is exactly
    ``push * coverage * control_dt``, also when the push ends inside a substep."""
    w = wp.tid()
    share = wp.clamp(coverage[w] * substeps - substep, 0.0, 1.0)
    body_f[w * bodies_per_world + root_body] = wp.spatial_vector(push[w] * share, wp.vec3(0.0))


@dataclass
class Layout:
    """Per-world index layout (every world is identical; global index = world * stride + local index)."""

    bodies_per_world: int
    coords_per_world: int
    dofs_per_world: int
    shapes_per_world: int
    articulations_per_world: int
    body: dict[str, int] = field(default_factory=dict)  # local body index by link name (+ "board", "roller")
    joint_coord: np.ndarray = None  # (23,) local joint_q index of each canonical joint
    joint_dof: np.ndarray = None  # (23,) local joint_qd index of each canonical joint
    robot_root_coord: int = 0  # local joint_q index of the robot's free joint (pos 3, quat 4)
    robot_root_dof: int = 0
    board_root_coord: int = -1  # -1 when the board is welded to the foot
    roller_root_coord: int = 0
    robot_bodies: np.ndarray = None  # local indices of robot bodies
    foot_bodies: tuple[int, int] = (0, 0)


def _world_builder(cfg: SceneConfig):
    import newton

    w = newton.ModelBuilder()
    newton.solvers.SolverMuJoCo.register_custom_attributes(w)
    w.rigid_gap = cfg.rigid_gap
    w.default_shape_cfg.mu = cfg.friction
    lay = spec.scene_layout(cfg.clearance)
    ident = wp.quat_identity()
    robot = cfg.contents in ("all", "robot")
    if robot:
        pos = lay["robot"] if cfg.contents == "all" else (0.0, 0.0, spec.standing_height() + cfg.clearance)
        w.add_usd(
            assets.asset_path("robinion2.usda"),
            xform=wp.transform(pos, ident),
            floating=True,
            enable_self_collisions=cfg.self_collisions,
        )
        if cfg.robot_contacts == RobotContacts.FEET:
            _feet_only_contacts(w)
    if cfg.contents in ("all", "board_roller"):
        if robot and cfg.board_attach == "right_foot":
            rfoot = w.body_label.index("/Robinion2/r_foot_link")
            w.add_usd(
                assets.asset_path("board.usda"),
                xform=wp.transform(spec.BOARD_IN_RIGHT_FOOT, ident),
                parent_body=rfoot,
                floating=False,
            )
        else:
            w.add_usd(assets.asset_path("board.usda"), xform=wp.transform(lay["board"], ident), floating=True)
    if cfg.contents != "robot":
        w.add_usd(
            assets.asset_path("roller.usda"), xform=wp.transform(lay["roller"], ident), floating=not cfg.roller_fixed
        )
        if cfg.roller_shape == "capsule":
            _roller_as_capsule(w)
    for d in range(len(w.joint_armature)):
        w.joint_armature[d] = 0.0
    for j, jtype in enumerate(w.joint_type):
        if int(jtype) == int(newton.JointType.REVOLUTE):
            w.joint_armature[w.joint_qd_start[j]] = cfg.armature
    return w


def _feet_only_contacts(w) -> None:
    """Take every robot collision shape but the feet's out of collision detection (``scene.robot_contacts=feet``):
    no contact pairs with the ground, the board or the roller. Their shapes stay (the ``body_ground`` termination
    reads their heights from :func:`balance.task.body_ground_shapes`), and so do masses and inertias (set by the
    USD)."""
    import newton

    feet = {f"/Robinion2/{name}/" for name in spec.FOOT_LINKS}
    off = ~int(newton.ShapeFlags.COLLIDE_SHAPES)
    for i, label in enumerate(w.shape_label):
        if label.startswith("/Robinion2/") and not any(label.startswith(f) for f in feet):
            w.shape_flags[i] = int(w.shape_flags[i]) & off


def _roller_as_capsule(w) -> None:
    """Turn the roller's cylinder collision shape into a capsule of the same radius, axis and overall length
    (cylindrical part = length - 2 radius); its mass and inertia (set explicitly by the USD) are unchanged."""
    import newton

    i = w.shape_label.index("/Roller/collision_0")
    if int(w.shape_type[i]) != int(newton.GeoType.CYLINDER):
        raise ValueError(f"the roller's collision shape is {w.shape_type[i]!r}, expected a cylinder")
    r, half = spec.ROLLER.radius, 0.5 * spec.ROLLER.length - spec.ROLLER.radius
    w.shape_type[i] = newton.GeoType.CAPSULE
    w.shape_scale[i] = (r, half, 0.0)
    w.shape_collision_radius[i] = r + half  # bounding sphere (broad phase)


def _find_layout(builder, cfg: SceneConfig) -> Layout:
    import newton

    labels = builder.body_label
    body = {}
    for i, lab in enumerate(labels):
        name = lab.rsplit("/", 1)[-1]
        body[{"Board": "board", "Roller": "roller"}.get(name, name)] = i
    jl = builder.joint_label
    coord, dof = [], []
    for name in spec.JOINT_NAMES if "torso_link" in body else ():
        j = jl.index(f"/Robinion2/joints/{name}")
        coord.append(builder.joint_q_start[j])
        dof.append(builder.joint_qd_start[j])
    free = [j for j, t in enumerate(builder.joint_type) if int(t) == int(newton.JointType.FREE)]
    child = builder.joint_child
    root = {child[j]: j for j in free}

    def root_coord(b):
        return builder.joint_q_start[root[b]] if b in root else -1

    has_robot = "torso_link" in body
    lay = Layout(
        bodies_per_world=builder.body_count,
        coords_per_world=builder.joint_coord_count,
        dofs_per_world=builder.joint_dof_count,
        shapes_per_world=builder.shape_count,
        articulations_per_world=builder.articulation_count,
        body=body,
        joint_coord=np.array(coord, dtype=np.int32),
        joint_dof=np.array(dof, dtype=np.int32),
        robot_root_coord=root_coord(body["torso_link"]) if has_robot else -1,
        robot_root_dof=builder.joint_qd_start[root[body["torso_link"]]] if has_robot else -1,
        board_root_coord=root_coord(body["board"]) if "board" in body else -1,
        roller_root_coord=root_coord(body["roller"]) if "roller" in body else -1,
        robot_bodies=np.array([body[n] for n in spec.LINK_NAMES] if has_robot else [], dtype=np.int32),
        foot_bodies=(body["l_foot_link"], body["r_foot_link"]) if has_robot else (-1, -1),
    )
    return lay


class Scene:
    """N worlds of robot + board + roller, a SolverMuJoCo, two states and a control, and the per-world layout.

    ``step()`` advances one control step (``substeps`` physics steps); ``capture()`` records it as a CUDA graph
    (a Warp CPU graph on CPU) and later ``step()`` calls replay it. ``check_capacity()`` raises
    :class:`CapacityError` if any contact or constraint buffer overflowed since the last check.
    """

    def __init__(
        self,
        cfg: SceneConfig | None = None,
        num_worlds: int = 1,
        device: str | None = None,
        preload_modules: tuple = (),
    ):
        import newton

        self.cfg = cfg = cfg or SceneConfig()
        cfg.validate()
        if num_worlds < 1:
            raise ValueError(f"num_worlds={num_worlds} is not allowed; it must be >= 1")
        self.device = wp.get_device(device)
        #: {module name: [hash per loaded variant]} of what :func:`preload` compiled (PHYSICS_MODULES + the caller's)
        self.preloaded = preload(self.device, PHYSICS_MODULES + tuple(preload_modules))
        self.num_worlds = num_worlds
        world = _world_builder(cfg)
        self.layout = _find_layout(world, cfg)
        b = newton.ModelBuilder()
        newton.solvers.SolverMuJoCo.register_custom_attributes(b)
        b.default_shape_cfg.mu = cfg.friction
        b.rigid_gap = cfg.rigid_gap
        b.replicate(world, num_worlds)
        b.add_ground_plane()
        self.model = model = b.finalize(device=self.device)
        if cfg.roller_inertia_scale != 1.0 and "roller" in self.layout.body:
            k = np.arange(num_worlds) * self.layout.bodies_per_world + self.layout.body["roller"]
            inertia, inv = model.body_inertia.numpy(), model.body_inv_inertia.numpy()
            inertia[k] *= cfg.roller_inertia_scale
            inv[k] /= cfg.roller_inertia_scale
            model.body_inertia.assign(inertia)
            model.body_inv_inertia.assign(inv)
        with warnings.catch_warnings():  # a size Newton would raise is refused below, naming its minimum
            warnings.filterwarnings("ignore", message=r".*Value for (nconmax|njmax) is changed from")
            self.solver = newton.solvers.SolverMuJoCo(
                model,
                solver=cfg.solver,
                integrator=cfg.integrator,
                cone=cfg.cone,
                iterations=cfg.iterations,
                ls_iterations=cfg.ls_iterations,
                enable_multiccd=cfg.multiccd,
                njmax=cfg.njmax,
                nconmax=cfg.nconmax,
                use_mujoco_contacts=True,
            )
        check_minimum_sizes(cfg, self.solver.mj_data)
        self.state_0 = model.state()
        self.state_1 = model.state()
        self.control = model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, self.state_0)
        self.state_1.assign(self.state_0)
        self.physics_dt = cfg.control_dt / cfg.substeps
        if not cfg.solver_warnings:  # read as a compile-time constant: must be set before the first step
            import mujoco_warp as mjw

            opt = self.solver.mjw_model.opt
            opt.warn_overflow = int(opt.warn_overflow) & ~int(
                mjw.OverflowType.ITERATIONS | mjw.OverflowType.LS_ITERATIONS
            )
        self._observables = self.solver.observables({self.solver.ObservableKind.OVERFLOW})
        self.overflow = wp.zeros(num_worlds, dtype=wp.int32, device=self.device)
        self.push_force = wp.zeros(num_worlds, dtype=wp.vec3, device=self.device)  # [N] at the torso COM
        #: part of each control step, from its start, that ``push_force`` acts (1: all of it; see ``_apply_push``)
        self.push_coverage = wp.ones(num_worlds, dtype=float, device=self.device)
        self.graph = None

    # ------------------------------------------------------------------ stepping
    def _simulate(self):
        s0, s1 = self.state_0, self.state_1
        lay = self.layout
        for j in range(self.cfg.substeps):
            if lay.robot_root_coord >= 0:
                wp.launch(
                    _apply_push,
                    dim=self.num_worlds,
                    inputs=[
                        s0.body_f,
                        self.push_force,
                        self.push_coverage,
                        float(j),
                        float(self.cfg.substeps),
                        lay.body["torso_link"],
                        lay.bodies_per_world,
                    ],
                    device=self.device,
                )
            self.solver.step(s0, s1, self.control, None, self.physics_dt, observables=self._observables)
            wp.launch(
                _accumulate_overflow,
                dim=self.num_worlds,
                inputs=[self._observables.overflow, OVERFLOW_MASK, self.overflow],
                device=self.device,
            )
            wp.launch(
                _flag_contact_saturation,
                dim=self.num_worlds,
                inputs=[self.solver.mjw_data.nacon, self.solver.mjw_data.naconmax, self.overflow],
                device=self.device,
            )
            s0, s1 = s1, s0
        if self.cfg.substeps % 2 == 1:
            self.state_0.assign(self.state_1)

    def step(self):
        """Advance one control step (replays the captured graph if there is one)."""
        if self.graph is not None:
            wp.capture_launch(self.graph)
        else:
            self._simulate()

    def capture(self, extra=None):
        """Record ``_simulate`` (and ``extra()``, launched after it) as one graph; returns it."""
        self._simulate()  # warm up: compiles kernels and allocates solver scratch outside the capture
        if extra is not None:
            extra()
        with wp.ScopedCapture(device=self.device) as cap:
            self._simulate()
            if extra is not None:
                extra()
        self.graph = cap.graph
        return self.graph

    def set_gains(self, kp, kd) -> None:
        """PD gains per canonical joint ((23,) or (worlds, 23)) [N m/rad, N m s/rad], published to the solver."""
        import newton

        lay = self.layout
        n = self.num_worlds
        ke = self.model.joint_target_ke.numpy().reshape(n, lay.dofs_per_world)
        kdv = self.model.joint_target_kd.numpy().reshape(n, lay.dofs_per_world)
        ke[:, lay.joint_dof] = np.broadcast_to(np.asarray(kp, dtype=np.float32), (n, len(lay.joint_dof)))
        kdv[:, lay.joint_dof] = np.broadcast_to(np.asarray(kd, dtype=np.float32), (n, len(lay.joint_dof)))
        self.model.joint_target_ke.assign(ke.reshape(-1))
        self.model.joint_target_kd.assign(kdv.reshape(-1))
        self.solver.notify_model_changed(newton.ModelFlags.JOINT_DOF_FORCE_PROPERTIES)

    def contact_depth(self) -> float:
        """Deepest penetration among the active MuJoCo contacts of all worlds [m] (>= 0; host sync)."""
        d = self.solver.mjw_data
        n = int(d.nacon.numpy()[0])
        if n == 0:
            return 0.0
        dist = d.contact.dist.numpy()[:n]
        return float(max(0.0, -dist.min()))

    # ------------------------------------------------------------------ checks
    def check_capacity(self) -> None:
        """Raise :class:`CapacityError` naming the setting to raise if a buffer overflowed (host sync)."""
        flags = self.overflow.numpy()
        bad = np.flatnonzero(flags)
        if len(bad):
            bits = int(np.bitwise_or.reduce(flags[bad]))
            settings = sorted({s for bit, s in _OVERFLOW_SETTINGS.items() if bits & bit})
            self.overflow.zero_()
            raise CapacityError(
                f"physics buffer overflow in {len(bad)} of {self.num_worlds} worlds (flags 0x{bits:x}): raise "
                + " and ".join(f"scene.{s}" for s in settings)
                + f" (now nconmax={self.cfg.nconmax}, njmax={self.cfg.njmax})"
            )

    # ------------------------------------------------------------------ views
    def body_q(self) -> np.ndarray:
        """(worlds, bodies, 7) body poses [px, py, pz, qx, qy, qz, qw] (host copy)."""
        return self.state_0.body_q.numpy().reshape(self.num_worlds, self.layout.bodies_per_world, 7)

    def joint_q(self) -> np.ndarray:
        """(worlds, coords) generalized coordinates (host copy)."""
        return self.state_0.joint_q.numpy().reshape(self.num_worlds, self.layout.coords_per_world)

    def write_state(self, joint_q: np.ndarray, joint_qd: np.ndarray | None = None) -> None:
        """Set the generalized state of every world from host arrays ((worlds, coords), (worlds, dofs)) and
        refresh body poses by forward kinematics (set-up and tests; the env resets on device)."""
        import newton

        self.state_0.joint_q.assign(np.asarray(joint_q, dtype=np.float32).reshape(-1))
        if joint_qd is None:
            self.state_0.joint_qd.zero_()
        else:
            self.state_0.joint_qd.assign(np.asarray(joint_qd, dtype=np.float32).reshape(-1))
        newton.eval_fk(self.model, self.state_0.joint_q, self.state_0.joint_qd, self.state_0)
        self.state_1.assign(self.state_0)
