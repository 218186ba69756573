"""The balance scene as an MJCF model for MuJoCo's C engine (the ``mujoco`` package), from :mod:`balance.robot_spec`.

The second simulator of the sim-to-sim check (:mod:`balance.sim2sim`). Nothing here is read from the USD assets or
from Newton: bodies, joints, masses, inertias and collision primitives come from the spec, the physics settings from
:class:`balance.scene.SceneConfig`. Where Newton's ``SolverMuJoCo`` makes a choice when it compiles its own MuJoCo
model from the Newton model, this file makes the same one, so both simulators run the same equations:

* **bodies**: one per link, placed at its joint origin (``xyz``, ``rpy``) in the parent link's frame; the grippers
  are bodies without a joint (fixed); masses, centres of mass and the *full* inertia tensors (``fullinertia``) of
  the spec; the torso (and the free board and the roller) carry a free joint.
* **joints**: hinges with the spec's signed axes (in the child frame) and limits; armature ``SceneConfig.armature``;
  limit softness as Newton's default joint limit gains (ke = 1e4, kd = 10) converted the way Newton converts them
  ("force space": scaled by ``dof_invweight0 * (1 - solimp[1])``, then to a ``(timeconst, dampratio)`` solref),
  which needs the compiled model's ``dof_invweight0``: :func:`build_model` compiles twice.
* **PD**: one MuJoCo ``position`` actuator per joint, canonical order (actuator i drives joint ``JOINT_NAMES[i]``),
  ``kp`` and ``kv`` the mode's gains (``Mode.gains()``); ``kv`` is the actuator's velocity gain, integrated
  implicitly by ``implicitfast`` as Newton's ``joint_target_kd`` is. The effort limit clamps the joint's total
  actuator force (``actuatorfrcrange`` on the joint), which is how Newton compiles ``joint_effort_limit``;
  ``effort_limit="actuator"`` puts it on the actuator's ``forcerange`` instead (the same force with one actuator
  per joint).
* **contacts**: boxes, capsules (cylinder part along the link's local axis), a true cylinder roller along x (or,
  with ``roller_shape="capsule"``, a capsule of the same radius and overall length), a box
  board, an infinite ground plane; friction ``SceneConfig.friction`` (sliding; torsional 0.005, rolling 1e-4,
  condim 3, as Newton's defaults); MuJoCo's default solref/solimp; margin 0 and gap ``SceneConfig.rigid_gap``
  (contacts detected that far out, active only on touch), as Newton compiles them. Robot links never collide with
  each other (``self_collisions=False``); with the right foot welded, foot and board do not collide.
* **options**: timestep ``control_dt / substeps``, the solver, integrator, cone, iterations, line-search iterations
  and tolerances of the Newton scene (tolerance 1e-6, Newton's), multi-CCD per ``multiccd``; MuJoCo's auto-reset
  on a bad state is off (the caller checks for non-finite states, as the env's NaN guard does).

:func:`model_ids` indexes a compiled model (bodies, joint addresses, the shapes of the "body on the ground"
termination); :func:`state_from_newton` converts a Newton world's state into its ``qpos`` / ``qvel``.

``python -m balance.mjcf [board_attach=none] [mode=PLS-R] [out=scene.xml]`` writes the XML (it loads in MuJoCo's
``simulate`` viewer); its options are ``key=value``, the fields of :class:`MjcfCommand` (``--help`` lists them).
"""

from __future__ import annotations

import math
import sys
from dataclasses import dataclass, fields
from typing import Optional

import numpy as np

from . import robot_spec as spec
from .config import (
    ConfigError,
    EffortLimit,
    EnvConfig,
    OneOf,
    RobotContacts,
    SceneConfig,
    Settings,
    field_like,
    parse_options,
    setting,
)
from .task import body_ground_shapes

