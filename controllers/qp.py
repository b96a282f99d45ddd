r"""A QP assembled from named blocks, each owning its rows (in the spirit of mink's tasks and limits).

The problem is ``min ½ xᵀ H x + gᵀ x`` subject to ``A x = b`` and ``lo ≤ C x ≤ up`` (proxsuite's form).
A block is one term of the paper's problem (1)–(3): a cost (adds to ``H``, ``g``), an equality block (owns
rows of ``A``, ``b``) or an inequality block (owns rows of ``C``, ``lo``, ``up``). A block may also own
variables of its own (``n_vars``, e.g. a task's error): they follow the problem's variables, in block
order. :class:`BlockQP` lays the blocks' rows out once, lets each block write its constant numbers once
(``setup``), and every tick calls ``update`` on the blocks that change. Adding a constraint is adding
one block.

An inequality block may be *relaxable*: the relaxed QP (:meth:`BlockQP.relaxed`), used when the hard QP
fails, gives each of its rows a free slack ``s`` (``lo ≤ C x − s ≤ up``) penalized by ``slack_weight ‖s‖²``.

An inequality block may be *lazy*: its rows are rarely active (the torque limits), so a controller may
solve the screened QP without them (:meth:`BlockQP.screened`) and keep that solution when it satisfies
them (:meth:`BlockQP.lazy_violation`): it is then the full QP's solution, since an active-set solver's
solution depends on its active constraints only. The lazy blocks' rows come after all the others, so the
screened QP is the first rows of the QP: views, not a copy.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numba import njit

INF = 1e20


@dataclass
class QPData:
    """The arrays of one QP, allocated once and filled in place.

    Attributes:
        H: cost Hessian.  # (n, n)
        g: cost gradient.  # (n,)
        A: equality matrix.  # (n_eq, n)
        b: equality right-hand side.  # (n_eq,)
        C: inequality matrix.  # (n_in, n)
        lo: inequality lower bounds (``-INF``: none).  # (n_in,)
        up: inequality upper bounds (``INF``: none).  # (n_in,)
        AC: the buffer whose two parts (views) ``A`` and ``C`` are when the QP is made by :meth:`stacked`
            (or :meth:`zeros`), or None: a solver that takes the rows stacked (DAQP) reads it without
            copying them (:meth:`stacked_rows`).  # (n_eq + n_in, n)
    """

    H: np.ndarray
    g: np.ndarray
    A: np.ndarray
    b: np.ndarray
    C: np.ndarray
    lo: np.ndarray
    up: np.ndarray
    AC: np.ndarray | None = None
    _parts: tuple[np.ndarray, np.ndarray] | None = field(default=None, init=False, repr=False, compare=False)

    @staticmethod
    def stacked(
        H: np.ndarray, g: np.ndarray, ac: np.ndarray, n_eq: int, b: np.ndarray, lo: np.ndarray, up: np.ndarray
    ) -> QPData:
        """A QP whose ``A`` and ``C`` are the first ``n_eq`` rows of ``ac`` and the rest (views)."""
        qp = QPData(H, g, ac[:n_eq], b, ac[n_eq:], lo, up, ac)
        qp._parts = (qp.A, qp.C)
        return qp

    @staticmethod
    def zeros(n: int, n_eq: int, n_in: int) -> QPData:
        """An all-zero QP of the given sizes (no inequality bound active), ``A`` and ``C`` stacked."""
        ac = np.zeros((n_eq + n_in, n))
        return QPData.stacked(
            np.zeros((n, n)), np.zeros(n), ac, n_eq, np.zeros(n_eq), np.full(n_in, -INF), np.full(n_in, INF)
        )

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.H.shape[0])

    def stacked_rows(self) -> np.ndarray | None:
        """``[A; C]`` without a copy while ``A`` and ``C`` are the two parts of ``AC``; else None."""
        parts, a, c, ac = self._parts, self.A, self.C, self.AC
        # the arrays :meth:`stacked` made, still views of one buffer (a deep copy or a pickle of the QP
        # copies them apart: then they own their data)
        if parts is None or ac is None or a is not parts[0] or c is not parts[1]:
            return None
        owner = ac if ac.base is None else ac.base
        return ac if a.base is owner and c.base is owner else None

    def arrays(self) -> tuple[np.ndarray, ...]:
        """``(H, g, A, b, C, lo, up)`` (proxsuite's order)."""
        return self.H, self.g, self.A, self.b, self.C, self.lo, self.up


class Block(Protocol):
    """One term of the QP.

    Attributes:
        name: unique name (``"torque_limits"``); rows are found by it (:meth:`BlockQP.rows`).
        kind: ``"cost"``, ``"eq"`` or ``"ineq"``.
        n_rows: rows owned (0 for a cost).
        relaxable: the relaxed QP gives each row a slack (inequalities only).
        dynamic: ``update`` must run every tick (False: everything is written by ``setup``).
        lazy: rarely active rows, left out of the screened QP (inequalities only; optional, default
            False).
        n_vars: variables the block owns, appended after the problem's own (optional, default 0);
            :class:`BlockQP` sets the block's ``cols`` (their slice of ``x``) before ``setup``.
        updates_hessian: a dynamic cost's ``update`` adds to ``H`` (optional, default True; False: to
            ``g`` only, so that ``H`` need not be restored every tick).
    """

    name: str
    kind: str
    n_rows: int
    relaxable: bool
    dynamic: bool

    def setup(self, qp: QPData, rows: slice) -> None:
        """Write the block's constant numbers (once). ``rows``: its rows of ``A`` or ``C`` (costs: empty)."""
        ...

    def update(self, terms: Any, qp: QPData, rows: slice) -> None:
        """Write this tick's numbers from ``terms`` (the tick's model quantities)."""
        ...


class BlockBase:
    """Defaults of :class:`Block`: a constant cost."""

    name: str = ""
    kind: str = "cost"
    n_rows: int = 0
    relaxable: bool = False
    dynamic: bool = True
    lazy: bool = False
    n_vars: int = 0
    cols: slice = slice(0, 0)
    updates_hessian: bool = True

    def setup(self, qp: QPData, rows: slice) -> None:
        """Nothing constant by default."""

    def update(self, terms: Any, qp: QPData, rows: slice) -> None:
        """Nothing per tick by default."""


class BlockQP:
    """The QP of a list of blocks: layout, constant parts, per-tick update, and the relaxed QP.

    Costs are summed in ``H``, ``g``: their constant parts (``setup``) are kept in a copy restored every
    tick before the dynamic costs add theirs (``H`` only when one of them adds to it). Rows keep the
    blocks' order, the lazy blocks' inequality rows after all the others; the blocks' own variables
    (``n_vars``) follow the ``n`` variables of the problem, in block order.

    Args:
        n: number of variables of the problem (without the blocks' own).
        blocks: the blocks (names unique).

    Raises:
        ValueError: two blocks with one name, or an unknown kind.
    """

    def __init__(self, n: int, blocks: Sequence[Block]) -> None:
        names = [b.name for b in blocks]
        dup = sorted({x for x in names if names.count(x) > 1})
        if dup:
            raise ValueError(f"two QP blocks named {dup}")
        self.blocks = list(blocks)
        self._rows: dict[str, slice] = {}
        n_eq = n_in = 0
        for b in self.blocks:
            if b.kind == "eq":
                self._rows[b.name] = slice(n_eq, n_eq + b.n_rows)
                n_eq += b.n_rows
            elif b.kind == "ineq" and not getattr(b, "lazy", False):
                self._rows[b.name] = slice(n_in, n_in + b.n_rows)
                n_in += b.n_rows
            elif b.kind == "cost":
                self._rows[b.name] = slice(0, 0)
            elif b.kind != "ineq":
                raise ValueError(f"block '{b.name}': kind {b.kind!r}, allowed 'cost', 'eq', 'ineq'")
        kept = n_in  # the rows of the screened QP
        for b in self.blocks:  # the lazy blocks' rows last
            if b.kind == "ineq" and getattr(b, "lazy", False):
                self._rows[b.name] = slice(n_in, n_in + b.n_rows)
                n_in += b.n_rows
        for b in self.blocks:
            k = int(getattr(b, "n_vars", 0))
            if k:
                b.cols = slice(n, n + k)  # type: ignore[attr-defined]
                n += k
        self.qp = QPData.zeros(n, n_eq, n_in)
        for b in self.blocks:
            b.setup(self.qp, self._rows[b.name])
        self._h0 = self.qp.H.copy()  # the constant costs
        self._g0 = self.qp.g.copy()
        self._dynamic = [(b, self._rows[b.name]) for b in self.blocks if b.dynamic]
        costs = [b for b in self.blocks if b.dynamic and b.kind == "cost"]
        self._dynamic_gradient = bool(costs)
        self._dynamic_hessian = any(getattr(b, "updates_hessian", True) for b in costs)
        # the relaxed QP: one slack column per row of the relaxable blocks
        relax = [b.name for b in self.blocks if b.kind == "ineq" and b.relaxable]
        self._slack_cols: dict[str, slice] = {}
        rows: list[np.ndarray] = []
        for name in relax:
            r = self._rows[name]
            start = n + sum(len(x) for x in rows)
            self._slack_cols[name] = slice(start, start + r.stop - r.start)
            rows.append(np.arange(r.start, r.stop))
        self._slack_rows = np.concatenate(rows) if rows else np.zeros(0, dtype=np.int64)
        ns = len(self._slack_rows)
        self.relaxed_qp = QPData.zeros(n + ns, n_eq, n_in)
        self.relaxed_qp.C[self._slack_rows, n + np.arange(ns)] = -1.0
        # the screened QP: the QP's arrays without the lazy rows, its first ``kept`` inequality rows (views)
        q, ac = self.qp, self.qp.AC
        if ac is None:  # QPData.zeros stacks A and C
            raise RuntimeError("the block QP's rows are not stacked")
        self.screened_qp = QPData.stacked(q.H, q.g, ac[: n_eq + kept], n_eq, q.b, q.lo[:kept], q.up[:kept])
        self._lazy_rows = np.array([[kept, n_in]], dtype=np.int64)

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.qp.n

    @property
    def n_eq(self) -> int:
        """Number of equality rows."""
        return int(self.qp.A.shape[0])

    @property
    def n_in(self) -> int:
        """Number of inequality rows."""
        return int(self.qp.C.shape[0])

    @property
    def n_slack(self) -> int:
        """Number of slack variables of the relaxed QP."""
        return len(self._slack_rows)

    def rows(self, name: str) -> slice:
        """The rows of block ``name`` (of ``A`` for an equality block, of ``C`` for an inequality).

        Raises:
            KeyError: no such block; the message lists the blocks.
        """
        try:
            return self._rows[name]
        except KeyError:
            raise KeyError(f"no QP block '{name}'; blocks: {', '.join(self._rows)}") from None

    def slack_columns(self, name: str) -> slice:
        """The slack variables of relaxable block ``name`` in the relaxed QP.

        Raises:
            KeyError: no such relaxable block.
        """
        try:
            return self._slack_cols[name]
        except KeyError:
            raise KeyError(
                f"no relaxable QP block '{name}'; relaxable: {', '.join(self._slack_cols)}"
            ) from None

    def block(self, name: str) -> Block:
        """The block named ``name``."""
        for b in self.blocks:
            if b.name == name:
                return b
        raise KeyError(f"no QP block '{name}'; blocks: {', '.join(self._rows)}")

    def update(self, terms: Any) -> QPData:
        """This tick's QP: constant costs restored, then every dynamic block's ``update``."""
        qp = self.qp
        if self._dynamic_hessian:
            np.copyto(qp.H, self._h0)
        if self._dynamic_gradient:
            np.copyto(qp.g, self._g0)
        for b, rows in self._dynamic:
            b.update(terms, qp, rows)
        return qp

    @property
    def n_lazy(self) -> int:
        """Number of inequality rows of the lazy blocks (left out of the screened QP)."""
        return int((self._lazy_rows[:, 1] - self._lazy_rows[:, 0]).sum())

    def screened(self) -> QPData:
        """This tick's QP without the lazy blocks' rows (views of the QP's arrays: nothing to copy)."""
        return self.screened_qp

    def lazy_violation(self, x: np.ndarray) -> float:
        """How far ``x`` is outside the lazy rows of this tick's QP, ``max(C x − up, lo − C x, 0)``."""
        qp = self.qp
        return float(_violation(qp.C, qp.lo, qp.up, self._lazy_rows, x))

    def relaxed(self, slack_weight: float) -> QPData:
        """The relaxed QP of this tick's QP: ``x`` plus the slacks, penalized by ``slack_weight ‖s‖²``."""
        qp, r = self.qp, self.relaxed_qp
        n = qp.n
        r.H[:n, :n] = qp.H
        r.H[n:, n:][np.diag_indices(self.n_slack)] = slack_weight
        r.g[:n] = qp.g
        r.A[:, :n] = qp.A
        np.copyto(r.b, qp.b)
        r.C[:, :n] = qp.C
        np.copyto(r.lo, qp.lo)
        np.copyto(r.up, qp.up)
        return r


@njit(cache=True)
def _violation(C, lo, up, runs, x):  # type: ignore[no-untyped-def]
    """``max(0, max_i max(C_i x − up_i, lo_i − C_i x))`` over the rows of the runs ``(start, stop)``."""
    worst = 0.0
    for k in range(runs.shape[0]):
        for i in range(runs[k, 0], runs[k, 1]):
            cx = 0.0
            for j in range(x.shape[0]):
                cx += C[i, j] * x[j]
            worst = max(worst, cx - up[i], lo[i] - cx)
    return worst
