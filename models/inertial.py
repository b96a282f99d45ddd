"""Per-link inertial-parameter errors: sampling, JSON files, and the perturbed URDF.

The paper (§4.1) draws mass errors as a percentage of the real value and CoM errors in metres, both
uniform. :class:`InertialErrors` holds, for each moving link, a mass scale ``s`` (true mass
``s · m̂``) and a CoM offset ``δ`` (true CoM ``ĉ + δ``, link frame [m]). The rotational inertia about the
CoM is scaled with the mass (``I = s · Î``), so the link's shape is unchanged.

"Moving links" are the child link of every non-fixed joint plus the root link; links attached by fixed
joints (sensors, sole plates, gripper parts) keep their nominal inertia.
"""

from __future__ import annotations

import fnmatch
import functools
import hashlib
import json
import math
import xml.etree.ElementTree as ET
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

_INERTIA_KEYS = ("ixx", "ixy", "ixz", "iyy", "iyz", "izz")


#: the largest seed (63 bits, as ``balance_harness.errors.SEED_MAX``, which the command line checks)
SEED_MAX = 2**63 - 1


class InertialErrorsError(ValueError):
    """Invalid inertial errors (bad bound, unknown link, malformed file)."""


@dataclass(frozen=True)
class LinkInertial:
    """Nominal inertial parameters of one URDF link.

    Attributes:
        mass: link mass [kg].
        com: centre of mass in the link frame [m].  # (3,)
        rotation: rotation of the URDF inertial frame w.r.t. the link frame.  # (3, 3)
        inertia: rotational inertia about the CoM, in the inertial frame [kg·m²].  # (3, 3)
    """

    mass: float
    com: np.ndarray
    rotation: np.ndarray
    inertia: np.ndarray


def rpy_to_matrix(rpy: Iterable[float]) -> np.ndarray:
    """URDF roll-pitch-yaw (fixed axes x, y, z) to a rotation matrix ``Rz(y) Ry(p) Rx(r)``."""
    r, p, y = rpy
    cr, sr, cp, sp, cy, sy = math.cos(r), math.sin(r), math.cos(p), math.sin(p), math.cos(y), math.sin(y)
    return np.array(
        [
            [cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr],
            [sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr],
            [-sp, cp * sr, cp * cr],
        ]
    )


def _floats(s: str | None, n: int, default: float = 0.0) -> list[float]:
    if s is None:
        return [default] * n
    vals = [float(x) for x in s.split()]
    if len(vals) != n:
        raise InertialErrorsError(f"expected {n} numbers, got '{s}'")
    return vals


def parse_urdf_inertials(urdf_text: str) -> dict[str, LinkInertial]:
    """Read every link's ``<inertial>`` from URDF text (links without one have zero mass)."""
    root = ET.fromstring(urdf_text)
    out: dict[str, LinkInertial] = {}
    for link in root.findall("link"):
        name = link.get("name", "")
        ine = link.find("inertial")
        if ine is None:
            out[name] = LinkInertial(0.0, np.zeros(3), np.eye(3), np.zeros((3, 3)))
            continue
        origin = ine.find("origin")
        xyz = _floats(origin.get("xyz") if origin is not None else None, 3)
        rpy = _floats(origin.get("rpy") if origin is not None else None, 3)
        mass_el = ine.find("mass")
        mass = float(mass_el.get("value", "0")) if mass_el is not None else 0.0
        i_el = ine.find("inertia")
        c = {k: float(i_el.get(k, "0")) if i_el is not None else 0.0 for k in _INERTIA_KEYS}
        inertia = np.array(
            [
                [c["ixx"], c["ixy"], c["ixz"]],
                [c["ixy"], c["iyy"], c["iyz"]],
                [c["ixz"], c["iyz"], c["izz"]],
            ]
        )
        out[name] = LinkInertial(mass, np.array(xyz), rpy_to_matrix(rpy), inertia)
    return out


@functools.cache  # one robot per process in a batch: computed once, not per trial
def moving_links(urdf_text: str, root_link: str) -> tuple[str, ...]:
    """Names of the links that carry an uncertain inertia: the root and every non-fixed joint's child.

    Each is the link of one rigid body of the robot (the links welded to it by fixed joints move with it).
    A massless one (Romeo's ``base_link``, whose mass is in ``body``, welded to it) is replaced by the
    heaviest link welded to it, and left out if none has mass. Returned in URDF document order (root
    first).
    """
    root = ET.fromstring(urdf_text)
    mass = {n: li.mass for n, li in parse_urdf_inertials(urdf_text).items()}
    welded: dict[str, list[str]] = {}
    for j in root.findall("joint"):
        parent, child = j.find("parent"), j.find("child")
        if j.get("type") == "fixed" and parent is not None and child is not None:
            welded.setdefault(parent.get("link", ""), []).append(child.get("link", ""))

    def carrier(link: str) -> str | None:
        if mass.get(link, 0.0) > 0.0:
            return link
        group, todo = [], list(welded.get(link, []))
        while todo:
            n = todo.pop(0)
            group.append(n)
            todo.extend(welded.get(n, []))
        heavy = [n for n in group if mass.get(n, 0.0) > 0.0]
        return max(heavy, key=lambda n: mass[n]) if heavy else None

    names = [root_link]
    for j in root.findall("joint"):
        if j.get("type") != "fixed":
            child = j.find("child")
            if child is not None:
                names.append(child.get("link", ""))
    return tuple(c for c in (carrier(n) for n in names) if c is not None)


