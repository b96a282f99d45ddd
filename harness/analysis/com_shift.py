"""Falls against the true robot's whole-body CoM shift (not in the paper), all cells pooled.

The ok rows of every cell pooled into bins of the true-minus-nominal CoM shift ``Δc_x`` at the reference
posture (:data:`SHIFT_EDGES_MM`), the errors re-derived from each row's seed and bounds
(:func:`shift_bins`). Their table is :func:`balance_harness.analysis.tables.shift_markdown`, their plot
:func:`balance_harness.analysis.plots.plot_falls_vs_shift`.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from typing import Any

#: bin edges of the true-minus-nominal CoM shift along x at the reference posture [mm]
SHIFT_EDGES_MM = (-math.inf, -5.0, -2.5, 0.0, 2.5, 5.0, 10.0, math.inf)


@dataclass
class ShiftBin:
    """Trials whose true CoM lies ``lo ≤ Δc_x < hi`` [mm] from the nominal one, and their falls."""

    lo: float
    hi: float
    n: dict[str, int] = field(default_factory=dict)
    falls: dict[str, int] = field(default_factory=dict)


def shift_bins(
    rows: Iterable[dict[str, Any]], robot: str, controllers: Sequence[str], exact_com: Sequence[str] = ()
) -> tuple[list[ShiftBin], int]:
    """Pool the ok rows of every cell into bins of the true robot's CoM shift ``Δc_x``, per controller.

    ``Δc`` is the true-minus-nominal whole-body CoM at the reference posture
    (``balance_harness.models.nominal.com_shift``) [mm]. The errors are re-derived from the row's seed and
    bounds (as the batch samples them) and checked against the row's ``errors_hash``; rows whose errors cannot
    be re-derived are counted, not used.

    Args:
        rows: result rows.
        robot: the robot's registry key.
        controllers: the controllers to count.
        exact_com: the scenario's ``uncertainty.exact_com_links`` patterns.

    Returns:
        The non-empty bins of :data:`SHIFT_EDGES_MM`, and the number of rows left out.
    """
    from balance_harness.models.inertial import InertialErrors, match_links
    from balance_harness.models.nominal import com_shift, nominal

    nom = nominal(robot)
    exact = match_links(nom.links, exact_com)
    bins = [ShiftBin(a, b) for a, b in zip(SHIFT_EDGES_MM[:-1], SHIFT_EDGES_MM[1:], strict=True)]
    cache: dict[tuple[int, float, float], tuple[str, float]] = {}  # both controllers share a true robot
    skipped = 0
    for r in rows:
        if r.get("status") != "ok" or r.get("controller") not in controllers:
            continue
        try:
            key = (int(r["seed"]), float(r["mass_error_pct"]), float(r["com_error_mm"]))
        except (KeyError, TypeError, ValueError):
            skipped += 1
            continue
        if key not in cache:
            e = InertialErrors.sample(nom.links, key[1], key[2], key[0], exact)
            cache[key] = (e.digest(), 1000.0 * float(com_shift(nom, e)[0]))
        digest, dx = cache[key]
        if r.get("errors_hash") != digest:
            skipped += 1
            continue
        b = next(b for b in bins if b.lo <= dx < b.hi)
        c = r["controller"]
        b.n[c] = b.n.get(c, 0) + 1
        b.falls[c] = b.falls.get(c, 0) + int(bool(r.get("fell")))
    return [b for b in bins if b.n], skipped


def _bin_label(b: ShiftBin) -> str:
    if math.isinf(b.lo):
        return f"< {b.hi:g}"
    if math.isinf(b.hi):
        return f"≥ {b.lo:g}"
    return f"{b.lo:g} to {b.hi:g}"
