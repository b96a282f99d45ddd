r"""The robust TSID controllers (paper §3 and its §5.1 extension): robust capture-point inequalities.

Everything in the QP is the classic controller's (:class:`balance_harness.controllers.tsid.TSIDController`)
except the capture-point rows of eq. (2), ``γ B J_com v̇ ≤ b − B (c + α ċ + γ J̇_com v)``, whose right-hand
side is lowered by a robust offset per row (eqs. 3b, 5; :mod:`balance_harness.controllers.robust_bound`):

* **robust** (``RobustTSIDController``, the paper's controller): the offset bounds the CoM term,
  ``max_{φ∈U} B_j c^{xy}(φ) − B_j c^{xy}(φ̂)``.
* **robust+** (``RobustPlusTSIDController``, named as future work in the paper's §5.1): the offset bounds
  the CoM and the CoM-velocity terms together, ``max_{φ∈U} B_j (c + α ċ)(φ) − B_j (c + α ċ)(φ̂)``: ċ is a
  mass-weighted mean of the link CoM velocities ``v_i + ω_i × R_i c_i``, a ratio of functions linear in
  ``(m_i, m_i c_i)`` like the CoM, so the same exact method applies.

What stays unbounded (computed with the nominal parameters ``φ̂``, as in the paper): the Jacobian term
``D(φ) v̇ = γ B J_com(φ) v̇`` and the drift ``γ B J̇_com(φ) v``; ``ω(φ) = sqrt(g / c_z(φ))`` (hence α and γ);
and the mass matrix ``M(φ)`` and bias forces ``h(φ)`` of the dynamics (3a).

The polytopes ``U_i`` come from the uncertainty bounds the controller is told (mass ±``mass_error_pct``,
CoM box ±``com_error_mm``), never from the sampled errors of the true robot. They are built once, before
the loop.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from balance_harness.controllers.blocks import TickTerms
from balance_harness.controllers.kinematics import LinkKinematics
from balance_harness.controllers.params import param
from balance_harness.controllers.robust_bound import (
    LinkPolytope,
    RobustBound,
    box_polytopes,
    com_affine,
    com_velocity_affine,
)
from balance_harness.controllers.tsid import TSIDConfig, TSIDController
from balance_harness.models.nominal import NominalModel


@dataclass(frozen=True)
class RobustConfig(TSIDConfig):
    """Parameters of the robust controllers: the TSID ones (:class:`TSIDConfig`) and the bound's method."""

    bound: str = param(
        "exact",
        "the robust bound: 'exact' (worst case of the true mass-weighted CoM ratio) or 'paper' (eqs. 4–6 as "
        "written, total mass taken as known)",
        choices=("exact", "paper"),
    )


class RobustTSIDController(TSIDController):
    """Classic TSID with the robust CoM capture-point rows (paper eqs. 3b–6).

    Args:
        nominal: the nominal model.
        config: controller parameters (shared with the classic controller).
        mass_error_pct: assumed mass error bound [%].
        com_error_mm: assumed CoM error bound per axis [mm].
        polytopes: explicit per-link polytopes (overrides the box bounds), e.g. general polytopes.
        method: the bound, ``"exact"`` (the worst case of the true mass-weighted ratio) or ``"paper"``
            (eqs. 4–6 as written, the total mass taken as known).
    """

    name = "robust"

    def __init__(
        self,
        nominal: NominalModel,
        config: TSIDConfig,
        mass_error_pct: float,
        com_error_mm: float,
        polytopes: list[LinkPolytope] | None = None,
        method: str = "exact",
    ) -> None:
        super().__init__(nominal, config)
        self.mass_error_pct = mass_error_pct
        self.com_error_mm = com_error_mm
        self.bound = RobustBound(
            nominal, polytopes or box_polytopes(nominal, mass_error_pct, com_error_mm), method
        )
        self.links = LinkKinematics(nominal)
        n = len(nominal.links)
        self._a = np.zeros((n, 2))  # a_i [m]
        self._g = np.zeros((n, 2, 3))  # G_i
        self._y = np.zeros(2)  # y(φ̂) [m]

    def _bounded_point(self, terms: TickTerms, alpha: float) -> None:
        """Fill ``_a``, ``_g`` (this tick's per-link maps of the CoM) and ``_y`` = ``c(φ̂)``."""
        k = self.links
        k.update(terms.q, terms.v)
        com_affine(k.pos, k.rot, self._a, self._g)
        self._y[:] = terms.com[:2]

    def _robust_offsets(self, terms: TickTerms, alpha: float) -> np.ndarray:
        """Per-row robust offsets [m] (eq. 5), into ``terms.offsets``."""
        self._bounded_point(terms, alpha)
        self.bound.offsets_into(self._a, self._g, self._y, terms.B, terms.ns, terms.offsets)
        terms.offsets[terms.ns :] = 0.0
        return terms.offsets


class RobustPlusTSIDController(RobustTSIDController):
    """Robust TSID whose capture-point rows bound ``c + α ċ`` together (robust+; module docstring).

    Args: as :class:`RobustTSIDController`.
    """

    name = "robust_plus"

    def _bounded_point(self, terms: TickTerms, alpha: float) -> None:
        """The maps of ``c + α ċ`` (the links' velocities too) and ``_y`` = ``(c + α ċ)(φ̂)``."""
        k = self.links
        k.update(terms.q, terms.v, velocities=True)
        com_velocity_affine(k.pos, k.rot, k.lin, k.ang, alpha, self._a, self._g)
        self._y[:] = terms.com[:2] + alpha * terms.com_vel[:2]
