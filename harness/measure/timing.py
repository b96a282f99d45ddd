"""Summary statistics of measured durations, shared by the bench and the TSID comparison."""

from __future__ import annotations

import numpy as np


def duration_stats(samples_s: np.ndarray) -> dict[str, float]:
    """Median and 90th percentile of durations.

    Args:
        samples_s: durations [s], any shape.

    Returns:
        ``{"median": [µs], "p90": [µs], "n": count}``.
    """
    us = np.asarray(samples_s, dtype=float) * 1e6
    return {"median": float(np.median(us)), "p90": float(np.percentile(us, 90.0)), "n": int(us.size)}
