"""QP solvers behind one interface (``solver.name``): DAQP (the default) and proxsuite.

DAQP is the default because, on this controller's QPs, it is both faster and exact where proxsuite is
not (docs/performance.md): the two agree on the solution (forces to 1e-6 N, tests/test_qp_backend.py), but
proxsuite reports some feasible QPs as failed (a warm start that stalls, or its infeasibility thresholds
under the failure-mode budget), which sends a step to the relaxed QP, and a false failure can keep the
controller in failure mode long enough for a robot to fall that stands with DAQP.

Both solve ``min ½ xᵀHx + gᵀx  s.t.  A x = b,  lo ≤ C x ≤ up``
(:class:`balance_harness.controllers.qp.QPData`), keep their workspace between ticks (warm start) and take a
small *budget* while a failure persists (:meth:`QPSolver.solve`'s ``budget``): an infeasible QP, which the
robot meets when it tips, must not run to the iteration limit every tick.

proxsuite is pinned to its SSE build so that the same QP gives the same solution, bit for bit: proxsuite
ships SSE, AVX2 and AVX-512 builds and loads the widest one the CPU supports; its AVX2/AVX-512 builds
return one of two solutions, about 1e-12 apart, for bit-identical QP data, depending on where proxsuite's
own heap buffers land (docs/performance.md), and near a fall that difference grows into different trial
metrics. Set ``BALANCE_HARNESS_PROXSUITE=native`` to let proxsuite
choose (not reproducible). Import ``proxsuite`` from here, before anything else imports it.
"""

from __future__ import annotations

import importlib
import importlib.util
import os
import sys
import types
from typing import Any, Protocol

import numpy as np

from balance_harness.controllers.qp import QPData

#: ``balance.qp_solver`` values
QP_SOLVERS = ("proxsuite", "daqp")


def _import_proxsuite_sse() -> types.ModuleType:
    """``proxsuite``, its SSE build loaded (unless ``BALANCE_HARNESS_PROXSUITE=native``, or already imported).

    proxsuite's ``__init__`` loads the widest build whose check in its own ``proxsuite.instructionset``
    extension passes. That extension is imported here first, from proxsuite's package, and its two
    checks (``has_AVX512F``, ``has_AVX2``) are made to answer no before the package's ``__init__`` runs:
    proxsuite's own dispatch then loads ``proxsuite_pywrap``, the SSE build. Only one build can be loaded
    in a process (a second one aborts it: both register the same types), so once ``proxsuite`` is
    imported it is used as it is.
    """
    if os.environ.get("BALANCE_HARNESS_PROXSUITE", "sse") == "native" or "proxsuite" in sys.modules:
        import proxsuite as native

        return native
    spec = importlib.util.find_spec("proxsuite")  # finds the package without running its __init__
    if spec is None or spec.loader is None or not spec.submodule_search_locations:
        raise ImportError("proxsuite is not installed")
    package = importlib.util.module_from_spec(spec)
    sys.modules["proxsuite"] = package
    try:
        checks: Any = importlib.import_module("proxsuite.instructionset")  # a compiled module
        saved = checks.has_AVX512F, checks.has_AVX2
        checks.has_AVX512F = checks.has_AVX2 = lambda: False
        try:
            spec.loader.exec_module(package)
        finally:
            checks.has_AVX512F, checks.has_AVX2 = saved
    except BaseException:
        for name in [n for n in sys.modules if n == "proxsuite" or n.startswith("proxsuite.")]:
            del sys.modules[name]
        raise
    return package


proxsuite = _import_proxsuite_sse()


def build_name() -> str:
    """Name of the loaded proxsuite extension (``proxsuite_pywrap`` is the SSE build)."""
    sub = getattr(proxsuite, "_submodule", None)
    return str(getattr(sub, "__name__", "unknown"))