#: Newton's default joint limit gains (``ModelBuilder.JointDofConfig.limit_ke / limit_kd``)
LIMIT_KE = 1.0e4
LIMIT_KD = 10.0
SOLIMP = (0.9, 0.95, 0.001, 0.5, 2.0)  # MuJoCo's default, as Newton compiles it
SOLREF = (0.02, 1.0)
TORSIONAL, ROLLING = 0.005, 0.0001  # Newton's default torsional / rolling friction
TOLERANCE, LS_TOLERANCE = 1e-6, 0.01
CONTENTS = ("all", "robot")  # the scene contents the MJCF model builds
#: the scene's solver and integrator values -> MuJoCo's names
SOLVERS = {"newton": "Newton", "cg": "CG"}
INTEGRATORS = {"euler": "Euler", "rk4": "RK4", "implicit": "implicit", "implicitfast": "implicitfast"}

# contact filter bits: (contype, conaffinity); two geoms touch if (ct1 & ca2) or (ct2 & ca1)
_GROUND = (2, 5)
_ROBOT = (0, 7)
_ROBOT_WELDED_FOOT = (0, 3)  # the right foot welded to the board: everything but the board
_ROBOT_SELF = (8, 15)  # self_collisions=True
_NO_CONTACT = (0, 0)  # robot_contacts=feet: every link but the feet
_BOARD = (4, 3)
_ROLLER = (1, 6)


@dataclass(frozen=True)
class MjcfOptions(Settings):
    """What the MJCF needs to know beyond the spec: the scene settings (defaults and checks of
    :class:`balance.scene.SceneConfig`, one source for both simulators) and the PD gains per canonical joint."""

    board_attach: str = field_like(SceneConfig, "board_attach")
    contents: str = field_like(SceneConfig, "contents")
    roller_fixed: bool = field_like(SceneConfig, "roller_fixed")
    roller_inertia_scale: float = field_like(SceneConfig, "roller_inertia_scale")
    roller_shape: str = field_like(SceneConfig, "roller_shape")
    control_dt: float = field_like(SceneConfig, "control_dt")
    substeps: int = field_like(SceneConfig, "substeps")
    armature: float = field_like(SceneConfig, "armature")
    self_collisions: bool = field_like(SceneConfig, "self_collisions")
    robot_contacts: str = field_like(SceneConfig, "robot_contacts")
    friction: float = field_like(SceneConfig, "friction")
    rigid_gap: float = field_like(SceneConfig, "rigid_gap")
    clearance: float = field_like(SceneConfig, "clearance")
    iterations: int = field_like(SceneConfig, "iterations")
    ls_iterations: int = field_like(SceneConfig, "ls_iterations")
    solver: str = field_like(SceneConfig, "solver")
    integrator: str = field_like(SceneConfig, "integrator")
    cone: str = field_like(SceneConfig, "cone")
    multiccd: bool = field_like(SceneConfig, "multiccd")
    kp: tuple[float, ...] = setting((spec.GAINS.kp_held,) * 23, "[N m/rad] position gain per canonical joint")
    kd: tuple[float, ...] = setting((spec.GAINS.kd_held,) * 23, "[N m s/rad] velocity gain per canonical joint")
    effort_limit: str = setting(
        "joint",
        "joint: actuatorfrcrange on the joint (as Newton compiles it) | actuator: forcerange",
        OneOf(EffortLimit),
    )

    def rules(self) -> None:
        if self.contents not in CONTENTS:
            raise ConfigError(
                f"contents={self.contents!r} is not supported by the MJCF model; allowed: {', '.join(CONTENTS)}"
            )

    @classmethod
    def from_scene(
        cls, scene: dict | SceneConfig | None = None, kp=None, kd=None, effort_limit: str | None = None
    ) -> MjcfOptions:
        """From a :class:`balance.scene.SceneConfig` (or its dict; checked there), gains per canonical joint (None:
        the held gains) and ``effort_limit`` (None: the default). Settings that only size Newton's buffers
        (``nconmax``, ``njmax``) or switch MuJoCo Warp's console notes have no counterpart here."""
        sc = scene if isinstance(scene, SceneConfig) else SceneConfig.from_dict(scene)
        d = {f.name: getattr(sc, f.name) for f in fields(cls) if f.name in SceneConfig.__dataclass_fields__}
        if kp is not None:
            d["kp"] = tuple(float(v) for v in np.broadcast_to(kp, (23,)))
        if kd is not None:
            d["kd"] = tuple(float(v) for v in np.broadcast_to(kd, (23,)))
        if effort_limit is not None:
            d["effort_limit"] = effort_limit
        return cls(**d)

    @property
    def timestep(self) -> float:
        return self.control_dt / self.substeps


