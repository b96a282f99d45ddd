"""The robust TSID controller (paper §3): capture-point inequalities robust to bounded inertial errors.

Everything in the QP is the classic controller's (:class:`controllers.tsid.TSIDController`) except the
capture-point rows: each row's ``B_j c^{xy}(φ̂)`` is replaced by ``max_{φ∈U} B_j F φ`` (eqs. 3b, 5, 6),
i.e. the row's right-hand side is lowered by the robust offset ``max_{φ∈U} B_j F φ − B_j F φ̂ ≥ 0``.
The polytopes ``U_i`` come from the uncertainty bounds the controller is told (mass ±``mass_error_pct``,
CoM box ±``com_error_mm``), never from the sampled errors of the true robot. They are built once, before
the loop; the per-tick work is the vectorized vertex enumeration of :class:`RobustCoMBound`.
"""

from __future__ import annotations

import numpy as np

from controllers.robust_bound import LinkPolytope, RobustCoMBound, box_polytopes, link_placements
from controllers.tsid import TSIDConfig, TSIDController
from models.nominal import NominalModel


class RobustTSIDController(TSIDController):
    """Classic TSID with the robust capture-point rows.

    Args:
        nominal: the nominal model.
        config: controller parameters (shared with the classic controller).
        mass_error_pct: assumed mass error bound [%].
        com_error_mm: assumed CoM error bound per axis [mm].
        polytopes: explicit per-link polytopes (overrides the box bounds), e.g. general polytopes.
    """

    name = "robust"
    #: compute the capture-point polytope (for logs and replay only; ~120 µs a tick). The trial loop turns
    #: it off when the trial is not logged.
    draw_polytope = True

    def __init__(
        self,
        nominal: NominalModel,
        config: TSIDConfig,
        mass_error_pct: float,
        com_error_mm: float,
        polytopes: list[LinkPolytope] | None = None,
    ) -> None:
        super().__init__(nominal, config)
        self.mass_error_pct = mass_error_pct
        self.com_error_mm = com_error_mm
        self.bound = RobustCoMBound(
            nominal, polytopes or box_polytopes(nominal, mass_error_pct, com_error_mm)
        )
        n = len(nominal.links)
        self._link_pos = np.zeros((n, 3))
        self._link_rot = np.zeros((n, 3, 3))

    def _robust_offsets(self, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-row robust offset [m] (eq. 6) and the capture-point polytope around the estimated CP."""
        link_placements(self.nom, self.data, self._link_pos, self._link_rot)
        max_val, nominal_val = self.bound.compute(self._link_pos, self._link_rot, B)
        if not self.draw_polytope:
            return max_val - nominal_val, np.zeros((0, 2))
        polytope = self.bound.cp_polytope(np.zeros(2), self._link_pos, self._link_rot, n_dirs=16, B=B)
        return max_val - nominal_val, polytope