class Settings(Protocol):
    """What a solver reads of its settings (:class:`balance_harness.controllers.solve.SolverConfig`).

    Attributes:
        eps_abs: absolute tolerance on the residuals (proxsuite ``eps_abs``, DAQP ``primal_tol``).
        max_iter: iteration limit of a normal solve.
        max_iter_failing: iteration limit while a failure persists (the budget).
        eps_inf_failing: proxsuite's infeasibility thresholds while a failure persists; otherwise 1e-12,
            low enough never to flag a feasible QP (at 1e-4 proxsuite flagged about half of the feasible
            warm-started QPs of a standing trial infeasible).
        eq_reduction: DAQP eliminates the equality rows before its active-set iterations (its
            ``eq_reduction`` setting): the same solution to rounding, less work.
    """

    @property
    def eps_abs(self) -> float:
        """Absolute tolerance."""
        ...

    @property
    def max_iter(self) -> int:
        """Iteration limit of a normal solve."""
        ...

    @property
    def max_iter_failing(self) -> int:
        """Iteration limit under the budget."""
        ...

    @property
    def eps_inf_failing(self) -> float:
        """The infeasibility thresholds of proxsuite under the budget."""
        ...

    @property
    def eq_reduction(self) -> bool:
        """DAQP eliminates the equality rows."""
        ...


class QPSolver(Protocol):
    """A QP solver keeping its workspace between calls.

    Attributes:
        x: the last solution.  # (n,)
        iterations: iterations of the last :meth:`solve` (all its attempts).
    """

    x: np.ndarray
    iterations: int

    def solve(self, qp: QPData, budget: bool = False, warm: tuple[np.ndarray, ...] | None = None) -> bool:
        """Solve ``qp``; True when solved to tolerance.

        Args:
            qp: this tick's data (the same sizes every call).
            budget: a failure persists: give up early (``max_iter_failing``).
            warm: with ``budget``, an explicit starting point ``(x, y, z)`` (proxsuite); None: the previous
                solution.
        """
        ...

    def duals(self) -> tuple[np.ndarray, np.ndarray]:
        """The last solution's equality and inequality multipliers (for a warm start)."""
        ...

    def reset(self) -> None:
        """Forget the workspace (the next solve is cold)."""
        ...


class ProxsuiteSolver:
    """proxsuite's dense ProxQP, warm started from the previous solution.

    Args:
        n: variables.
        n_eq: equality rows.
        n_in: inequality rows.
        settings: the settings.
    """

    _EPS_INF = 1e-12

    def __init__(self, n: int, n_eq: int, n_in: int, settings: Settings) -> None:
        self.settings = settings
        self._qp = proxsuite.proxqp.dense.QP(n, n_eq, n_in)
        st = self._qp.settings
        st.eps_abs = settings.eps_abs
        st.eps_rel = 0.0
        st.max_iter = settings.max_iter
        st.max_iter_in = 10
        st.eps_primal_inf = st.eps_dual_inf = self._EPS_INF
        st.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
        st.verbose = False
        self._initialized = False
        self.x = np.zeros(n)
        self.iterations = 0

    def reset(self) -> None:
        """The next solve initializes the QP anew (cold)."""
        self._initialized = False

    def duals(self) -> tuple[np.ndarray, np.ndarray]:
        """The last ``(y, z)``."""
        return self._qp.results.y, self._qp.results.z

    def _solved(self) -> bool:
        return bool(self._qp.results.info.status == proxsuite.proxqp.QPSolverOutput.PROXQP_SOLVED)

    def solve(self, qp: QPData, budget: bool = False, warm: tuple[np.ndarray, ...] | None = None) -> bool:
        """Update (or init) and solve; a stalled warm start is retried cold once (not under a budget)."""
        p = self._qp
        if self._initialized:
            p.update(*qp.arrays())
        else:
            p.init(*qp.arrays())
            self._initialized = True
        st = self.settings
        if budget:
            s = p.settings
            s.max_iter = st.max_iter_failing
            s.eps_primal_inf = s.eps_dual_inf = st.eps_inf_failing
            try:
                if warm is None:
                    p.solve()
                else:
                    s.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START
                    p.solve(*warm)
            finally:
                s.max_iter = st.max_iter
                s.eps_primal_inf = s.eps_dual_inf = self._EPS_INF
                s.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
            self.iterations = int(p.results.info.iter)
        else:
            p.solve()
            self.iterations = int(p.results.info.iter)
            if not self._solved():
                # a warm start from a far-away previous solution can stall at max_iter: retry cold once
                p.settings.initial_guess = proxsuite.proxqp.InitialGuess.NO_INITIAL_GUESS
                p.solve()
                p.settings.initial_guess = proxsuite.proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT
                self.iterations += int(p.results.info.iter)
        self.x = p.results.x
        return self._solved()


