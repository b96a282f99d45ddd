"""The QP blocks: the contact wrench cone against corner forces, the layout of BlockQP, the relaxed QP."""

import copy

import numpy as np
import pytest
from scipy.optimize import linprog

from balance_harness.controllers.blocks import contact_wrench_cone
from balance_harness.controllers.qp import BlockBase, BlockQP, QPData


def corner_generators(x, y, mu):
    """The 16 edges of the 4 corner friction pyramids as wrenches at the rectangle's centre.  # (6, 16)"""
    gens = []
    for c in ((x, y, 0.0), (x, -y, 0.0), (-x, -y, 0.0), (-x, y, 0.0)):
        for a, b in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
            f = np.array([a * mu, b * mu, 1.0])
            gens.append(np.concatenate([f, np.cross(c, f)]))
    return np.array(gens).T


@pytest.mark.parametrize("x,y,mu", [(0.105, 0.062, 0.3 / np.sqrt(2)), (0.2, 0.05, 0.8), (0.03, 0.1, 0.1)])
def test_contact_wrench_cone_is_the_corner_force_cone(x, y, mu):
    """A wrench satisfies U w ≤ 0 exactly when corner forces inside the pyramids produce it (LP), on wrenches
    drawn near the cone's boundary; and every generator satisfies it."""
    U = contact_wrench_cone(x, y, mu)
    G = corner_generators(x, y, mu)
    assert U.shape == (16, 6)
    assert np.all(U @ G <= 1e-15)
    rng = np.random.default_rng(0)
    inside = outside = 0
    for _ in range(600):
        w = G @ rng.exponential(size=16)  # inside
        w += (
            rng.normal(size=6)
            * rng.uniform(0.0, 0.5)
            * np.abs(w).max()
            * np.array([1, 1, 1, x, y, 0.5 * (x + y)])
        )
        feasible = linprog(np.zeros(16), A_eq=G, b_eq=w, bounds=[(0, None)] * 16, method="highs").status == 0
        assert bool(np.all(U @ w <= 1e-12)) == feasible, w
        inside += feasible
        outside += not feasible
    assert inside > 50 and outside > 50


class _Cost(BlockBase):
    name = "c"
    dynamic = False

    def setup(self, qp, rows):
        qp.H[0, 0] += 2.0


class _Rows(BlockBase):
    def __init__(self, name, kind, n, relaxable=False):
        self.name, self.kind, self.n_rows, self.relaxable = name, kind, n, relaxable
        self.calls = 0

    def update(self, terms, qp, rows):
        self.calls += 1
        target = qp.A if self.kind == "eq" else qp.C
        target[rows, :] = terms


def test_block_layout_rows_and_relaxed_qp():
    blocks = [_Rows("e1", "eq", 2), _Rows("i1", "ineq", 3, relaxable=True), _Cost(), _Rows("i2", "ineq", 1)]
    b = BlockQP(4, blocks)
    assert (b.n_eq, b.n_in, b.n_slack) == (2, 4, 3)
    assert b.rows("e1") == slice(0, 2) and b.rows("i1") == slice(0, 3) and b.rows("i2") == slice(3, 4)
    assert b.slack_columns("i1") == slice(4, 7)
    qp = b.update(1.0)
    assert blocks[0].calls == 1 and qp.H[0, 0] == 2.0 and np.all(qp.C == 1.0)
    r = b.relaxed(slack_weight=5.0)
    assert r.n == 7
    np.testing.assert_array_equal(r.C[:3, 4:], -np.eye(3))
    np.testing.assert_array_equal(r.C[3, 4:], 0.0)
    np.testing.assert_array_equal(np.diag(r.H)[4:], 5.0)
    np.testing.assert_array_equal(r.C[:, :4], qp.C)
    with pytest.raises(KeyError, match="no QP block 'x'; blocks: e1, i1, c, i2"):
        b.rows("x")
    with pytest.raises(ValueError, match="two QP blocks named"):
        BlockQP(4, [_Cost(), _Cost()])


