"""Worst-case inertial errors for closed-loop tests: each link CoM at its box corner farthest forward."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from balance_harness.models.inertial import InertialErrors, LinkError
from balance_harness.models.nominal import NominalModel


def forward_worst_errors(nom: NominalModel, com_error_mm: float, direction=(1.0, 0.0)) -> InertialErrors:
    """CoM offsets at the vertex of each link's box that moves the CoM furthest along ``direction`` (world
    xy) at the reference posture; masses nominal."""
    d = nom.data()
    pin.framesForwardKinematics(nom.model, d, nom.q_ref)
    w = np.array([direction[0], direction[1], 0.0])
    links = {}
    for name, fid in zip(nom.links, nom.link_frames, strict=True):
        rot = d.oMf[int(fid)].rotation
        s = np.sign(rot.T @ w)
        off = s * com_error_mm / 1000.0
        links[name] = LinkError(1.0, (float(off[0]), float(off[1]), float(off[2])))
    return InertialErrors(links)