class DaqpSolver:
    """DAQP (Arnström, Bemporad & Axehill 2022): a dual active-set solver, exact on convergence.

    The equalities and inequalities are stacked (``[A; C]``, the equalities flagged immutable; the QP's
    own ``AC`` when it has one, else a copy); the workspace, and with it the active set, is kept between
    ticks. Under a budget the iteration limit is ``max_iter_failing``. A cold start (after
    :meth:`reset`, a failed solve or refused data) keeps the workspace and only clears its working set:
    the same iterates as a new workspace's, bit for bit, without allocating one (``docs/performance.md``).

    Args:
        n: variables.
        n_eq: equality rows.
        n_in: inequality rows.
        settings: the settings.
    """

    _EQ = 5  # DAQP's sense flags: ACTIVE | IMMUTABLE

    def __init__(self, n: int, n_eq: int, n_in: int, settings: Settings) -> None:
        import daqp

        self.settings = settings
        self._daqp = daqp
        self._model: Any = None
        self._cold = True  # the next solve starts from an empty working set
        self._iter_limit = -1  # the model's iteration limit (-1: not set on this model)
        self.n_eq = n_eq
        self._ac = np.zeros((n_eq + n_in, n))
        self._up = np.zeros(n_eq + n_in)
        self._lo = np.zeros(n_eq + n_in)
        self._sense = np.zeros(n_eq + n_in, dtype=np.int32)
        self._sense[:n_eq] = self._EQ
        self.x = np.zeros(n)
        self.iterations = 0
        self._lam = np.zeros(n_eq + n_in)

    def reset(self) -> None:
        """The next solve starts cold, from an empty working set (the equalities only)."""
        self._cold = True

    def duals(self) -> tuple[np.ndarray, np.ndarray]:
        """The last multipliers ``(y, z)`` (equalities, inequalities)."""
        return self._lam[: self.n_eq], self._lam[self.n_eq :]

    def _limits(self, iter_limit: int) -> None:
        """DAQP's settings for this solve, written only when they change (a new model, or the budget)."""
        if iter_limit == self._iter_limit:
            return
        s = self._model.settings
        s["iter_limit"] = iter_limit
        s["primal_tol"] = self.settings.eps_abs
        s["eq_reduction"] = int(self.settings.eq_reduction)
        self._model.settings = s
        self._iter_limit = iter_limit

    def solve(self, qp: QPData, budget: bool = False, warm: tuple[np.ndarray, ...] | None = None) -> bool:
        """Update (or set up) and solve."""
        ne = self.n_eq
        ac = qp.stacked_rows()
        if ac is None:  # A and C apart: stacked here
            ac = self._ac
            ac[:ne] = qp.A
            ac[ne:] = qp.C
        self._up[:ne] = qp.b
        self._up[ne:] = qp.up
        self._lo[:ne] = qp.b
        self._lo[ne:] = qp.lo
        if self._model is None:
            self._model = self._daqp.Model()
            self._iter_limit = -1
            flag = self._model.setup(qp.H, qp.g, ac, self._up, self._lo, self._sense)[0]
            if flag < 0:  # no workspace to keep: the next solve sets one up anew
                self._model = None
        else:  # warm: the last solve's working set; cold: the sense flags' (the equalities)
            sense = self._sense if self._cold else None
            flag = self._model.update(H=qp.H, f=qp.g, A=ac, bupper=self._up, blower=self._lo, sense=sense)
        if flag < 0:  # e.g. lower bounds above upper ones, or H not positive definite
            self.reset()
            self.iterations = 0
            return False
        self._cold = False
        st = self.settings
        self._limits(st.max_iter_failing if budget else st.max_iter)
        x, _, flag, info = self._model.solve()
        self.iterations = int(info["iterations"])
        ok = flag > 0
        if ok:
            self.x = np.asarray(x)
            self._lam = np.asarray(info["lam"])
        else:  # the active set of a failed solve is no warm start
            self.reset()
        return bool(ok)


def make_solver(name: str, n: int, n_eq: int, n_in: int, settings: Settings) -> QPSolver:
    """The solver named ``name`` (:data:`QP_SOLVERS`), with ``settings``' tolerances and iteration limits.

    Raises:
        ValueError: an unknown name.
    """
    if name == "proxsuite":
        return ProxsuiteSolver(n, n_eq, n_in, settings)
    if name == "daqp":
        return DaqpSolver(n, n_eq, n_in, settings)
    raise ValueError(f"qp_solver = {name!r}: allowed {', '.join(map(repr, QP_SOLVERS))}")
