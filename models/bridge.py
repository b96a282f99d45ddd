"""State bridge between MuJoCo (the true robot) and Pinocchio (the nominal model).

This module is the one place that knows both conventions:

==================  ===========================================  =========================================
quantity            MuJoCo                                       Pinocchio
==================  ===========================================  =========================================
base orientation    ``qpos[3:7]`` quaternion **wxyz**            ``q[3:7]`` quaternion **xyzw**
base linear vel.    ``qvel[0:3]`` in the **world** frame         ``v[0:3]`` in the **base** frame
base angular vel.   ``qvel[3:6]`` in the base frame              ``v[3:6]`` in the base frame
joint order         MJCF body-tree order                         Pinocchio's (URDF depth-first) order
==================  ===========================================  =========================================

Joints are matched by name once, at construction. Everything after is index arithmetic on preallocated
arrays, so the conversions are cheap enough for the 500 Hz loop.
"""

from __future__ import annotations

import mujoco
import numpy as np
from numba import njit

from balance_harness.models.nominal import NominalModel


class BridgeError(ValueError):
    """The MuJoCo and Pinocchio models do not describe the same joints."""


def quat_wxyz_to_matrix(qw: float, qx: float, qy: float, qz: float) -> np.ndarray:
    """Rotation matrix of a unit quaternion given as w, x, y, z."""
    out = np.empty((3, 3))
    _quat_matrix(qw, qx, qy, qz, out)
    return out


@njit(cache=True)
def _quat_matrix(qw, qx, qy, qz, out):  # type: ignore[no-untyped-def]
    """``out`` := the rotation matrix of the unit quaternion ``(qw, qx, qy, qz)``."""
    out[0, 0] = 1 - 2 * (qy * qy + qz * qz)
    out[0, 1] = 2 * (qx * qy - qw * qz)
    out[0, 2] = 2 * (qx * qz + qw * qy)
    out[1, 0] = 2 * (qx * qy + qw * qz)
    out[1, 1] = 1 - 2 * (qx * qx + qz * qz)
    out[1, 2] = 2 * (qy * qz - qw * qx)
    out[2, 0] = 2 * (qx * qz - qw * qy)
    out[2, 1] = 2 * (qy * qz + qw * qx)
    out[2, 2] = 1 - 2 * (qx * qx + qy * qy)


@njit(cache=True)
def _to_pinocchio(qpos, qvel, a, d, mj_qadr, pin_q, mj_dadr, pin_v, rot, q_out, v_out):  # type: ignore[no-untyped-def]
    """:meth:`StateBridge.to_pinocchio`, compiled (``rot``: a (3, 3) work array).

    Base position, quaternion wxyz → xyzw, the joints through the name maps; the base linear velocity
    rotated into the base frame, ``Rᵀ v_w``.
    """
    for i in range(3):
        q_out[i] = qpos[a + i]
        q_out[3 + i] = qpos[a + 4 + i]
    q_out[6] = qpos[a + 3]
    for i in range(pin_q.shape[0]):
        q_out[pin_q[i]] = qpos[mj_qadr[i]]
    _quat_matrix(qpos[a + 3], qpos[a + 4], qpos[a + 5], qpos[a + 6], rot)
    for i in range(3):
        v_out[i] = rot[0, i] * qvel[d] + rot[1, i] * qvel[d + 1] + rot[2, i] * qvel[d + 2]
        v_out[3 + i] = qvel[d + 3 + i]
    for i in range(pin_v.shape[0]):
        v_out[pin_v[i]] = qvel[mj_dadr[i]]


