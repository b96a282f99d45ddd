"""The true robot: an MJCF generated with MuJoCo's ``MjSpec`` from the same URDF as the nominal model.

Construction (:func:`build_true_model`):

1. the URDF is stripped of visual and collision geometry (only the soles touch the floor) and imported
   into an ``MjSpec`` with ``fusestatic`` off, so every URDF link is a body of its own name;
2. a free joint is added to the root link (without it MuJoCo welds ``base_link`` to the world);
3. the URDF's joint damping and friction loss are zeroed (the nominal Pinocchio model has none), and each
   joint's ``armature`` is its reflected rotor inertia (:func:`balance_harness.models.robot.joint_armature`,
   the same numbers as the nominal model's ``model.armature``);
4. a floor plane and one box per sole (the sole rectangle, bottom face on the sole plane) are added;
5. a torque motor per actuated joint, ``ctrlrange`` = URDF effort limit;
6. the inertial errors are applied to the spec's bodies (mass × s, CoM + δ, inertia × s);
7. ``MjSpec.to_xml()`` rounds numbers to 6 significant digits, so every numeric attribute that describes
   the compiled model is rewritten from the compiled model itself with full precision, and the model the
   trial simulates is compiled **from that final text**: the MJCF logged is exactly the model simulated.
"""

from __future__ import annotations

import functools
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import mujoco
import numpy as np

from balance_harness.models.inertial import InertialErrors, moving_links
from balance_harness.models.robot import RobotDescription, joint_armature

FLOOR_NAME = "floor"
SOLE_BOX_THICKNESS = 0.01  # [m] sole plate height; only its bottom face matters


@dataclass(frozen=True)
class SimOptions:
    """MuJoCo options of the true robot.

    Attributes:
        timestep: simulation step [s].
        friction: floor/sole sliding friction coefficient [-].
        cone: ``"pyramidal"`` or ``"elliptic"`` friction cone.
        impratio: ratio of frictional to normal constraint impedance [-].
    """

    timestep: float = 0.001
    friction: float = 1.0
    cone: str = "elliptic"
    impratio: float = 1.0


@dataclass(frozen=True)
class TrueModel:
    """The simulated robot.

    Attributes:
        xml: the full-precision MJCF text (goes into every trial's log).
        model: MuJoCo model compiled from ``xml``.
        errors: the inertial errors it carries.
        sole_geoms: geom ids of the sole boxes (``RobotDescription.sole_links`` order).
        floor_geom: geom id of the floor.
    """

    xml: str
    model: mujoco.MjModel
    errors: InertialErrors
    sole_geoms: tuple[int, ...]
    floor_geom: int


def sole_geom_name(robot: RobotDescription, k: int) -> str:
    """The simulated box of sole ``k``: ``left_sole``, ``right_sole`` for two soles, else ``sole_<k>``."""
    return ("left_sole", "right_sole")[k] if len(robot.sole_links) == 2 else f"sole_{k}"


@functools.cache  # the same text every trial of a process: parse and strip it once
def _urdf_without_geometry(urdf_text: str) -> str:
    root = ET.fromstring(urdf_text)
    for link in root.findall("link"):
        for tag in ("visual", "collision"):
            for e in link.findall(tag):
                link.remove(e)
    ext = root.find("mujoco")
    if ext is None:
        ext = ET.SubElement(root, "mujoco")
    comp = ext.find("compiler")
    if comp is None:
        comp = ET.SubElement(ext, "compiler")
    comp.set("fusestatic", "false")
    comp.set("discardvisual", "false")
    comp.set("balanceinertia", "false")
    return ET.tostring(root, encoding="unicode")


