"""A report's plots (matplotlib, Agg backend, PNG files), and one trial's capture points.

Fall rates per cell and controller with 95 % Wilson intervals (the paper's rates as markers when asked),
the task error per cell, the falls against the true CoM shift (:mod:`balance_harness.analysis.com_shift`);
and :func:`plot_capture_points`, one trial's capture points over its support polygon (the paper's Fig. 1,
``balance-harness plot-cp``).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from balance_harness.analysis.com_shift import ShiftBin, _bin_label
from balance_harness.analysis.paper_tables import PaperTable
from balance_harness.analysis.summary import CellSummary, _controllers, wilson_interval


def _plot_fall_bars(
    path: str | Path,
    labels: Sequence[str],
    controllers: Sequence[str],
    counts: Callable[[int, str], tuple[int, int] | None],
    xlabel: str,
    title: str,
    slot: float = 1.2,
    marker: Callable[[int, str], float | None] | None = None,
) -> None:
    """Grouped bars of fall rates [%] with 95 % Wilson intervals: one group per label, one bar per controller.

    Args:
        path: the PNG to write.
        labels: x tick labels, one per group.
        controllers: bar order within a group.
        counts: ``(falls, n)`` of group ``i`` and a controller; None (or ``n = 0``): no bar.
        xlabel: x axis label.
        title: plot title.
        slot: figure width per group [in].
        marker: a reference rate [%] drawn as a black marker on the bar (e.g. the paper's); None: none.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(max(5.0, slot * len(labels) + 2), 3.8))
    width = 0.8 / max(1, len(controllers))
    for j, c in enumerate(controllers):
        offset = (j - (len(controllers) - 1) / 2) * width
        xs, ys, lo, hi, mx, my = [], [], [], [], [], []
        for i in range(len(labels)):
            kn = counts(i, c)
            if kn is not None and kn[1] > 0:
                k, n = kn
                a, z = wilson_interval(k, n)
                p = 100.0 * k / n
                xs.append(i + offset)
                ys.append(p)
                lo.append(p - 100.0 * a)
                hi.append(100.0 * z - p)
            ref = marker(i, c) if marker is not None else None
            if ref is not None:
                mx.append(i + offset)
                my.append(ref)
        ax.bar(xs, ys, width, yerr=[lo, hi], capsize=3, label=c)
        if marker is not None:
            label = "paper (HRP-2)" if j == 0 else None
            ax.plot(mx, my, "k_", markersize=14, markeredgewidth=2.5, label=label)
    ax.set_xticks(range(len(labels)))
    ax.set_xticklabels(labels)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("falls [%] (95 % Wilson interval)")
    ax.set_ylim(0, 100)
    ax.set_title(title)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_fall_rates(
    summaries: Sequence[CellSummary], path: str | Path, title: str = "", paper: PaperTable | None = None
) -> None:
    """Bar chart of the fall rate per cell and controller with 95 % Wilson intervals.

    With ``paper``, the paper's fall rate of each cell and controller is drawn as a black marker on its bar.
    """

    def counts(i: int, c: str) -> tuple[int, int] | None:
        st = summaries[i].stats.get(c)
        return None if st is None else (st.falls, st.n)

    def paper_rate(i: int, c: str) -> float | None:
        s = summaries[i]
        prow = paper.row(s.mass_error_pct, s.com_error_mm) if paper is not None else None
        return prow.results[c].falls_pct if prow is not None and c in prow.results else None

    _plot_fall_bars(
        path,
        [f"{s.mass_error_pct:g} %\n{s.com_error_mm:g} mm" for s in summaries],
        _controllers(summaries),
        counts,
        "max mass error / max CoM error",
        title or "Fall rate",
        marker=paper_rate if paper is not None else None,
    )


def plot_task_error(summaries: Sequence[CellSummary], path: str | Path, title: str = "") -> None:
    """Bar chart of the mean task error per cell and controller (whiskers: ± one standard deviation)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrls = _controllers(summaries)
    fig, ax = plt.subplots(figsize=(max(5.0, 1.2 * len(summaries) + 2), 3.8))
    width = 0.8 / max(1, len(ctrls))
    for j, c in enumerate(ctrls):
        xs, ys, sd = [], [], []
        for i, s in enumerate(summaries):
            st = s.stats.get(c)
            if st is None or st.task_error_mm is None:
                continue
            xs.append(i + (j - (len(ctrls) - 1) / 2) * width)
            ys.append(st.task_error_mm)
            sd.append(st.task_error_sd_mm or 0.0)
        ax.bar(xs, ys, width, yerr=sd, capsize=3, label=c)
    ax.set_xticks(range(len(summaries)))
    ax.set_xticklabels([f"{s.mass_error_pct:g} %\n{s.com_error_mm:g} mm" for s in summaries])
    ax.set_xlabel("max mass error / max CoM error")
    ax.set_ylabel("task error [mm] (mean ± SD)")
    ax.set_title(title or "Task error")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_falls_vs_shift(
    bins: Sequence[ShiftBin], controllers: Sequence[str], path: str | Path, title: str = ""
) -> None:
    """Fall rate per bin of the true CoM shift along x, per controller, with 95 % Wilson intervals."""
    _plot_fall_bars(
        path,
        [_bin_label(b) for b in bins],
        controllers,
        lambda i, c: (bins[i].falls.get(c, 0), bins[i].n.get(c, 0)),
        "true − nominal whole-body CoM, x [mm] (reference posture)",
        title or "Fall rate against the true CoM shift",
        slot=0.9,
    )


def plot_capture_points(log: Any, path: str | Path, title: str = "") -> None:
    """One trial's real and estimated capture points over the support polygon (the paper's Fig. 1, top view).

    The support polygons (first and last step) and the capture-point polytope (last step, robust
    controllers) are derived from the log (:mod:`balance_harness.pictures.derive`); the estimated capture
    point is drawn when the controller logged it.

    Args:
        log: a :class:`balance_harness.logs.reader.TrialLog`.
        path: output PNG.
        title: figure title (default: the log's file name).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from balance_harness.logs.metadata import LogError
    from balance_harness.pictures import derive

    if log.n_steps == 0:
        raise LogError(f"'{log.path}' holds no control step (the trial stopped before its first flush)")
    st = log.steps
    last = log.n_steps - 1
    pics = derive.pictures(log, [0, last] if last > 0 else [0], polytope_stride=1)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    styles: list[tuple[int, dict[str, Any]]] = [
        (0, {"color": "0.6", "ls": "--", "label": "support polygon (start)"}),
        (len(pics.steps) - 1, {"color": "k", "ls": "-", "label": "support polygon (end)"}),
    ]
    for i, style in styles:
        poly = pics.polygons.vertices[i]
        if len(poly):
            closed = np.vstack([poly, poly[:1]])
            ax.plot(closed[:, 0], closed[:, 1], **style)
    pt = pics.polytopes[-1] if pics.polytopes else None
    if pt is not None and len(pt) >= 3:
        ax.fill(pt[:, 0], pt[:, 1], color="tab:green", alpha=0.25, label="capture-point polytope (end)")
    cp_real = np.asarray(st["cp_real"])
    if log.has("cp_est"):
        cp_est = np.asarray(st["cp_est"])
        ax.plot(cp_est[:, 0], cp_est[:, 1], color="tab:blue", lw=1.2, label="estimated capture point")
        ax.plot(*cp_est[-1], "o", color="tab:blue")
    ax.plot(cp_real[:, 0], cp_real[:, 1], color="tab:red", lw=1.2, label="real capture point")
    ax.plot(*cp_real[-1], "o", color="tab:red")
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title or Path(str(getattr(log, "path", "trial"))).name)
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
