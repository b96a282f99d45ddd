"""The nominal model's Pinocchio terms of one control tick, in one call, by one of two implementations.

Every tick :class:`balance_harness.controllers.tsid.TSIDController` needs ``computeAllTerms``, the CoM at the
acceleration level (at ``v̇ = 0``) and, for the two soles and the hand, their frame Jacobians, accelerations
and placements (``LOCAL_WORLD_ALIGNED``): eleven calls to Pinocchio. :class:`ModelTerms` makes them on its
own copy of the model and writes the results into arrays it owns, by one of two implementations, chosen
once, when this module is imported (:data:`BACKEND`):

- ``"compiled"``: the optional extension ``_model_terms.cpp`` makes the calls from Pinocchio's C++ API,
  without the Python bindings' overhead on each call (`docs/performance.md`). It is compiled when the
  project is installed (``setup.py``; ``make demo`` does it) against the ``pin`` of the build environment,
  pinned to ``constraints.txt``'s version, and links its ``libpinocchio_default`` (``pinocchio`` is imported
  first, which loads that library). It is used only when it imports and was built against the installed
  Pinocchio's version.
- ``"python"``: the same calls through Pinocchio's Python bindings, slower per tick. It runs when the
  extension is not built (an install with ``BALANCE_HARNESS_NO_EXTENSION=1``, or without a compiler), when
  it was built against another Pinocchio than the installed one, or when the environment variable
  ``BALANCE_HARNESS_MODEL_TERMS=python`` asks for it (``=compiled`` refuses to run without the extension,
  an ImportError; unset or ``auto``: the extension when it can be used).

Both call the same ``libpinocchio``, so under one Pinocchio their terms are the same bit for bit, but for
the lower triangle of ``M``, which neither defines (``tests/test_model_terms.py``). The first
:class:`ModelTerms` of a process logs one line (:data:`NOTICE`, logger ``balance_harness``): a warning when
the Python implementation runs, saying why; at the info level when the extension runs.
"""

from __future__ import annotations

import logging
import os
from types import ModuleType
from typing import Literal, Protocol

import numpy as np
import pinocchio as pin  # first: it loads libpinocchio_default, which the extension links

__all__ = ["BACKEND", "ENV_VAR", "NOTICE", "ModelTerms"]

#: the environment variable that chooses the implementation: ``python``, ``compiled`` or ``auto`` (unset)
ENV_VAR = "BALANCE_HARNESS_MODEL_TERMS"

Backend = Literal["compiled", "python"]

_log = logging.getLogger("balance_harness")


def _load_extension() -> tuple[ModuleType | None, str]:
    """The compiled extension if it can be used with the installed Pinocchio, else None; and why."""
    import importlib.util

    name = "balance_harness.controllers._model_terms"
    if importlib.util.find_spec(name) is None:
        return None, (
            f"the compiled extension {name} is not built (installed with BALANCE_HARNESS_NO_EXTENSION=1, or "
            "its build failed: reinstall with a C++17 compiler to build it)"
        )
    try:
        from balance_harness.controllers import _model_terms
    except ImportError as exc:  # built, but not loadable (e.g. against another libpinocchio)
        why = " ".join(str(exc).split())
        return None, f"the compiled extension {name} does not load ({why})"
    if _model_terms.PINOCCHIO_VERSION != pin.__version__:
        return None, (
            f"the compiled extension balance_harness.controllers._model_terms was built against Pinocchio "
            f"{_model_terms.PINOCCHIO_VERSION}, but Pinocchio {pin.__version__} is installed"
        )
    return _model_terms, f"built against the installed Pinocchio {pin.__version__}"


