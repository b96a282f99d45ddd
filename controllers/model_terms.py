"""The nominal model's Pinocchio terms of one control tick in one compiled call (``_model_terms.cpp``).

Every tick :class:`balance_harness.controllers.tsid.TSIDController` needs ``computeAllTerms``, the CoM at the
acceleration level (at ``v̇ = 0``) and, for the two soles and the hand, their frame Jacobians, accelerations
and placements (``LOCAL_WORLD_ALIGNED``): eleven calls through Pinocchio's Python bindings, each paying the
bindings' overhead (together about 40 µs a tick, `docs/performance.md`). :class:`ModelTerms` makes the same
calls from C++, on its own copy of the model, into arrays it owns. They are the bindings' own calls (the
same ``libpinocchio``), so the results are the same bit for bit (``tests/test_model_terms.py``).

The extension is compiled when the project is installed (``setup.py``; ``make demo`` does it) against the
``pin`` of the build environment, pinned to ``constraints.txt``'s version; ``pinocchio`` is imported first,
which loads the library the extension links.
"""

from __future__ import annotations

import numpy as np
import pinocchio as pin  # first: it loads libpinocchio_default, which the extension links

try:
    from balance_harness.controllers import _model_terms
except ImportError as exc:  # not built: an install without the compiled part
    raise ImportError(
        "balance_harness.controllers._model_terms (the compiled model terms) is not built: install the "
        "project with "
        f"`pip install -e .` (`make demo` does), which compiles it ({exc})"
    ) from exc

if _model_terms.PINOCCHIO_VERSION != pin.__version__:
    raise ImportError(
        f"balance_harness.controllers._model_terms was built against Pinocchio "
        f"{_model_terms.PINOCCHIO_VERSION}, but "
        f"Pinocchio {pin.__version__} is installed: reinstall the project (`pip install -e .`) with "
        "constraints.txt's versions"
    )


class ModelTerms:
    """The Pinocchio terms of a tick, for two sole frames and a hand frame, written in place.

    Args:
        model: the nominal model (copied).
        feet: the two sole frames' ids.
        hand: the hand frame's id (:meth:`set_hand` changes it).

    Attributes:
        M: joint-space inertia matrix, its upper triangle as ``computeAllTerms`` leaves it (the lower
            is not written: :func:`balance_harness.controllers.kernels.tick_terms` mirrors the upper)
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
        ValueError: a frame id not in the model.
    """

    def __init__(self, model: pin.Model, feet: tuple[int, int], hand: int) -> None:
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
        self._ext_out = out  # name → the array the extension writes
        soles = (int(feet[0]), int(feet[1]))
        self._ext = _model_terms.ModelTerms(model.saveToString(), soles, int(hand), out)

    def set_hand(self, hand: int) -> None:
        """The hand frame of the next ticks (the reach task's).

        Raises:
            ValueError: a frame id not in the model.
        """
        self._ext.set_hand(int(hand))

    def compute(self, q: np.ndarray, v: np.ndarray) -> None:
        """The terms at ``(q, v)`` (Pinocchio conventions), into the attributes.

        Args:
            q: configuration.  # (nq,)
            v: velocity.  # (nv,)

        Raises:
            ValueError: ``q`` or ``v`` of another size than the model's.
        """
        self._ext.compute(q, v)