@dataclass(frozen=True)
class LinkError:
    """Error of one link: true mass = ``mass_scale`` × nominal; true CoM = nominal + ``com_offset``.

    Attributes:
        mass_scale: multiplicative mass error [-], > 0.
        com_offset: CoM offset in the link frame [m].  # (3,)
    """

    mass_scale: float
    com_offset: tuple[float, float, float]


@dataclass(frozen=True)
class InertialErrors:
    """Inertial errors of the true robot, per moving link. Links absent keep their nominal values.

    Attributes:
        links: ``{URDF link name: LinkError}``.
    """

    links: Mapping[str, LinkError]

    @staticmethod
    def zero() -> InertialErrors:
        """No error at all (the true robot is the nominal robot)."""
        return InertialErrors({})

    @staticmethod
    def sample(
        link_names: Iterable[str],
        mass_error_pct: float,
        com_error_mm: float,
        seed: int | np.random.Generator,
        exact_com: Iterable[str] = (),
    ) -> InertialErrors:
        """Draw errors uniformly (paper §4.1).

        Args:
            link_names: the moving links, in a fixed order (the order defines the random stream).
            mass_error_pct: mass bound: ``mass_scale`` uniform in ``1 ± mass_error_pct/100`` [%].
            com_error_mm: CoM bound: each axis of ``com_offset`` uniform in ``±com_error_mm`` [mm].
            seed: integer seed or a numpy Generator.
            exact_com: links whose CoM is left exact (an ablation); the random stream is drawn as without
                them, so every other link gets the same errors.

        Raises:
            InertialErrorsError: a negative bound, a mass bound ≥ 100 %, or a seed outside [0, 2**63 − 1].
        """
        check_bounds(mass_error_pct, com_error_mm)
        if not isinstance(seed, np.random.Generator) and not 0 <= seed <= SEED_MAX:
            raise InertialErrorsError(f"seed {seed!r} is not allowed: a seed is an integer in [0, 2**63 - 1]")
        rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
        names = list(link_names)
        scales = 1.0 + rng.uniform(-1.0, 1.0, size=len(names)) * (mass_error_pct / 100.0)
        offsets = rng.uniform(-1.0, 1.0, size=(len(names), 3)) * (com_error_mm / 1000.0)
        exact = set(exact_com)
        offsets[[i for i, n in enumerate(names) if n in exact]] = 0.0
        return InertialErrors(
            {
                n: LinkError(float(s), (float(o[0]), float(o[1]), float(o[2])))
                for n, s, o in zip(names, scales, offsets, strict=True)
            }
        )

    def validate(self, link_names: Iterable[str]) -> None:
        """Check that every link named here exists.

        Raises:
            InertialErrorsError: names a link the robot lacks, or a non-positive mass scale.
        """
        known = set(link_names)
        unknown = sorted(set(self.links) - known)
        if unknown:
            raise InertialErrorsError(
                f"errors name link(s) the robot lacks: {', '.join(unknown)}; moving links are: "
                f"{', '.join(sorted(known))}"
            )
        for n, e in self.links.items():
            if not (e.mass_scale > 0.0 and math.isfinite(e.mass_scale)):
                raise InertialErrorsError(f"link '{n}': mass_scale={e.mass_scale} must be finite and > 0")
            if not all(math.isfinite(x) for x in e.com_offset):
                raise InertialErrorsError(f"link '{n}': com_offset={e.com_offset} must be finite")

    def max_abs(self) -> tuple[float, float]:
        """Largest ``|mass_scale − 1|`` [%] and largest ``|com_offset|`` component [mm]."""
        if not self.links:
            return 0.0, 0.0
        m = max(abs(e.mass_scale - 1.0) for e in self.links.values()) * 100.0
        c = max(max(abs(x) for x in e.com_offset) for e in self.links.values()) * 1000.0
        return m, c

    def to_dict(self) -> dict[str, dict[str, dict[str, object]]]:
        """The JSON form ``{"links": {name: {"mass_scale": s, "com_offset": [dx, dy, dz]}}}``."""
        return {
            "links": {
                n: {"mass_scale": e.mass_scale, "com_offset": list(e.com_offset)}
                for n, e in self.links.items()
            }
        }

    def to_json(self) -> str:
        """Serialize with full float precision (``repr`` round-trips every double)."""
        return json.dumps(self.to_dict(), indent=1, sort_keys=True)

    def digest(self) -> str:
        """Short SHA-256 of the canonical JSON, to tell trials' errors apart."""
        return hashlib.sha256(self.to_json().encode()).hexdigest()[:16]

    @staticmethod
    def from_dict(d: object, source: str = "errors") -> InertialErrors:
        """Parse the JSON form; every malformed entry is an error naming the entry.

        Raises:
            InertialErrorsError: missing ``links``, wrong types or lengths.
        """
        if not isinstance(d, dict) or not isinstance(d.get("links"), dict):
            raise InertialErrorsError(f"{source}: expected an object with a 'links' object")
        links: dict[str, LinkError] = {}
        for name, e in d["links"].items():
            if not isinstance(e, dict):
                raise InertialErrorsError(f"{source}: links.{name} must be an object")
            extra = set(e) - {"mass_scale", "com_offset"}
            if extra:
                raise InertialErrorsError(
                    f"{source}: links.{name} has unknown key(s) {sorted(extra)}; "
                    "allowed: mass_scale, com_offset"
                )
            s = e.get("mass_scale", 1.0)
            off = e.get("com_offset", [0.0, 0.0, 0.0])
            if not isinstance(s, int | float) or isinstance(s, bool):
                raise InertialErrorsError(f"{source}: links.{name}.mass_scale={s!r} must be a number")
            if (
                not isinstance(off, list)
                or len(off) != 3
                or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in off)
            ):
                raise InertialErrorsError(f"{source}: links.{name}.com_offset={off!r} must be 3 numbers [m]")
            links[name] = LinkError(float(s), (float(off[0]), float(off[1]), float(off[2])))
        return InertialErrors(links)

    @staticmethod
    def read(path: str | Path) -> InertialErrors:
        """Read an errors file.

        Raises:
            InertialErrorsError: the file is unreadable, not JSON, or malformed.
        """
        try:
            data = Path(path).read_bytes()
        except OSError as exc:
            raise InertialErrorsError(f"cannot read errors file '{path}': {exc.strerror}") from exc
        try:
            text = data.decode("utf-8")
        except UnicodeDecodeError as exc:
            raise InertialErrorsError(
                f"errors file '{path}' is not UTF-8 text: byte 0x{data[exc.start]:02x} at offset "
                f"{exc.start}: {exc.reason}; a JSON file must be UTF-8"
            ) from exc
        try:
            d = json.loads(text)
        except json.JSONDecodeError as exc:
            raise InertialErrorsError(f"errors file '{path}' is not valid JSON: {exc}") from exc
        return InertialErrors.from_dict(d, source=str(path))

    def write(self, path: str | Path) -> None:
        """Write the errors file (full precision)."""
        Path(path).write_text(self.to_json() + "\n")