def _choose(env: str) -> tuple[Backend, ModuleType | None, str]:
    """The implementation for the value ``env`` of :data:`ENV_VAR`: its name, the extension, the notice.

    Raises:
        ImportError: an unknown value, or ``compiled`` without a usable extension.
    """
    choice = env.strip().lower() or "auto"
    if choice not in ("auto", "compiled", "python"):
        raise ImportError(f"{ENV_VAR}={env!r} is not allowed: python, compiled or auto (or unset)")
    if choice == "python":  # the extension is not even loaded
        return "python", None, f"{ENV_VAR}=python"
    ext, why = _load_extension()
    if ext is not None:
        return "compiled", ext, why
    if choice == "compiled":
        raise ImportError(
            f"{ENV_VAR}=compiled, but {why}: reinstall the project (`pip install -e .`, `make demo`) with "
            "constraints.txt's versions and a C++ compiler"
        )
    return "python", None, why


def _notice(backend: Backend, why: str) -> str:
    if backend == "compiled":
        return f"balance_harness: the model terms run in the compiled extension ({why})"
    return f"balance_harness: the model terms run through Pinocchio's Python bindings, slower per tick: {why}"


_backend, _EXT, _why = _choose(os.environ.get(ENV_VAR, ""))
#: the implementation :class:`ModelTerms` uses: ``"compiled"`` (the extension) or ``"python"``
BACKEND: Backend = _backend
#: the line logged once per process, at the first :class:`ModelTerms`: which implementation runs and why
NOTICE = _notice(_backend, _why)
_announced = False


class _Impl(Protocol):
    def set_hand(self, hand: int) -> None: ...
    def compute(self, q: np.ndarray, v: np.ndarray) -> None: ...


def _check_frame(model: pin.Model, f: int) -> None:
    if not 0 <= f < model.nframes:
        raise ValueError(f"ModelTerms: no frame {f} in the model")


class _PythonTerms:
    """The extension's calls, in its order, through Pinocchio's Python bindings, into the same arrays."""

    def __init__(
        self, model: pin.Model, feet: tuple[int, int], hand: int, out: dict[str, np.ndarray]
    ) -> None:
        self._model = pin.Model(model)
        self._data = self._model.createData()
        for f in (*feet, hand):
            _check_frame(self._model, f)
        self._feet = feet
        self._hand = hand
        self._out = out
        self._feet_out = tuple(
            (out["J_feet"][k], out["a_feet"][k], out["H_feet"][k]) for k in range(2)
        )  # views, once

    def set_hand(self, hand: int) -> None:
        _check_frame(self._model, hand)
        self._hand = hand

    def compute(self, q: np.ndarray, v: np.ndarray) -> None:
        m, d, o = self._model, self._data, self._out
        q = np.asarray(q, dtype=np.float64)
        v = np.asarray(v, dtype=np.float64)
        if q.shape != (m.nq,) or v.shape != (m.nv,):
            raise ValueError(f"ModelTerms.compute: q must have shape ({m.nq},) and v ({m.nv},)")
        pin.computeAllTerms(m, d, q, v)
        pin.centerOfMass(m, d, pin.KinematicLevel.ACCELERATION, False)
        o["M"][:] = d.M
        o["nle"][:] = d.nle
        o["Jcom"][:] = d.Jcom
        com = o["com"]
        com[0] = d.com[0]
        com[1] = d.vcom[0]
        com[2] = d.acom[0]
        lwa = pin.LOCAL_WORLD_ALIGNED
        for f, (jac, acc, placement) in zip(self._feet, self._feet_out, strict=True):
            jac[:] = pin.getFrameJacobian(m, d, f, lwa)
            acc[:] = pin.getFrameAcceleration(m, d, f, lwa).vector
            placement[:] = pin.updateFramePlacement(m, d, f).homogeneous
        hand = self._hand
        o["J_hand"][:] = pin.getFrameJacobian(m, d, hand, lwa)
        o["a_hand"][:] = pin.getFrameClassicalAcceleration(m, d, hand, lwa).linear
        o["p_hand"][:] = pin.updateFramePlacement(m, d, hand).translation