def _f(v) -> str:
    return " ".join(repr(float(x)) for x in np.atleast_1d(v))


def _quat_wxyz(q_xyzw) -> np.ndarray:
    x, y, z, w = q_xyzw
    return np.array([w, x, y, z], dtype=np.float64)


# rotation taking a capsule's / cylinder's local z (MuJoCo's axis) onto the spec's local X / Y / Z axis
_AXIS_QUAT = {
    "Z": (1.0, 0.0, 0.0, 0.0),
    "X": (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0),
    "Y": (math.sqrt(0.5), -math.sqrt(0.5), 0.0, 0.0),
}


def _geom_xml(shape: spec.Shape, name: str, contact: tuple[int, int]) -> str:
    ct, ca = contact
    if shape.kind == "box":
        size = _f(0.5 * np.asarray(shape.size))
        return f'<geom name="{name}" type="box" pos="{_f(shape.pos)}" size="{size}" contype="{ct}" conaffinity="{ca}"/>'
    if shape.kind == "capsule":
        r, length = shape.size
        return (
            f'<geom name="{name}" type="capsule" pos="{_f(shape.pos)}" quat="{_f(_AXIS_QUAT[shape.axis])}" '
            f'size="{_f([r, 0.5 * length])}" contype="{ct}" conaffinity="{ca}"/>'
        )
    raise ValueError(f"unknown shape kind {shape.kind!r}; allowed: box, capsule")  # pragma: no cover


def _inertial_xml(mass, com, inertia6) -> str:
    ixx, iyy, izz, ixy, ixz, iyz = inertia6
    return f'<inertial pos="{_f(com)}" mass="{_f(mass)}" fullinertia="{_f([ixx, iyy, izz, ixy, ixz, iyz])}"/>'


def _board_xml(pos, free: bool, ind: str) -> list[str]:
    b = spec.BOARD
    ixx, iyy, izz = b.inertia
    ct, ca = _BOARD
    out = [f'{ind}<body name="board" pos="{_f(pos)}">']
    if free:
        out.append(f'{ind}  <freejoint name="board_root"/>')
    out += [
        f"{ind}  {_inertial_xml(b.mass, b.com, (ixx, iyy, izz, 0, 0, 0))}",
        f'{ind}  <geom name="board" type="box" pos="{_f(b.com)}" size="{_f(b.half_extents)}" contype="{ct}" '
        f'conaffinity="{ca}"/>',
        f"{ind}</body>",
    ]
    return out


