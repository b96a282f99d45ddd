"""The URDF visuals of a robot (meshes and primitives placed in their links), for replay and export."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from balance_harness.logs.reader import TrialLog
from balance_harness.models.inertial import rpy_to_matrix


@dataclass(frozen=True)
class Visual:
    """One URDF ``<visual>`` of a link.

    Attributes:
        link: link name.
        kind: ``"mesh"``, ``"box"``, ``"cylinder"`` or ``"sphere"``.
        rotation: visual origin rotation, link frame.  # (3, 3)
        translation: visual origin translation, link frame [m].  # (3,)
        path: mesh file (``kind == "mesh"``).
        scale: mesh scale [-].  # (3,)
        size: box size [m] (3,), cylinder (radius, length), sphere (radius,).
    """

    link: str
    kind: str
    rotation: np.ndarray
    translation: np.ndarray
    path: Path | None = None
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    size: tuple[float, ...] = ()


def _floats(text: str | None, n: int, default: float) -> list[float]:
    if not text:
        return [default] * n
    vals = [float(x) for x in text.split()]
    return vals if len(vals) == n else [default] * n


def urdf_visuals(urdf_text: str, resolve: Any) -> list[Visual]:
    """The ``<visual>`` elements of a URDF.

    Args:
        urdf_text: URDF XML.
        resolve: ``uri -> Path`` for mesh file names (``RobotDescription.mesh_path``).
    """
    out = []
    for link in ET.fromstring(urdf_text).findall("link"):
        name = link.get("name", "")
        for vis in link.findall("visual"):
            org = vis.find("origin")
            rot = rpy_to_matrix(_floats(org.get("rpy") if org is not None else None, 3, 0.0))
            tr = np.array(_floats(org.get("xyz") if org is not None else None, 3, 0.0))
            geom = vis.find("geometry")
            if geom is None or len(geom) == 0:
                continue
            g = geom[0]
            if g.tag == "mesh":
                sx, sy, sz = _floats(g.get("scale"), 3, 1.0)
                out.append(
                    Visual(
                        name, "mesh", rot, tr, path=Path(resolve(g.get("filename", ""))), scale=(sx, sy, sz)
                    )
                )
            elif g.tag == "box":
                out.append(Visual(name, "box", rot, tr, size=tuple(_floats(g.get("size"), 3, 0.0))))
            elif g.tag == "cylinder":
                size = (float(g.get("radius", 0)), float(g.get("length", 0)))
                out.append(Visual(name, "cylinder", rot, tr, size=size))
            elif g.tag == "sphere":
                out.append(Visual(name, "sphere", rot, tr, size=(float(g.get("radius", 0)),)))
    return out


def robot_visuals(log: TrialLog) -> list[Visual]:
    """The URDF visuals of the log's robot ([] with a warning when its description cannot be read)."""
    from balance_harness.models.robot import RobotError, get_robot
    from balance_harness.pictures.derive import robot_name

    try:
        robot = get_robot(robot_name(log))
        return urdf_visuals(robot.urdf_path.read_text(), robot.mesh_path)
    except (RobotError, OSError, ET.ParseError) as exc:
        print(f"warning: no robot meshes ({exc}); showing the bodies' poses only", file=sys.stderr)
        return []