class _OwnVars(BlockBase):
    """An equality block with 2 variables of its own: ``x_0 − u_k = 0`` and the cost ``‖u‖²``."""

    name, kind, n_rows, n_vars, dynamic = "own", "eq", 2, 2, False

    def setup(self, qp, rows):
        qp.A[rows, 0] = 1.0
        qp.A[rows, self.cols] = -np.eye(2)
        qp.H[self.cols, self.cols] += 2.0 * np.eye(2)


def test_blocks_own_variables_follow_the_problem_and_precede_the_slacks():
    own, other = _OwnVars(), _OwnVars()
    other.name = "own2"
    b = BlockQP(4, [_Rows("i1", "ineq", 3, relaxable=True), own, other])
    assert b.n == 8 and own.cols == slice(4, 6) and other.cols == slice(6, 8)
    np.testing.assert_array_equal(b.qp.A[:2, 4:6], -np.eye(2))
    np.testing.assert_array_equal(b.qp.A[2:, 6:8], -np.eye(2))
    assert b.slack_columns("i1") == slice(8, 11)
    r = b.relaxed(slack_weight=5.0)
    assert r.n == 11 and r.H[4, 4] == 2.0 and r.H[8, 8] == 5.0
    np.testing.assert_array_equal(r.C[:, 8:], -np.eye(3))


class _Lazy(_Rows):
    """Inequality rows left out of the screened QP, ``x_0 ≤ up`` (``up`` set by the test)."""

    lazy = True

    def setup(self, qp, rows):
        qp.C[rows, 0] = 1.0
        qp.up[rows] = 1.0

    def update(self, terms, qp, rows):
        """Constant rows."""


def test_lazy_rows_come_last_and_the_screened_qp_is_views_of_the_qp():
    lazy = _Lazy("lazy", "ineq", 2)
    rows = [_Rows("e1", "eq", 1), lazy, _Rows("i1", "ineq", 3, relaxable=True), _Rows("i2", "ineq", 1)]
    b = BlockQP(4, rows)
    assert b.rows("i1") == slice(0, 3) and b.rows("i2") == slice(3, 4) and b.rows("lazy") == slice(4, 6)
    assert b.n_lazy == 2 and b.slack_columns("i1") == slice(4, 7)
    qp = b.update(2.0)
    s = b.screened()
    assert s.C.shape == (4, 4) and np.shares_memory(s.C, qp.C) and np.shares_memory(s.A, qp.A)
    np.testing.assert_array_equal(s.C, qp.C[:4])
    np.testing.assert_array_equal(s.up, qp.up[:4])
    stacked = s.stacked_rows()  # DAQP reads the screened rows in place too
    assert stacked is not None and stacked.shape == (5, 4) and np.shares_memory(stacked, qp.AC)
    np.testing.assert_array_equal(stacked, np.vstack([qp.A, qp.C[:4]]))
    x = np.array([3.0, 0.0, 0.0, 0.0])
    assert b.lazy_violation(x) == 2.0 and b.lazy_violation(0.5 * x) == 0.5
    r = b.relaxed(slack_weight=5.0)
    np.testing.assert_array_equal(r.C[4:, 4:], 0.0)  # no slack for the lazy rows


def test_stacked_rows_only_while_a_and_c_are_the_parts_of_ac():
    qp = QPData.zeros(3, 1, 2)
    assert qp.stacked_rows() is qp.AC
    assert copy.deepcopy(qp).stacked_rows() is None  # its arrays copied apart
    assert copy.copy(qp).stacked_rows() is qp.AC  # the same arrays
    qp.C = qp.C.copy()
    assert qp.stacked_rows() is None
    ac = np.zeros((3, 3))
    swapped = QPData(np.eye(3), np.zeros(3), ac[1:], np.zeros(2), ac[:1], np.zeros(1), np.zeros(1), ac)
    assert swapped.stacked_rows() is None  # not made by QPData.stacked (here: C before A in the buffer)
    made = QPData.stacked(np.eye(3), np.zeros(3), ac, 1, np.zeros(1), np.zeros(2), np.zeros(2))
    assert made.stacked_rows() is ac and np.shares_memory(made.C, ac)


def test_qpdata_zeros():
    qp = QPData.zeros(3, 1, 2)
    assert qp.n == 3 and qp.A.shape == (1, 3) and np.all(qp.lo < -1e19) and np.all(qp.up > 1e19)