def scene_xml(opts: MjcfOptions | None = None, limit_solref: dict[str, tuple[float, float]] | None = None) -> str:
    """The MJCF text of the scene. ``limit_solref`` (joint name -> solref) is :func:`build_model`'s second pass;
    without it every joint limit gets MuJoCo's default solref."""
    o = opts or MjcfOptions()  # checked when it was made
    solver, integ, cone = SOLVERS[o.solver], INTEGRATORS[o.integrator], o.cone
    welded = o.contents == "all" and o.board_attach == "right_foot"
    lay = spec.scene_layout(o.clearance)
    robot_pos = lay["robot"] if o.contents == "all" else (0.0, 0.0, spec.standing_height() + o.clearance)
    limit_solref = limit_solref or {}
    children: dict[str, list[spec.Joint]] = {}
    for j in spec.JOINTS:
        children.setdefault(j.parent, []).append(j)

    def link_contact(name):
        if o.robot_contacts == RobotContacts.FEET and name not in spec.FOOT_LINKS:
            return _NO_CONTACT
        if o.self_collisions:
            return _ROBOT_SELF
        return _ROBOT_WELDED_FOOT if (welded and name == "r_foot_link") else _ROBOT

    def body(name: str, joint: spec.Joint | None, ind: str) -> list[str]:
        lk = spec.link(name)
        if joint is None:
            out = [f'{ind}<body name="{name}" pos="{_f(robot_pos)}">', f'{ind}  <freejoint name="root"/>']
        else:
            quat = _quat_wxyz(spec.quat_from_rpy(*joint.rpy))
            out = [f'{ind}<body name="{name}" pos="{_f(joint.xyz)}" quat="{_f(quat)}">']
            if not joint.fixed:
                sr = limit_solref.get(joint.name, SOLREF)
                frc = (
                    f' actuatorfrclimited="true" actuatorfrcrange="{_f([-joint.effort, joint.effort])}"'
                    if o.effort_limit == "joint"
                    else ""
                )
                out.append(
                    f'{ind}  <joint name="{joint.name}" type="hinge" axis="{_f(joint.axis)}" '
                    f'range="{_f([joint.lower, joint.upper])}" limited="true" armature="{_f(o.armature)}" '
                    f'solreflimit="{_f(sr)}"{frc}/>'
                )
        out.append(f"{ind}  {_inertial_xml(lk.mass, lk.com, lk.inertia)}")
        for k, s in enumerate(lk.shapes):
            out.append(f"{ind}  {_geom_xml(s, f'{name}_{k}', link_contact(name))}")
        if welded and name == "r_foot_link":
            out += _board_xml(spec.BOARD_IN_RIGHT_FOOT, False, ind + "  ")
        for cj in children.get(name, []):
            out += body(cj.child, cj, ind + "  ")
        out.append(f"{ind}</body>")
        return out

    flags = f'<flag multiccd="{"enable" if o.multiccd else "disable"}" autoreset="disable"/>'
    gct, gca = _GROUND
    rct, rca = _ROLLER
    lines = [
        '<mujoco model="robinion2_balance">',
        '  <compiler angle="radian" inertiafromgeom="false" autolimits="true"/>',
        f'  <option timestep="{_f(o.timestep)}" integrator="{integ}" cone="{cone}" solver="{solver}" '
        f'iterations="{int(o.iterations)}" ls_iterations="{int(o.ls_iterations)}" tolerance="{_f(TOLERANCE)}" '
        f'ls_tolerance="{_f(LS_TOLERANCE)}" gravity="0 0 -9.81">',
        f"    {flags}",
        "  </option>",
        "  <default>",
        f'    <geom friction="{_f([o.friction, TORSIONAL, ROLLING])}" condim="3" solref="{_f(SOLREF)}" '
        f'solimp="{_f(SOLIMP)}" margin="0" gap="{_f(o.rigid_gap)}"/>',
        "  </default>",
        "  <worldbody>",
        f'    <geom name="ground" type="plane" size="0 0 1" contype="{gct}" conaffinity="{gca}"/>',
    ]
    lines += body(spec.ROOT_LINK, None, "    ")
    if o.contents == "all":
        if not welded:
            lines += _board_xml(lay["board"], True, "    ")
        r = spec.ROLLER
        lines += [f'    <body name="roller" pos="{_f(lay["roller"])}">']
        if not o.roller_fixed:
            lines.append('      <freejoint name="roller_root"/>')
        inertia = tuple(o.roller_inertia_scale * v for v in r.inertia)
        lines += [
            f"      {_inertial_xml(r.mass, (0, 0, 0), (*inertia, 0, 0, 0))}",
            f'      <geom name="roller" type="{o.roller_shape}" quat="{_f(_AXIS_QUAT["X"])}" '
            f'size="{_f([r.radius, 0.5 * r.length - (r.radius if o.roller_shape == "capsule" else 0.0)])}" '
            f'contype="{rct}" conaffinity="{rca}"/>',
            "    </body>",
        ]
    lines += ["  </worldbody>", "  <actuator>"]
    for i, j in enumerate(spec.REVOLUTE_JOINTS):
        frc = f' forcelimited="true" forcerange="{_f([-j.effort, j.effort])}"' if o.effort_limit == "actuator" else ""
        lines.append(f'    <position name="{j.name}" joint="{j.name}" kp="{_f(o.kp[i])}" kv="{_f(o.kd[i])}"{frc}/>')
    lines += ["  </actuator>", "</mujoco>", ""]
    return "\n".join(lines)