def build_spec(
    robot: RobotDescription, errors: InertialErrors | None = None, options: SimOptions | None = None
) -> mujoco.MjSpec:
    """Build the ``MjSpec`` of the true robot (steps 1–6 above).

    Raises:
        balance_harness.models.inertial.InertialErrorsError: the errors name a link the robot lacks.
    """
    errors = errors or InertialErrors.zero()
    options = options or SimOptions()
    urdf_text = robot.urdf_text()
    errors.validate(moving_links(urdf_text, robot.root_link))
    spec = mujoco.MjSpec.from_string(_urdf_without_geometry(urdf_text))
    spec.modelname = f"{robot.name}_true"
    spec.option.timestep = options.timestep
    spec.option.gravity = np.array([0.0, 0.0, -9.81])
    spec.option.cone = (
        mujoco.mjtCone.mjCONE_ELLIPTIC if options.cone == "elliptic" else mujoco.mjtCone.mjCONE_PYRAMIDAL
    )
    spec.option.impratio = options.impratio

    root = spec.body(robot.root_link)
    root.add_freejoint(name="root_joint")

    armature = joint_armature(robot)
    for j in spec.joints:
        j.damping = np.zeros(3)
        j.frictionloss = 0.0
        j.armature = armature.get(j.name, 0.0)  # the free joint: 0

    floor = spec.worldbody.add_geom(
        name=FLOOR_NAME, type=mujoco.mjtGeom.mjGEOM_PLANE, size=[0.0, 0.0, 0.05], pos=[0.0, 0.0, 0.0]
    )
    floor.friction = [options.friction, 0.005, 0.0001]
    for k, link in enumerate(robot.sole_links):
        xb, xf, yr, yl = robot.sim_sole_box(k)
        g = spec.body(link).add_geom(
            name=sole_geom_name(robot, k),
            type=mujoco.mjtGeom.mjGEOM_BOX,
            size=[(xf - xb) / 2.0, (yl - yr) / 2.0, SOLE_BOX_THICKNESS / 2.0],
            pos=[(xf + xb) / 2.0, (yl + yr) / 2.0, SOLE_BOX_THICKNESS / 2.0],
        )
        g.friction = [options.friction, 0.005, 0.0001]
        g.mass = 0.0
        g.density = 0.0

    for j in spec.joints:
        if j.name == "root_joint":
            continue
        lim = float(j.actfrcrange[1])
        a = spec.add_actuator(name=j.name, target=j.name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        a.set_to_motor()
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_TRUE
        a.ctrlrange = [-lim, lim]

    for name, e in errors.links.items():
        b = spec.body(name)
        b.mass = b.mass * e.mass_scale
        b.ipos = np.asarray(b.ipos) + np.asarray(e.com_offset)
        b.fullinertia = np.asarray(b.fullinertia) * e.mass_scale
        b.inertia = np.asarray(b.inertia) * e.mass_scale
    return spec


def _fmt(values: np.ndarray) -> str:
    return " ".join(repr(float(x)) for x in np.ravel(values))


def full_precision_xml(spec: mujoco.MjSpec, model: mujoco.MjModel) -> str:
    """``spec.to_xml()`` with every model-defining number rewritten from ``model`` at full precision."""
    root = ET.fromstring(spec.to_xml())
    bodies = {e.get("name"): e for e in root.iter("body")}
    for bid in range(1, model.nbody):
        el = bodies[model.body(bid).name]
        el.set("pos", _fmt(model.body_pos[bid]))
        el.set("quat", _fmt(model.body_quat[bid]))
        ine = el.find("inertial")
        if ine is None:
            ine = ET.SubElement(el, "inertial")
        for k in ("fullinertia", "diaginertia"):
            ine.attrib.pop(k, None)
        ine.set("pos", _fmt(model.body_ipos[bid]))
        ine.set("quat", _fmt(model.body_iquat[bid]))
        ine.set("mass", repr(float(model.body_mass[bid])))
        ine.set("diaginertia", _fmt(model.body_inertia[bid]))
    joints = {e.get("name"): e for e in root.iter("joint")}
    for jid in range(model.njnt):
        jel = joints.get(model.joint(jid).name)
        if jel is None or model.jnt_type[jid] == mujoco.mjtJoint.mjJNT_FREE:
            continue
        jel.set("axis", _fmt(model.jnt_axis[jid]))
        jel.set("pos", _fmt(model.jnt_pos[jid]))
        jel.set("range", _fmt(model.jnt_range[jid]))
        if "actuatorfrcrange" in jel.attrib:
            jel.set("actuatorfrcrange", _fmt(model.jnt_actfrcrange[jid]))
        jel.set("armature", repr(float(model.dof_armature[model.jnt_dofadr[jid]])))
    geoms = {e.get("name"): e for e in root.iter("geom") if e.get("name")}
    for gid in range(model.ngeom):
        gel = geoms.get(model.geom(gid).name)
        if gel is None:
            continue
        gel.set("size", _fmt(model.geom_size[gid]))
        gel.set("pos", _fmt(model.geom_pos[gid]))
        gel.set("quat", _fmt(model.geom_quat[gid]))
        gel.set("friction", _fmt(model.geom_friction[gid]))
    acts = {e.get("name"): e for e in root.iter("motor")}
    for aid in range(model.nu):
        ael = acts.get(model.actuator(aid).name)
        if ael is not None:
            ael.set("ctrlrange", _fmt(model.actuator_ctrlrange[aid]))
    opt = root.find("option")
    if opt is None:
        opt = ET.SubElement(root, "option")
    opt.set("timestep", repr(float(model.opt.timestep)))
    opt.set("gravity", _fmt(model.opt.gravity))
    opt.set("impratio", repr(float(model.opt.impratio)))
    ET.indent(root, space="  ")
    return ET.tostring(root, encoding="unicode") + "\n"


def build_true_model(
    robot: RobotDescription, errors: InertialErrors | None = None, options: SimOptions | None = None
) -> TrueModel:
    """Build the true robot and compile it from its own full-precision MJCF text.

    Args:
        robot: robot description.
        errors: per-link inertial errors (none: the nominal robot).
        options: simulation options.
    """
    errors = errors or InertialErrors.zero()
    spec = build_spec(robot, errors, options)
    xml = full_precision_xml(spec, spec.compile())
    model = mujoco.MjModel.from_xml_string(xml)
    return TrueModel(
        xml=xml,
        model=model,
        errors=errors,
        sole_geoms=_sole_geoms(model),
        floor_geom=model.geom(FLOOR_NAME).id,
    )


def _sole_geoms(model: mujoco.MjModel) -> tuple[int, ...]:
    """The sole boxes' geom ids, in sole order (the geoms named by :func:`sole_geom_name`)."""
    names = [model.geom(i).name for i in range(model.ngeom)]
    if "left_sole" in names:
        return (model.geom("left_sole").id, model.geom("right_sole").id)
    return tuple(
        model.geom(n).id
        for n in sorted((n for n in names if n.startswith("sole_")), key=lambda s: int(s[5:]))
    )


def load_true_model(xml: str, errors: InertialErrors | None = None) -> TrueModel:
    """Compile a true model from MJCF text written by :func:`build_true_model` (e.g. from a log)."""
    model = mujoco.MjModel.from_xml_string(xml)
    return TrueModel(
        xml=xml,
        model=model,
        errors=errors or InertialErrors.zero(),
        sole_geoms=_sole_geoms(model),
        floor_geom=model.geom(FLOOR_NAME).id,
    )
