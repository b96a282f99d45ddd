r"""The chance-constrained robust TSID controller (``robust_chance``; the paper's §5.1, future work).

§5.1: "Modeling uncertainties with probability distributions (rather than with polytopes) may lead to a
less conservative behavior". Everything is the robust controller's
(:class:`balance_harness.controllers.robust.RobustTSIDController`) except the offset of each capture-point
row on the CoM, which is::

    offset_j = min(q_j(ε), exact_j),

``exact_j`` the robust controller's bound of the row (eq. 5, the worst case over the link polytopes; its
``bound`` key, ``"exact"`` by default) and ``q_j(ε)`` a bound of the ``(1 − ε)`` quantile of the CoM error
along the row's normal, ``B_j (c(φ) − c(φ̂))``, under the distribution the controller is told: every
moving link's mass uniform in ``m̂_i (1 ± mass_error_pct/100)`` and each axis of its CoM (link frame)
uniform in ``ĉ_i ± com_error_mm/1000``, all independent (the box polytopes of
:func:`balance_harness.controllers.robust_bound.box_polytopes`: their centres and half-widths; the links of
``exact_com_links`` have no CoM width). It is computed per tick from the links' placements, as the robust
bound is.

**The approximation.** With ``t_i = a_i + G_i ĉ_i`` the nominal point of link ``i`` (:func:`com_affine`:
``a_i = P p_i``, ``G_i = P R_i``), ``m_tot`` the nominal total mass and ``c(φ̂)`` the nominal CoM, the CoM
``c = (S + Σ_i m_i (a_i + G_i c_i)) / (M + Σ_i m_i)`` is, to first order about the nominal (the box
centres) in the errors ``Δm_i``, ``Δc_i``::

    B_j (c − c(φ̂)) ≈ Σ_i [ Δm_i B_j (t_i − c(φ̂)) + m̂_i B_j G_i Δc_i ] / m_tot,

a sum of independent, zero-mean terms, each uniform on a symmetric interval. The mass errors enter the
ratio nonlinearly (the denominator, and the products ``Δm_i Δc_i``): these second-order terms are neglected
(linearized about the nominal). A term uniform on ``[−w, w]`` has variance ``w²/3`` and is sub-Gaussian
with that same variance as its proxy (``E e^{λU} = sinh(λw)/(λw) ≤ e^{λ²w²/6}``), so the sum, of
variance::

    σ_j² = Σ_i [ δm_i² (B_j (t_i − c(φ̂)))² + m̂_i² Σ_a δ_ia² (G_iᵀ B_jᵀ)_a² ] / (3 m_tot²)

(``δm_i``, ``δ_ia`` the half-widths of link ``i``'s mass and of its CoM's axis ``a``), satisfies
Chernoff's bound ``P(B_j Δc > t) ≤ exp(−t²/(2σ_j²))`` (Hoeffding's inequality with the uniform's own
sub-Gaussian constant, three times smaller in variance than Hoeffding's range-based ``w²``), whence::

    q_j(ε) = sqrt(2 ln(1/ε)) σ_j   ≥ the (1 − ε) quantile of the linearized error.

This is chosen over the Gaussian quantile of the central limit theorem (``z_{1−ε} σ_j``, 3.09 σ_j at
ε = 1e-3 against 3.72 σ_j here) because the sum is dominated by a few heavy links, far from the CLT's
regime (Talos at half-sitting, 20 %/40 mm, along +x: the torso's and the base's CoM x-errors make 42 % and
25 % of σ², the thighs' 5 % each; about 4 effective terms of the 97), and a Gaussian tail is then no
guarantee at a given ε; the sub-Gaussian bound holds for any weights, and its margin over the true
quantile absorbs the neglected second-order terms (``tests/test_robust_chance.py`` checks the calibration
on robots sampled from the distribution, with the exact ratio: at ε = 0.05 and 0.01 at most 1.05 % and
0.15 % of them are beyond an offset). ``q_j`` grows as ε falls, and the ``min`` keeps every offset at or
below the robust bound.

The per-tick cost: the robust bound, plus one O(N) pass per row (compiled).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numba import njit

from balance_harness.controllers.blocks import MAX_POLY_ROWS, TickTerms
from balance_harness.controllers.params import param
from balance_harness.controllers.robust import RobustConfig, RobustTSIDController
from balance_harness.controllers.robust_bound import LinkPolytope, RobustBoundError, box_polytopes
from balance_harness.controllers.tsid import TSIDConfig
from balance_harness.models.nominal import NominalModel

#: the default ε, fixed before any batch is run
DEFAULT_EPSILON = 1e-3


@dataclass(frozen=True)
class RobustChanceConfig(RobustConfig):
    """Parameters of ``robust_chance``: the robust ones (:class:`RobustConfig`) and ``epsilon``."""

    epsilon: float = param(
        DEFAULT_EPSILON,
        "robust_chance: probability, under independent uniform link errors within the bounds, that the CoM "
        "error along a capture-point row's normal exceeds the row's offset (a sub-Gaussian bound of the "
        "linearized error; the offset is at most the robust bound) [-]",
        1e-12,
        0.5,
    )


def quantile_factor(epsilon: float) -> float:
    """``sqrt(2 ln(1/ε))``: the sub-Gaussian tail bound's multiple of σ at probability ε (module docstring).

    Raises:
        RobustBoundError: ε outside ``(0, 1)``.
    """
    if not 0.0 < epsilon < 1.0:
        raise RobustBoundError(f"epsilon={epsilon!r} must be in (0, 1)")
    return math.sqrt(2.0 * math.log(1.0 / epsilon))


class ChanceBound:
    """``σ_j`` of the linearized CoM error along each row, and the chance offsets (module docstring).

    Args:
        nom: the nominal model.
        polytopes: box polytopes of the moving links, in any order (:func:`box_polytopes`): their centres
            are the linearization point and their half-widths the uniform errors' half-widths.

    Raises:
        RobustBoundError: a polytope that is not a box, or not one polytope per moving link.
    """

    def __init__(self, nom: NominalModel, polytopes: Sequence[LinkPolytope]) -> None:
        by_name = {p.name: p for p in polytopes}
        if len(by_name) != len(polytopes) or set(by_name) != set(nom.links):
            raise RobustBoundError("robust_chance: exactly one polytope per moving link")
        polytopes = [by_name[name] for name in nom.links]
        n = len(polytopes)
        self.m_mid = np.zeros(n)  # [kg]
        self.m_half = np.zeros(n)  # δm_i [kg]
        self.c_half = np.zeros((n, 3))  # δ_ia [m]
        self.c_mid = np.zeros((n, 3))  # [m], link frame
        for i, p in enumerate(polytopes):
            if p.box is None:
                raise RobustBoundError(
                    f"robust_chance: link '{p.name}' has a general polytope; the told distribution is "
                    "uniform on boxes (box_polytopes)"
                )
            m_lo, m_hi, lo, hi = p.box
            self.m_mid[i], self.m_half[i] = 0.5 * (m_lo + m_hi), 0.5 * (m_hi - m_lo)
            self.c_mid[i] = 0.5 * (np.asarray(lo) + np.asarray(hi))
            self.c_half[i] = 0.5 * (np.asarray(hi) - np.asarray(lo))
        self.total_mass = float(nom.total_mass)

    def sigmas_into(
        self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray, ns: int, out: np.ndarray
    ) -> None:
        """``σ_j`` [m] (times ``B_j``'s scale) of the first ``ns`` rows into ``out[:ns]`` (500 Hz path)."""
        _sigmas(a, g, y_nom, B, ns, self.m_mid, self.m_half, self.c_mid, self.c_half, self.total_mass, out)

    def sigmas(self, a: np.ndarray, g: np.ndarray, y_nom: np.ndarray, B: np.ndarray) -> np.ndarray:
        """``σ_j`` of every row of ``B`` [m].

        Args:
            a: per-link offsets ``a_i`` [m] (:func:`com_affine`).  # (N, 2)
            g: per-link linear parts ``G_i``.  # (N, 2, 3)
            y_nom: the nominal CoM (xy) [m].  # (2,)
            B: rows (outward normals; any scale).  # (ns, 2)

        Returns:
            A fresh array.  # (ns,)
        """
        out = np.empty(len(B))
        self.sigmas_into(a, g, np.asarray(y_nom, dtype=float), np.asarray(B, dtype=float), len(B), out)
        return out


@njit(cache=True)
def _sigmas(a, g, y_nom, B, ns, m_mid, m_half, c_mid, c_half, m_tot, out):  # type: ignore[no-untyped-def]
    """``σ_j² = Σ_i [δm_i² (B_j (t_i − y))² + m̂_i² Σ_a δ_ia² (G_iᵀ B_jᵀ)_a²] / (3 m_tot²)``, ``σ_j`` out."""
    for j in range(ns):
        bx, by = B[j, 0], B[j, 1]
        acc = 0.0
        for i in range(a.shape[0]):
            lever = bx * (a[i, 0] - y_nom[0]) + by * (a[i, 1] - y_nom[1])
            com = 0.0
            for ax in range(3):
                gb = bx * g[i, 0, ax] + by * g[i, 1, ax]
                lever += gb * c_mid[i, ax]
                com += (gb * c_half[i, ax]) ** 2
            acc += (m_half[i] * lever) ** 2 + m_mid[i] ** 2 * com
        out[j] = math.sqrt(acc / 3.0) / m_tot


class RobustChanceTSIDController(RobustTSIDController):
    """Robust TSID whose CoM capture-point rows are lowered by ``min(q_j(ε), exact_j)`` (module docstring).

    Args:
        nominal, config, mass_error_pct, com_error_mm, polytopes, method: as
            :class:`balance_harness.controllers.robust.RobustTSIDController` (``method``: the bound that caps
            the offsets); the polytopes must be boxes.
        epsilon: the rows' violation probability under the told distribution, in ``(0, 1)``.
    """

    name = "robust_chance"

    def __init__(
        self,
        nominal: NominalModel,
        config: TSIDConfig,
        mass_error_pct: float,
        com_error_mm: float,
        polytopes: list[LinkPolytope] | None = None,
        method: str = "exact",
        epsilon: float = DEFAULT_EPSILON,
    ) -> None:
        self.epsilon = float(epsilon)
        self.kappa = quantile_factor(self.epsilon)
        polys = polytopes or box_polytopes(nominal, mass_error_pct, com_error_mm)
        self.chance = ChanceBound(nominal, polys)
        self._sigma = np.zeros(MAX_POLY_ROWS)  # σ_j [m]
        super().__init__(nominal, config, mass_error_pct, com_error_mm, polys, method)

    def _robust_offsets(self, terms: TickTerms, alpha: float) -> np.ndarray:
        """Per-row offsets ``min(sqrt(2 ln(1/ε)) σ_j, exact_j)`` [m], into ``terms.offsets``."""
        super()._robust_offsets(terms, alpha)  # the robust bound (and _a, _g, _y of this tick)
        ns = terms.ns
        self.chance.sigmas_into(self._a, self._g, self._y, terms.B, ns, self._sigma)
        np.minimum(terms.offsets[:ns], self.kappa * self._sigma[:ns], out=terms.offsets[:ns])
        return terms.offsets