def limit_solrefs(model) -> dict[str, tuple[float, float]]:
    """Newton's conversion of its joint limit gains (ke, kd) to a MuJoCo solref, per hinge of a compiled model:
    stiffness = ke * f, damping = kd * f with f = dof_invweight0 * (1 - solimp[1]); timeconst = 2 / damping,
    dampratio = damping / 2 * sqrt(1 / stiffness)."""
    import mujoco

    out = {}
    for jid in range(model.njnt):
        if model.jnt_type[jid] != mujoco.mjtJoint.mjJNT_HINGE:
            continue
        invw = float(model.dof_invweight0[model.jnt_dofadr[jid]])
        dmax = float(model.jnt_solimp[jid][1])
        f = invw * (1.0 - dmax) if invw > 0.0 and dmax < 1.0 else 1.0
        k, c = LIMIT_KE * f, LIMIT_KD * f
        out[mujoco.mj_id2name(model, mujoco.mjtObj.mjOBJ_JOINT, jid)] = (2.0 / c, c / 2.0 * math.sqrt(1.0 / k))
    return out


# ---------------------------------------------------------------------------------------------------- reading it
@dataclass
class Ids:
    """Indices into a compiled model: bodies, joint addresses (canonical order), free-joint addresses."""

    torso: int
    l_foot: int
    r_foot: int
    board: int
    roller: int
    qadr: np.ndarray  # (23,) qpos address of each canonical joint
    vadr: np.ndarray  # (23,) qvel address
    root_q: int
    root_v: int
    board_q: int  # -1: welded to the right foot
    roller_q: int  # -1: fixed or absent
    shapes: list  # robot collision shapes other than the feet: (body id, kind, pos, size) as the kernel has them


def model_ids(model) -> Ids:
    """The :class:`Ids` of a compiled model of this scene."""
    import mujoco

    def bid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)

    def jid(name):
        return mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, name)

    jids = [jid(n) for n in spec.JOINT_NAMES]
    shapes = [(bid(link), kind, np.asarray(pos), size) for link, kind, pos, size in body_ground_shapes()]

    def qadr(name):
        j = jid(name)
        return int(model.jnt_qposadr[j]) if j >= 0 else -1

    return Ids(
        torso=bid("torso_link"),
        l_foot=bid("l_foot_link"),
        r_foot=bid("r_foot_link"),
        board=bid("board"),
        roller=bid("roller"),
        qadr=np.array([model.jnt_qposadr[j] for j in jids]),
        vadr=np.array([model.jnt_dofadr[j] for j in jids]),
        root_q=qadr("root"),
        root_v=int(model.jnt_dofadr[jid("root")]),
        board_q=qadr("board_root"),
        roller_q=qadr("roller_root"),
        shapes=shapes,
    )


