"""How a TSID controller solves its QP each tick: the solver's settings and the order of the attempts.

The formulation (:mod:`balance_harness.controllers.blocks`, specified by
:mod:`balance_harness.controllers.reference`) says *what* QP a tick poses; this module says *how* it is
solved, in one place:

1. **screened** (``screen_lazy_rows``, outside failure mode): the QP without its lazy rows (the torque
   limits). Its solution is kept when it satisfies them to ``eps_abs``: it is then the full QP's.
2. **full**: the whole QP.
3. **relaxed**: when the full QP fails, the QP with a penalized slack on each capture-point and
   joint-acceleration row (``slack_weight ‖s‖²``, :meth:`balance_harness.controllers.qp.BlockQP.relaxed`).
4. **hold**: when that fails too, no solution: the controller holds its previous torques.

**Failure mode.** While a failure persists from the previous tick (the full QP was infeasible, e.g.
robust rows wider than the polygon, or a robot already tipping), the full QP is tried on a budget
(``max_iter_failing`` iterations and, for proxsuite, its own infeasibility thresholds
``eps_inf_failing``), warm started from the applied relaxed solution when there is one. Without the
budget an infeasible QP would run to ``max_iter`` every tick (proxsuite's normal thresholds are set low
enough never to flag a feasible QP). After a held tick the relaxed QP is on the budget too: a relaxed QP
that fails is nearly always infeasible (the torque limits cannot be met with the feet's contacts held, on
a robot tipping over). A feasible QP misjudged in failure mode costs one more relaxed (or held) tick; the
next tick tries again.

:class:`SolverConfig` is the schema of a controller's ``[controllers.<name>.solver]`` table: the solver
and the numerics knobs, each with its one default. Files written before that table existed set these
keys flat in ``[controllers.<name>]`` (``qp_solver``, ``qp_eq_reduction``, …): :func:`migrate_flat_keys`
moves them into it on load.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from balance_harness.controllers.base import QPStatus
from balance_harness.controllers.params import ParamsError, param
from balance_harness.controllers.qp import QPData
from balance_harness.controllers.qp_backend import QP_SOLVERS, make_solver

__all__ = ["FLAT_KEYS", "Attempt", "Problem", "SolvePolicy", "SolverConfig", "migrate_flat_keys"]


@dataclass(frozen=True)
class SolverConfig:
    """The solver and the numerics of a TSID controller: its ``[controllers.<name>.solver]`` table."""

    name: str = param(
        "daqp", "QP solver: 'daqp' (exact active set; docs/performance.md) or 'proxsuite'", choices=QP_SOLVERS
    )
    eps_abs: float = param(
        1e-6, "absolute tolerance on the residuals (proxsuite eps_abs, DAQP primal_tol) [-]", 1e-12, 1e-2,
        lo_open=True,
    )  # fmt: skip
    max_iter: int = param(1000, "iteration limit of a normal solve attempt [-]", 1, 100000)
    max_iter_failing: int = param(
        20,
        "iteration limit of a QP while its failure persists (the full QP after a relaxed or held tick, the "
        "relaxed QP after a held one) [-]",
        1,
        100000,
    )
    eps_inf_failing: float = param(
        1e-4, "proxsuite's infeasibility thresholds of a QP while its failure persists [-]", 0.0, 1.0
    )
    eq_reduction: bool = param(
        False,
        "DAQP eliminates the equality rows before solving (same solution to rounding; faster with the reach "
        "task as a cost, slower with diagonal_hessian); proxsuite has no such setting",
    )
    screen_lazy_rows: bool = param(
        True,
        "solve first without the torque-limit rows, with them only when a torque is out of its limits "
        "(where none binds, the same solution; faster)",
    )
    diagonal_hessian: bool = param(
        True,
        "the reach task's error as 3 variables with 3 equality rows, so that the QP's Hessian is diagonal "
        "(the same QP once they are eliminated; DAQP then skips its factorization)",
    )
    slack_weight: float = param(1e4, "weight of the slacks in the relaxed QP [-]", 0.0, 1e12)
    regularization: float = param(1e-8, "weight of ‖x‖² (conditioning) [-]", 0.0, 1e-2)
    wrench_regularization: float = param(
        1e-8, "weight of ‖w‖² on every contact wrench component [1/N², 1/(N·m)²]", 0.0, 1e-2
    )


#: the flat ``[controllers.<name>]`` keys of files written before the solver table → its keys
FLAT_KEYS = {
    "qp_solver": "name",
    "eps_abs": "eps_abs",
    "max_iter": "max_iter",
    "max_iter_failing": "max_iter_failing",
    "eps_inf_failing": "eps_inf_failing",
    "qp_eq_reduction": "eq_reduction",
    "qp_screen_lazy_rows": "screen_lazy_rows",
    "qp_diagonal_hessian": "diagonal_hessian",
    "slack_weight": "slack_weight",
    "regularization": "regularization",
    "wrench_regularization": "wrench_regularization",
}
#: DAQP's iteration limit of a normal solve was 10 × the flat ``max_iter`` (default 100)
_FLAT_DAQP_MAX_ITER_FACTOR = 10
_FLAT_MAX_ITER = 100


def migrate_flat_keys(table: Mapping[str, Any], prefix: str) -> dict[str, Any]:
    """A TSID controller's table with its flat solver keys moved into its ``solver`` table.

    The flat ``max_iter`` limited proxsuite's normal solves and a tenth of DAQP's: with DAQP (the flat
    ``qp_solver``'s default) it becomes ``solver.max_iter = 10 × max_iter``, and with proxsuite
    ``solver.max_iter = max_iter`` (100 when unset), so that no number moves.

    Args:
        table: the ``[controllers.<name>]`` table.
        prefix: its key prefix in messages (``controllers.robust.``).

    Raises:
        ParamsError: a key set both flat and in the solver table.
    """
    out = dict(table)
    flat = {k: out.pop(k) for k in FLAT_KEYS if k in out}
    if not flat:
        return out
    solver = out.get("solver", {})
    if not isinstance(solver, Mapping):
        raise ParamsError(f"{prefix}solver = {solver!r}: expected a table [{prefix}solver]")
    solver = dict(solver)
    if flat.get("qp_solver") == "proxsuite":
        flat.setdefault("max_iter", _FLAT_MAX_ITER)
    for k, v in flat.items():
        new = FLAT_KEYS[k]
        if k == "max_iter" and flat.get("qp_solver", "daqp") == "daqp" and isinstance(v, int):
            v = _FLAT_DAQP_MAX_ITER_FACTOR * v
        if new in solver and solver[new] != v:
            raise ParamsError(f"{prefix}{k} = {v!r} and {prefix}solver.{new} = {solver[new]!r}: set it once")
        solver[new] = v
    out["solver"] = solver
    return out


class Problem(Protocol):
    """A tick's QP as the policy sees it (:class:`balance_harness.controllers.qp.BlockQP` is one).

    Attributes:
        qp: the full QP.
    """

    qp: QPData

    def screened(self) -> QPData:
        """The QP without its lazy rows."""
        ...

    def lazy_violation(self, x: np.ndarray) -> float:
        """How far ``x`` is outside the lazy rows."""
        ...

    def relaxed(self, slack_weight: float) -> QPData:
        """The relaxed QP: ``x`` and the slacks."""
        ...


@dataclass(frozen=True)
class Attempt:
    """The outcome of one tick's solve.

    Attributes:
        status: solved, relaxed or held.
        iterations: the solver's iterations, all attempts together.
        x: the solution's ``x`` (without the slacks), or None when held.  # (n,)
        relaxed_x: the relaxed QP's whole solution when relaxed (``x`` and the slacks), else None.
    """

    status: QPStatus
    iterations: int
    x: np.ndarray | None
    relaxed_x: np.ndarray | None = None


class SolvePolicy:
    """The attempts of a tick, in order, their budgets and warm starts (module docstring).

    Args:
        config: the solver table.
        n: variables of the full QP.
        n_eq: its equality rows.
        n_in: its inequality rows.
        n_lazy: its lazy rows (the last ``n_lazy`` inequality rows, left out of the screened QP).
        n_slack: the relaxed QP's slacks.
    """

    def __init__(self, config: SolverConfig, n: int, n_eq: int, n_in: int, n_lazy: int, n_slack: int) -> None:
        self.config = config
        c = config
        self.full = make_solver(c.name, n, n_eq, n_in, c)
        self.relaxed = make_solver(c.name, n + n_slack, n_eq, n_in, c)
        self.screened = make_solver(c.name, n, n_eq, n_in - n_lazy, c) if c.screen_lazy_rows else None
        self.last = QPStatus.SOLVED
        # the applied relaxed solution (primal, equality and inequality duals): the full QP's warm start on
        # the next tick while the failure persists
        self._relaxed_xyz = (np.zeros(n), np.zeros(n_eq), np.zeros(n_in))

    def reset(self) -> None:
        """Forget the solvers' workspaces and the failure mode (a new trial)."""
        for s in (self.full, self.relaxed, self.screened):
            if s is not None:
                s.reset()
        self.last = QPStatus.SOLVED

    def solve(self, problem: Problem) -> Attempt:
        """Screened → full → relaxed → hold, on this tick's ``problem``."""
        last = self.last
        failing = last != QPStatus.SOLVED
        iters = 0
        sc = self.screened
        if sc is not None and not failing:  # the QP without the lazy rows, kept if it satisfies them
            if sc.solve(problem.screened()) and problem.lazy_violation(sc.x) <= self.config.eps_abs:
                return Attempt(QPStatus.SOLVED, sc.iterations, sc.x)
            iters = sc.iterations
        warm = self._relaxed_xyz if last == QPStatus.RELAXED else None
        if self.full.solve(problem.qp, budget=failing, warm=warm):
            self.last = QPStatus.SOLVED
            return Attempt(QPStatus.SOLVED, iters + self.full.iterations, self.full.x)
        iters += self.full.iterations
        r = self.relaxed
        ok = r.solve(problem.relaxed(self.config.slack_weight), budget=last == QPStatus.HELD)
        iters += r.iterations
        if not ok:
            self.last = QPStatus.HELD
            return Attempt(QPStatus.HELD, iters, None)
        n = problem.qp.n
        x, y, z = self._relaxed_xyz
        x[:] = r.x[:n]
        y_r, z_r = r.duals()
        y[:] = y_r
        z[:] = z_r
        self.last = QPStatus.RELAXED
        return Attempt(QPStatus.RELAXED, iters, r.x[:n], r.x)
