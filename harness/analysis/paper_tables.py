"""The paper's own results (Giftsun, Del Prete, Lamiraux, ICINCO 2017, Tables 2 and 3) as data.

Each table has one row per uncertainty cell, in the paper's order (mass-major), and for each controller
the percentage of falls over 100 trials, the average time to complete the motion [s] and the average
final distance of the end-effector to the target [mm]. The numbers are copied verbatim from the paper
(HRP-2, the authors' own simulator); see ``balance-harness reproduce``.
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class PaperResult:
    """One controller's results in one cell of a paper table.

    Attributes:
        falls_pct: falls over the 100 trials of the cell [%].
        task_time_s: average time to complete the motion [s].
        task_error_mm: average final distance of the end-effector to the target [mm].
    """

    falls_pct: float
    task_time_s: float
    task_error_mm: float


@dataclass(frozen=True)
class PaperRow:
    """One row (uncertainty cell) of a paper table.

    Attributes:
        mass_error_pct: max mass error [%].
        com_error_mm: max CoM error [mm].
        results: ``{"classic": PaperResult, "robust": PaperResult}``.
    """

    mass_error_pct: float
    com_error_mm: float
    results: dict[str, PaperResult]


@dataclass(frozen=True)
class PaperTable:
    """A results table of the paper.

    Attributes:
        number: table number in the paper.
        test: the paper's test ("Test 1", "Test 2").
        scenario: stem of the scenario file reproducing it (``scenarios/<scenario>.toml``).
        caption: short description.
        trials_per_cell: trials per cell in the paper.
        rows: the rows in the paper's order.
    """

    number: int
    test: str
    scenario: str
    caption: str
    trials_per_cell: int
    rows: tuple[PaperRow, ...]

    def row(self, mass_error_pct: float, com_error_mm: float) -> PaperRow | None:
        """The row of a cell, or None if the paper has no such cell."""
        for r in self.rows:
            if abs(r.mass_error_pct - mass_error_pct) < 1e-9 and abs(r.com_error_mm - com_error_mm) < 1e-9:
                return r
        return None


def _row(
    m: float, c: float, classic: tuple[float, float, float], robust: tuple[float, float, float]
) -> PaperRow:
    return PaperRow(m, c, {"classic": PaperResult(*classic), "robust": PaperResult(*robust)})


#: Table 2 (Test 1): target far in front of the robot.
TABLE_2 = PaperTable(
    number=2,
    test="Test 1",
    scenario="reach_far",
    caption="target far in front of the robot (paper §4.3)",
    trials_per_cell=100,
    rows=(
        _row(10, 10, (31, 4.4, 49), (3, 4.5, 60)),
        _row(10, 20, (33, 4.3, 52), (1, 4.5, 69)),
        _row(10, 40, (45, 4.3, 55), (3, 4.7, 102)),
        _row(20, 10, (38, 4.2, 49), (11, 4.5, 77)),
        _row(20, 20, (49, 4.5, 51), (9, 4.55, 103)),
        _row(20, 40, (45, 4.5, 59), (14, 4.72, 122)),
    ),
)

#: Table 3 (Test 2): target closer to the robot, faster reaching (higher gains).
TABLE_3 = PaperTable(
    number=3,
    test="Test 2",
    scenario="reach_fast",
    caption="target closer, faster reaching (paper §4.4)",
    trials_per_cell=100,
    rows=(
        _row(10, 10, (29, 3.94, 2), (0, 3.4, 2)),
        _row(10, 20, (35, 3.4, 2), (2, 3.0, 2)),
        _row(10, 40, (42, 3.86, 4), (0, 2.6, 4)),
        _row(20, 10, (43, 3.6, 3), (0, 2.8, 4)),
        _row(20, 20, (45, 3.5, 3), (0, 2.5, 4)),
        _row(20, 40, (45, 3.0, 5), (0, 2.1, 5)),
    ),
)

#: the paper's tables by scenario stem
PAPER_TABLES: dict[str, PaperTable] = {t.scenario: t for t in (TABLE_2, TABLE_3)}