class ModelTerms:
    """The Pinocchio terms of a tick, for two sole frames and a hand frame, written in place.

    Args:
        model: the nominal model (copied).
        feet: the two sole frames' ids.
        hand: the hand frame's id (:meth:`set_hand` changes it).
        backend: the implementation, ``"compiled"`` or ``"python"``; by default :data:`BACKEND` (and then
            the first of a process logs :data:`NOTICE`).

    Attributes:
        backend: the implementation of this instance.
        M: joint-space inertia matrix; its upper triangle as ``computeAllTerms`` leaves it (the lower is
            not defined: :func:`balance_harness.controllers.kernels.tick_terms` mirrors the upper)
            [kg, kg·m, kg·m²].  # (nv, nv)
        nle: nonlinear effects ``h(q, v)`` [N, N·m].  # (nv,)
        Jcom: CoM Jacobian.  # (3, nv)
        com: rows: the CoM [m], its velocity [m/s], its acceleration at ``v̇ = 0`` [m/s²].  # (3, 3)
        J_feet: the soles' frame Jacobians, ``LOCAL_WORLD_ALIGNED``.  # (2, 6, nv)
        a_feet: the soles' spatial accelerations at ``v̇ = 0``, ``(linear, angular)``, same axes.  # (2, 6)
        H_feet: the soles' placements, homogeneous.  # (2, 4, 4)
        J_hand: the hand frame's Jacobian, ``LOCAL_WORLD_ALIGNED``.  # (6, nv)
        a_hand: its classical linear acceleration at ``v̇ = 0`` [m/s²].  # (3,)
        p_hand: its position [m].  # (3,)

    Raises:
        ValueError: a frame id not in the model; an unknown ``backend``.
        RuntimeError: ``backend="compiled"`` without a usable extension.
    """

    def __init__(
        self, model: pin.Model, feet: tuple[int, int], hand: int, backend: Backend | None = None
    ) -> None:
        global _announced
        nv = model.nv
        self.M = np.zeros((nv, nv))
        self.nle = np.zeros(nv)
        self.Jcom = np.zeros((3, nv))
        self.com = np.zeros((3, 3))
        self.J_feet = np.zeros((2, 6, nv))
        self.a_feet = np.zeros((2, 6))
        self.H_feet = np.zeros((2, 4, 4))
        self.J_hand = np.zeros((6, nv))
        self.a_hand = np.zeros(3)
        self.p_hand = np.zeros(3)
        out = {
            "M": self.M,
            "nle": self.nle,
            "Jcom": self.Jcom,
            "com": self.com,
            "J_feet": self.J_feet,
            "a_feet": self.a_feet,
            "H_feet": self.H_feet,
            "J_hand": self.J_hand,
            "a_hand": self.a_hand,
            "p_hand": self.p_hand,
        }
        self._out = out  # name → the array the implementation writes
        soles = (int(feet[0]), int(feet[1]))
        self.backend: Backend = BACKEND if backend is None else backend
        self._impl: _Impl
        if self.backend == "compiled":
            if _EXT is None:
                raise RuntimeError(f"ModelTerms: no compiled model terms: {_why}")
            self._impl = _EXT.ModelTerms(model.saveToString(), soles, int(hand), out)
        elif self.backend == "python":
            self._impl = _PythonTerms(model, soles, int(hand), out)
        else:
            raise ValueError(f"ModelTerms: backend {self.backend!r} is not allowed: 'compiled' or 'python'")
        if backend is None and not _announced:
            _announced = True
            _log.log(logging.INFO if BACKEND == "compiled" else logging.WARNING, "%s", NOTICE)

    def set_hand(self, hand: int) -> None:
        """The hand frame of the next ticks (the reach task's).

        Raises:
            ValueError: a frame id not in the model.
        """
        self._impl.set_hand(int(hand))

    def compute(self, q: np.ndarray, v: np.ndarray) -> None:
        """The terms at ``(q, v)`` (Pinocchio conventions), into the attributes.

        Args:
            q: configuration.  # (nq,)
            v: velocity.  # (nv,)

        Raises:
            ValueError: ``q`` or ``v`` of another size than the model's.
        """
        self._impl.compute(q, v)
