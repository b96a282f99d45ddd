"""Robot descriptions: where the URDF/SRDF live, which frames matter, and the sole geometry.

The robot is a parameter of every experiment. A robot is one :class:`RobotDescription` entry in
:data:`ROBOTS`; adding another robot is adding an entry, not forking the code.

Talos comes from the installed ``example-robot-data`` package. Its wheel ships no Python loader, so the
files are found from the package's install location (``<site-packages>/cmeel.prefix/share/...``).
Nothing is downloaded at run time.
"""

from __future__ import annotations

import functools
import importlib.metadata
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

import numpy as np


class RobotError(ValueError):
    """A robot name, file or frame that does not exist."""


@dataclass(frozen=True)
class JointLimits:
    """Limits of the actuated joints, in Pinocchio's joint order.

    Attributes:
        names: actuated joint names, Pinocchio order.  # (na,)
        lower: position lower bounds [rad].  # (na,)
        upper: position upper bounds [rad].  # (na,)
        velocity: velocity bounds [rad/s].  # (na,)
        effort: torque bounds [N·m].  # (na,)
    """

    names: tuple[str, ...]
    lower: np.ndarray
    upper: np.ndarray
    velocity: np.ndarray
    effort: np.ndarray


@dataclass(frozen=True)
class RobotDescription:
    """Everything the harness needs to know about one robot.

    Attributes:
        name: registry key, e.g. ``"talos"``.
        package: the installed distribution holding the files (``example-robot-data``).
        urdf_relpath: URDF path relative to the package's ``share/example-robot-data/robots``.
        srdf_relpath: SRDF path, same root.
        root_link: the floating-base link (gets a free joint in MuJoCo).
        sole_links: link names of the left and right soles (frame origin on the sole plane).
        hand_link: link used for the reaching task.
        sole_x: sole rectangle extent along the sole frame x axis, (back, front) [m].
        sole_y: sole rectangle extent along the sole frame y axis, (right, left) [m].
        sim_sole_x: extent of the simulated sole box along x [m] (None: ``sole_x``); the true foot.
        sim_sole_y: extent of the simulated sole box along y [m] (None: ``sole_y``).
        reference_posture: SRDF ``group_state`` used as initial and posture-task reference.
    """

    name: str
    package: str
    urdf_relpath: str
    srdf_relpath: str
    root_link: str
    sole_links: tuple[str, str]
    hand_link: str
    sole_x: tuple[float, float]
    sole_y: tuple[float, float]
    sim_sole_x: tuple[float, float] | None = None
    sim_sole_y: tuple[float, float] | None = None
    reference_posture: str = "half_sitting"

    @property
    def share_dir(self) -> Path:
        """Directory holding the package's ``robots/`` tree."""
        return _package_robots_dir(self.package)

    @property
    def urdf_path(self) -> Path:
        """Absolute path of the URDF file."""
        p = self.share_dir / self.urdf_relpath
        if not p.is_file():
            raise RobotError(f"robot '{self.name}': URDF not found at {p}")
        return p

    @property
    def srdf_path(self) -> Path:
        """Absolute path of the SRDF file."""
        p = self.share_dir / self.srdf_relpath
        if not p.is_file():
            raise RobotError(f"robot '{self.name}': SRDF not found at {p}")
        return p

    def sole_corners(self) -> np.ndarray:
        """Corners of the sole rectangle in the sole frame, counter-clockwise.

        Returns:
            Corner positions [m].  # (4, 3)
        """
        xb, xf = self.sole_x
        yr, yl = self.sole_y
        return np.array([[xb, yr, 0.0], [xf, yr, 0.0], [xf, yl, 0.0], [xb, yl, 0.0]])

    def mesh_path(self, uri: str) -> Path:
        """Resolve a ``package://`` mesh URI of the URDF to a file of the installed package."""
        prefix = "package://example-robot-data/robots/"
        if uri.startswith(prefix):
            return self.share_dir / uri[len(prefix) :]
        return Path(uri)


@functools.cache
def _package_robots_dir(package: str) -> Path:
    """Find ``share/example-robot-data/robots`` of an installed (cmeel) distribution."""
    try:
        dist = importlib.metadata.distribution(package)
    except importlib.metadata.PackageNotFoundError as exc:
        raise RobotError(f"package '{package}' is not installed (pip install {package})") from exc
    marker = "share/example-robot-data/robots/"
    for f in dist.files or ():
        full = str(dist.locate_file(f))
        if marker in full:
            return Path(full.split(marker, 1)[0] + marker).resolve()
    raise RobotError(f"package '{package}' has no share/example-robot-data/robots directory")


ROBOTS: dict[str, RobotDescription] = {
    "talos": RobotDescription(
        name="talos",
        package="example-robot-data",
        urdf_relpath="talos_data/robots/talos_reduced.urdf",
        srdf_relpath="talos_data/srdf/talos.srdf",
        root_link="base_link",
        sole_links=("left_sole_link", "right_sole_link"),
        hand_link="wrist_right_ft_tool_link",
        # The controllers' sole rectangle is the flat part of the Talos foot; the simulated foot is the
        # bounding box of its collision mesh (ankle_X_collision.stl: x in [-0.1163, 0.1046],
        # y in ±0.0672 m at z = -0.107 m), a few millimetres larger on every side.
        sole_x=(-0.11, 0.10),
        sole_y=(-0.062, 0.062),
        sim_sole_x=(-0.1163, 0.1046),
        sim_sole_y=(-0.0672, 0.0672),
    ),
}


def get_robot(name: str) -> RobotDescription:
    """Look a robot up in the registry.

    Raises:
        RobotError: the name is not registered; the message lists the known robots.
    """
    try:
        return ROBOTS[name]
    except KeyError:
        raise RobotError(f"unknown robot '{name}'; known robots: {', '.join(sorted(ROBOTS))}") from None


def read_group_state(srdf_path: Path, state: str) -> dict[str, list[float]]:
    """Read a ``group_state`` of an SRDF as ``{joint name: values}``.

    Raises:
        RobotError: the state does not exist; the message lists those that do.
    """
    root = ET.parse(srdf_path).getroot()
    found = []
    for gs in root.iter("group_state"):
        found.append(gs.get("name", ""))
        if gs.get("name") == state:
            return {
                j.get("name", ""): [float(x) for x in j.get("value", "").split()] for j in gs.iter("joint")
            }
    raise RobotError(f"SRDF {srdf_path.name} has no group_state '{state}'; it has: {', '.join(found)}")
