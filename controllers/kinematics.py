r"""World placements and velocities of the moving links, compiled (numba), for the robust bounds.

The robust capture-point rows need, every tick, each moving link's world placement ``(p_i, R_i)`` and,
for robust+, its world velocity ``(v_i, ω_i)`` (:mod:`balance_harness.controllers.robust_bound`). Pinocchio
computes them (``data.oMi``, ``data.v``), but reading 31 placements and velocities out of its Python
containers costs about 90 µs a tick; this module recomputes them with one compiled forward pass over the
kinematic tree, which is the same recursion Pinocchio runs::

    ᵒMᵢ = ᵒM_λ(i) · ^λ(i)Mᵢ(0) · Mⱼ(qᵢ),            (placement; λ(i) the parent joint)
    ωᵢ = ω_λ(i) + ᵒRᵢ Sᵢ q̇ᵢ,  vᵢ = v_λ(i) + ω_λ(i) × (pᵢ − p_λ(i)) (+ ᵒRᵢ Sᵢ q̇ᵢ, prismatic),

with ``vᵢ`` the velocity of joint ``i``'s origin and ``ωᵢ`` its angular velocity, both in world axes.
Supported joints: the free-flyer root (``q = [p, quat_xyzw]``, ``v = [v, ω]`` in the base frame) and
one-axis revolute and prismatic joints (``RX``/``RY``/``RZ``/``RevoluteUnaligned``, ``PX``/``PY``/``PZ``/
``PrismaticUnaligned``); :class:`LinkKinematics` refuses other joint types. A moving link's frame is its
joint's frame (URDF links; checked at construction). Tested against Pinocchio to 1e-12.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin
from numba import njit

from balance_harness.models.nominal import NominalModel

_FREEFLYER, _REVOLUTE, _PRISMATIC = 0, 1, 2


class KinematicsError(ValueError):
    """The model has a joint type the compiled forward pass does not support."""


def _joint_axis(jm: pin.JointModel) -> tuple[int, np.ndarray]:
    """Kind and unit axis (joint frame) of a one-axis joint model."""
    name = jm.shortname()
    unit = {"X": np.array([1.0, 0.0, 0.0]), "Y": np.array([0.0, 1.0, 0.0]), "Z": np.array([0.0, 0.0, 1.0])}
    if name in ("JointModelRX", "JointModelRY", "JointModelRZ"):
        return _REVOLUTE, unit[name[-1]]
    if name in ("JointModelPX", "JointModelPY", "JointModelPZ"):
        return _PRISMATIC, unit[name[-1]]
    if name in ("JointModelRevoluteUnaligned", "JointModelPrismaticUnaligned"):
        axis = np.asarray(jm.extract().axis, dtype=float)
        return (_REVOLUTE if "Revolute" in name else _PRISMATIC), axis / np.linalg.norm(axis)
    raise KinematicsError(f"joint type {name} is not supported by the compiled forward pass")


class LinkKinematics:
    """The compiled forward pass of one model, and the placements/velocities of its moving links.

    Args:
        nom: the nominal model; its first joint must be a free-flyer root.

    Attributes:
        pos: link frame origins ``p_i``, world frame [m], after :meth:`update`.  # (N, 3)
        rot: link rotations ``R_i`` (link → world).  # (N, 3, 3)
        lin: link origin velocities ``v_i``, world axes [m/s] (with ``velocities=True``).  # (N, 3)
        ang: link angular velocities ``ω_i``, world axes [rad/s].  # (N, 3)

    Raises:
        KinematicsError: an unsupported joint type, or a moving link whose frame is not its joint's.
    """

    def __init__(self, nom: NominalModel) -> None:
        model = nom.model
        nj = model.njoints
        self._parents = np.array([model.parents[j] for j in range(nj)], dtype=np.int64)
        self._kind = np.full(nj, -1, dtype=np.int64)
        self._axis = np.zeros((nj, 3))
        self._lp = np.zeros((nj, 3))  # parent joint → joint placement at q = 0: translation [m]
        self._lr = np.tile(np.eye(3), (nj, 1, 1))  # and rotation
        self._iq = np.zeros(nj, dtype=np.int64)
        self._iv = np.zeros(nj, dtype=np.int64)
        for j in range(1, nj):
            jm = model.joints[j]
            if j == 1 and jm.shortname() == "JointModelFreeFlyer":
                self._kind[j] = _FREEFLYER
            elif j == 1:
                raise KinematicsError(f"the root joint must be a free flyer, got {jm.shortname()}")
            else:
                kind, axis = _joint_axis(jm)
                self._kind[j], self._axis[j] = kind, axis
            self._lp[j] = model.jointPlacements[j].translation
            self._lr[j] = model.jointPlacements[j].rotation
            self._iq[j], self._iv[j] = jm.idx_q, jm.idx_v
        joints = []
        for f in nom.link_frames.tolist():
            frame = model.frames[f]
            if not frame.placement.isIdentity(1e-14):
                raise KinematicsError(f"link frame '{frame.name}' is not its joint's frame")
            joints.append(frame.parentJoint)
        self._links = np.array(joints, dtype=np.int64)
        self._p = np.zeros((nj, 3))
        self._r = np.tile(np.eye(3), (nj, 1, 1))
        self._w = np.zeros((nj, 3))
        self._v = np.zeros((nj, 3))
        n = len(joints)
        self.pos = np.zeros((n, 3))
        self.rot = np.zeros((n, 3, 3))
        self.lin = np.zeros((n, 3))
        self.ang = np.zeros((n, 3))

    def update(self, q: np.ndarray, v: np.ndarray, velocities: bool = False) -> None:
        """Recompute the links' placements (and, with ``velocities``, their velocities) at ``(q, v)``.

        Args:
            q: configuration, Pinocchio order.  # (nq,)
            v: velocity, Pinocchio order.  # (nv,)
            velocities: also compute ``lin`` and ``ang``.
        """
        _forward(
            q, v, velocities, self._parents, self._kind, self._axis, self._lp, self._lr, self._iq, self._iv,
            self._p, self._r, self._w, self._v,
        )  # fmt: skip
        _gather(self._links, self._p, self._r, self._v, self._w, self.pos, self.rot, self.lin, self.ang)


@njit(cache=True)
def _axis_rotation(axis: np.ndarray, angle: float, out: np.ndarray) -> None:
    """Rodrigues: the rotation by ``angle`` [rad] about the unit ``axis``."""
    c, s = np.cos(angle), np.sin(angle)
    t = 1.0 - c
    x, y, z = axis[0], axis[1], axis[2]
    out[0, 0], out[0, 1], out[0, 2] = t * x * x + c, t * x * y - s * z, t * x * z + s * y
    out[1, 0], out[1, 1], out[1, 2] = t * x * y + s * z, t * y * y + c, t * y * z - s * x
    out[2, 0], out[2, 1], out[2, 2] = t * x * z - s * y, t * y * z + s * x, t * z * z + c


@njit(cache=True)
def _forward(q, v, velocities, parents, kind, axis, lp, lr, iq, iv, p, r, w, lin):  # type: ignore[no-untyped-def]
    """The forward pass of the module docstring, over every joint (joint 0 is the world).

    3×3 products are written out (numba's matrix product needs SciPy's BLAS; these are tiny).
    """
    rj = np.empty((3, 3))
    r0 = np.empty((3, 3))
    p0 = np.empty(3)
    u = np.empty(3)
    for j in range(1, parents.shape[0]):
        par = parents[j]
        for x in range(3):  # the joint frame at q_j = 0: ᵒM_λ · ^λM_j(0)
            p0[x] = p[par, x] + r[par, x, 0] * lp[j, 0] + r[par, x, 1] * lp[j, 1] + r[par, x, 2] * lp[j, 2]
            for y in range(3):
                r0[x, y] = (
                    r[par, x, 0] * lr[j, 0, y] + r[par, x, 1] * lr[j, 1, y] + r[par, x, 2] * lr[j, 2, y]
                )
        k = kind[j]
        a, b = iq[j], iv[j]
        if k == 0:  # free flyer: q = [p, quat_xyzw], v = [v, ω] in the joint frame
            qx, qy, qz, qw = q[a + 3], q[a + 4], q[a + 5], q[a + 6]
            rj[0, 0], rj[0, 1], rj[0, 2] = (
                1 - 2 * (qy * qy + qz * qz),
                2 * (qx * qy - qw * qz),
                2 * (qx * qz + qw * qy),
            )
            rj[1, 0], rj[1, 1], rj[1, 2] = (
                2 * (qx * qy + qw * qz),
                1 - 2 * (qx * qx + qz * qz),
                2 * (qy * qz - qw * qx),
            )
            rj[2, 0], rj[2, 1], rj[2, 2] = (
                2 * (qx * qz - qw * qy),
                2 * (qy * qz + qw * qx),
                1 - 2 * (qx * qx + qy * qy),
            )
            for x in range(3):
                p[j, x] = p0[x] + r0[x, 0] * q[a] + r0[x, 1] * q[a + 1] + r0[x, 2] * q[a + 2]
        elif k == 1:  # revolute about axis: the origin does not move
            _axis_rotation(axis[j], q[a], rj)
            for x in range(3):
                p[j, x] = p0[x]
        else:  # prismatic along axis
            rj[:] = 0.0
            rj[0, 0] = rj[1, 1] = rj[2, 2] = 1.0
            for x in range(3):
                u[x] = r0[x, 0] * axis[j, 0] + r0[x, 1] * axis[j, 1] + r0[x, 2] * axis[j, 2]
                p[j, x] = p0[x] + u[x] * q[a]
        for x in range(3):
            for y in range(3):
                r[j, x, y] = r0[x, 0] * rj[0, y] + r0[x, 1] * rj[1, y] + r0[x, 2] * rj[2, y]
        if not velocities:
            continue
        dx, dy, dz = p[j, 0] - p[par, 0], p[j, 1] - p[par, 1], p[j, 2] - p[par, 2]
        wx, wy, wz = w[par, 0], w[par, 1], w[par, 2]
        # the parent's motion carries the origin: v_λ + ω_λ × (p_j − p_λ)
        lin[j, 0] = lin[par, 0] + wy * dz - wz * dy
        lin[j, 1] = lin[par, 1] + wz * dx - wx * dz
        lin[j, 2] = lin[par, 2] + wx * dy - wy * dx
        for x in range(3):
            w[j, x] = w[par, x]
        if k == 0:  # + R_j v_local, + R_j ω_local
            for x in range(3):
                lin[j, x] += r[j, x, 0] * v[b] + r[j, x, 1] * v[b + 1] + r[j, x, 2] * v[b + 2]
                w[j, x] += r[j, x, 0] * v[b + 3] + r[j, x, 1] * v[b + 4] + r[j, x, 2] * v[b + 5]
        elif k == 1:  # + (ᵒR_j S) q̇ about the axis
            for x in range(3):
                w[j, x] += (r0[x, 0] * axis[j, 0] + r0[x, 1] * axis[j, 1] + r0[x, 2] * axis[j, 2]) * v[b]
        else:  # + (ᵒR_j S) q̇ along the axis
            for x in range(3):
                lin[j, x] += u[x] * v[b]


@njit(cache=True)
def _gather(links, p, r, lin_j, w_j, pos, rot, lin, ang):  # type: ignore[no-untyped-def]
    for i in range(links.shape[0]):
        j = links[i]
        pos[i] = p[j]
        rot[i] = r[j]
        lin[i] = lin_j[j]
        ang[i] = w_j[j]