def match_links(link_names: Iterable[str], patterns: Iterable[str]) -> tuple[str, ...]:
    """The links whose name matches one of the glob ``patterns`` (``"arm_*"``), in ``link_names`` order.

    Raises:
        InertialErrorsError: a pattern that matches no link (the message lists the links).
    """
    names = list(link_names)
    pats = list(patterns)
    for p in pats:
        if not any(fnmatch.fnmatchcase(n, p) for n in names):
            raise InertialErrorsError(
                f"link pattern {p!r} matches no moving link; moving links: {', '.join(names)}"
            )
    return tuple(n for n in names if any(fnmatch.fnmatchcase(n, p) for p in pats))


def check_bounds(mass_error_pct: float, com_error_mm: float) -> None:
    """Validate uncertainty bounds.

    Raises:
        InertialErrorsError: negative or non-finite bounds, or a mass bound ≥ 100 % (a link of zero mass).
    """
    if not math.isfinite(mass_error_pct) or mass_error_pct < 0.0 or mass_error_pct >= 100.0:
        raise InertialErrorsError(f"mass error {mass_error_pct!r} % is not allowed: must be in [0, 100)")
    if not math.isfinite(com_error_mm) or com_error_mm < 0.0:
        raise InertialErrorsError(f"CoM error {com_error_mm!r} mm is not allowed: must be ≥ 0 and finite")


def perturbed_urdf(urdf_text: str, errors: InertialErrors) -> str:
    """Apply errors to URDF text (used for a perturbed Pinocchio model: a check independent of MuJoCo).

    The inertial origin moves by ``com_offset`` (link frame), the mass and the inertia tensor scale by
    ``mass_scale``. Numbers are written with ``repr`` so nothing is rounded.
    """
    root = ET.fromstring(urdf_text)
    for link in root.findall("link"):
        e = errors.links.get(link.get("name", ""))
        if e is None:
            continue
        ine = link.find("inertial")
        if ine is None:
            continue
        origin = ine.find("origin")
        if origin is None:
            origin = ET.SubElement(ine, "origin")
        xyz = _floats(origin.get("xyz"), 3)
        origin.set("xyz", " ".join(repr(a + b) for a, b in zip(xyz, e.com_offset, strict=True)))
        mass_el = ine.find("mass")
        if mass_el is not None:
            mass_el.set("value", repr(float(mass_el.get("value", "0")) * e.mass_scale))
        i_el = ine.find("inertia")
        if i_el is not None:
            for k in _INERTIA_KEYS:
                i_el.set(k, repr(float(i_el.get(k, "0")) * e.mass_scale))
    return ET.tostring(root, encoding="unicode")