def state_from_newton(model, ids: Ids, scene, world: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(qpos, qvel) of this model for world ``world`` of a Newton :class:`balance.scene.Scene` (the same scene
    variant): canonical joints one to one; free bodies from Newton's ``body_q`` / ``body_qd`` (pose; COM velocity
    and angular velocity, world frame) to MuJoCo's free joint (origin position, quaternion w-first; origin velocity
    in the world frame, angular velocity in the body frame)."""
    import mujoco

    lay = scene.layout
    jq = scene.joint_q()[world].astype(np.float64)
    jqd = scene.state_0.joint_qd.numpy().reshape(scene.num_worlds, lay.dofs_per_world)[world].astype(np.float64)
    bq = scene.body_q()[world].astype(np.float64)
    bqd = scene.state_0.body_qd.numpy().reshape(scene.num_worlds, lay.bodies_per_world, 6)[world].astype(np.float64)
    qpos = model.qpos0.copy()
    qvel = np.zeros(model.nv)
    qpos[ids.qadr] = jq[lay.joint_coord]
    qvel[ids.vadr] = jqd[lay.joint_dof]
    for name, qa in (("torso_link", ids.root_q), ("board", ids.board_q), ("roller", ids.roller_q)):
        if qa < 0:
            continue
        b = lay.body[name]
        p, q = bq[b, :3], bq[b, 3:]
        qpos[qa : qa + 3] = p
        qpos[qa + 3 : qa + 7] = (q[3], q[0], q[1], q[2])
        rot = spec.rot_from_quat(q)
        v_com, w = bqd[b, :3], bqd[b, 3:]
        body = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        va = int(model.jnt_dofadr[model.body_jntadr[body]])
        qvel[va : va + 3] = v_com - np.cross(w, rot @ model.body_ipos[body])
        qvel[va + 3 : va + 6] = rot.T @ w
    return qpos, qvel


def build_xml(opts: MjcfOptions | None = None) -> str:
    """The final MJCF text (joint limit solrefs from a first compile)."""
    import mujoco

    first = mujoco.MjModel.from_xml_string(scene_xml(opts))
    return scene_xml(opts, limit_solrefs(first))


def build_model(opts: MjcfOptions | None = None):
    """The compiled ``mujoco.MjModel`` of the scene."""
    import mujoco

    return mujoco.MjModel.from_xml_string(build_xml(opts))


@dataclass
class MjcfCommand(Settings):
    """``python -m balance.mjcf`` options: which scene to write, and where."""

    board_attach: str = field_like(SceneConfig, "board_attach")
    contents: str = field_like(MjcfOptions, "contents", help=f"what the model holds: {' | '.join(CONTENTS)}")
    mode: str = field_like(EnvConfig, "mode", help="the control mode whose PD gains the actuators get")
    effort_limit: str = field_like(MjcfOptions, "effort_limit")
    out: Optional[str] = setting(None, "the XML file to write (null: stdout)")

    def rules(self) -> None:
        MjcfOptions.rules(self)


def main(argv=None) -> int:
    """``python -m balance.mjcf``: returns the exit code (2 with one ``error: ...`` line for bad input)."""
    from . import cli

    return cli.main(
        argv,
        "usage: python -m balance.mjcf [key=value ...], e.g. board_attach=none out=scene.xml",
        MjcfCommand,
        lambda args: write(parse_options(args, MjcfCommand)),
    )


def write(cmd: MjcfCommand) -> None:
    """Write the XML of ``cmd``'s scene to ``cmd.out`` (or stdout)."""
    from .modes import get_mode

    kp, kd = get_mode(cmd.mode).gains()
    xml = build_xml(
        MjcfOptions.from_scene(
            {"board_attach": cmd.board_attach, "contents": cmd.contents}, kp, kd, effort_limit=cmd.effort_limit
        )
    )
    if cmd.out:
        with open(cmd.out, "w") as f:
            f.write(xml)
        print(f"wrote {cmd.out}")
    else:
        sys.stdout.write(xml)


if __name__ == "__main__":
    sys.exit(main())