class StateBridge:
    """Converts states, accelerations and torques between a MuJoCo model and a :class:`NominalModel`.

    Args:
        mj_model: the true robot (free joint named ``root_joint`` on the root link).
        nominal: the nominal Pinocchio model.

    Raises:
        BridgeError: a Pinocchio joint has no MuJoCo counterpart (or the reverse).
    """

    def __init__(self, mj_model: mujoco.MjModel, nominal: NominalModel) -> None:
        self.nq = nominal.nq
        self.nv = nominal.nv
        free = [j for j in range(mj_model.njnt) if mj_model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
        if len(free) != 1:
            raise BridgeError(f"the MuJoCo model must have exactly one free joint, it has {len(free)}")
        self._free_qadr = int(mj_model.jnt_qposadr[free[0]])
        self._free_dadr = int(mj_model.jnt_dofadr[free[0]])
        mj_names = {mj_model.joint(j).name for j in range(mj_model.njnt)} - {mj_model.joint(free[0]).name}
        missing = [n for n in nominal.actuated_joints if n not in mj_names]
        extra = sorted(mj_names - set(nominal.actuated_joints))
        if missing or extra:
            raise BridgeError(f"joint sets differ: missing in MuJoCo {missing}, extra in MuJoCo {extra}")
        self.mj_qadr = np.array(
            [mj_model.joint(n).qposadr[0] for n in nominal.actuated_joints], dtype=np.int64
        )
        self.mj_dadr = np.array(
            [mj_model.joint(n).dofadr[0] for n in nominal.actuated_joints], dtype=np.int64
        )
        self.pin_q = nominal.idx_q
        self.pin_v = nominal.idx_v
        act_of_joint = {}
        for a in range(mj_model.nu):
            if mj_model.actuator_trntype[a] == mujoco.mjtTrn.mjTRN_JOINT:
                act_of_joint[mj_model.joint(int(mj_model.actuator_trnid[a, 0])).name] = a
        missing_act = [n for n in nominal.actuated_joints if n not in act_of_joint]
        if missing_act:
            raise BridgeError(f"joints without a MuJoCo actuator: {missing_act}")
        self.ctrl_idx = np.array([act_of_joint[n] for n in nominal.actuated_joints], dtype=np.int64)
        self._rot = np.empty((3, 3))

    def base_rotation(self, qpos: np.ndarray) -> np.ndarray:
        """World-from-base rotation (3, 3) of a MuJoCo ``qpos``."""
        a = self._free_qadr
        qw, qx, qy, qz = qpos[a + 3 : a + 7].tolist()
        return quat_wxyz_to_matrix(qw, qx, qy, qz)

    def to_pinocchio(
        self, qpos: np.ndarray, qvel: np.ndarray, q_out: np.ndarray, v_out: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo ``qpos, qvel`` → Pinocchio ``q, v``, written into ``q_out`` (nq,) and ``v_out`` (nv,)."""
        _to_pinocchio(
            qpos, qvel, self._free_qadr, self._free_dadr, self.mj_qadr, self.pin_q, self.mj_dadr, self.pin_v,
            self._rot, q_out, v_out,
        )  # fmt: skip
        return q_out, v_out

    def to_mujoco(
        self, q: np.ndarray, v: np.ndarray, qpos_out: np.ndarray, qvel_out: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Pinocchio ``q, v`` → MuJoCo ``qpos, qvel`` (written in place)."""
        a, d = self._free_qadr, self._free_dadr
        qpos_out[a : a + 3] = q[0:3]
        qpos_out[a + 3] = q[6]
        qpos_out[a + 4 : a + 7] = q[3:6]
        qpos_out[self.mj_qadr] = q[self.pin_q]
        rot = quat_wxyz_to_matrix(q[6], q[3], q[4], q[5])
        qvel_out[d : d + 3] = rot @ v[0:3]
        qvel_out[d + 3 : d + 6] = v[3:6]
        qvel_out[self.mj_dadr] = v[self.pin_v]
        return qpos_out, qvel_out

    def acceleration_to_pinocchio(self, qpos: np.ndarray, qvel: np.ndarray, qacc: np.ndarray) -> np.ndarray:
        """MuJoCo ``qacc`` → Pinocchio ``v̇`` (nv,).

        With ``v_lin = Rᵀ v_w`` and ``Ṙ = R [ω]×``: ``v̇_lin = Rᵀ a_w − ω × v_lin``.
        """
        d = self._free_dadr
        rot = self.base_rotation(qpos)
        out = np.empty(self.nv)
        v_lin = rot.T @ qvel[d : d + 3]
        omega = qvel[d + 3 : d + 6]
        out[0:3] = rot.T @ qacc[d : d + 3] - np.cross(omega, v_lin)
        out[3:6] = qacc[d + 3 : d + 6]
        out[self.pin_v] = qacc[self.mj_dadr]
        return out

    def velocity_jacobian(self, qpos: np.ndarray) -> np.ndarray:
        """The (nv, nv) matrix ``T`` with ``qvel = T v`` (MuJoCo velocity from Pinocchio velocity).

        Rows follow MuJoCo's dof order, columns Pinocchio's.
        """
        d = self._free_dadr
        t = np.zeros((self.nv, self.nv))
        t[d : d + 3, 0:3] = self.base_rotation(qpos)
        t[d + 3 : d + 6, 3:6] = np.eye(3)
        t[self.mj_dadr, self.pin_v] = 1.0
        return t

    def torques_to_ctrl(self, tau: np.ndarray, ctrl_out: np.ndarray) -> np.ndarray:
        """Pinocchio-ordered actuated torques (na,) [N·m] → MuJoCo ``ctrl`` (nu,), in place."""
        ctrl_out[self.ctrl_idx] = tau
        return ctrl_out
