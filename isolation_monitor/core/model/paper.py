"""Table 1 of the seed paper (the 350 t spacecraft shaker block): measured and math-model frequencies.

The reference facility file (`name: spacecraft-shaker-350t`) reconstructs that system, so its model is
compared against these values. Mode 3's test value is printed "1.36-140" in the paper, read as 1.36-1.40 Hz.
"""

from __future__ import annotations

from dataclasses import dataclass

REFERENCE_FACILITY_NAME = "spacecraft-shaker-350t"
MATH_TOLERANCE = 0.03  # our reconstruction must reproduce the "Math Mod." column within 3 %


@dataclass(frozen=True)
class PaperMode:
    """One row of Table 1: mode number, the paper's shape name, test range (Hz), math model (Hz), its % error."""

    number: int
    shape: str
    test_hz: tuple[float, float]  # (low, high); equal unless the paper gives a range
    math_hz: float
    paper_error_pct: float  # the paper's own "Test-Math % Error" column, as printed

    @property
    def test_mid_hz(self) -> float:
        """The test value, or the middle of the test range."""
        return 0.5 * (self.test_hz[0] + self.test_hz[1])


TABLE1: tuple[PaperMode, ...] = (
    PaperMode(1, "Pitching", (1.27, 1.27), 1.233, 2.76),
    PaperMode(2, "Rolling", (1.32, 1.32), 1.36, -5.76),
    PaperMode(3, "Rocking", (1.36, 1.40), 1.42, -2.9),
    PaperMode(4, "Rocking", (1.84, 1.84), 1.882, -2.3),
    PaperMode(5, "Rocking", (1.97, 1.97), 1.893, -3.9),
    PaperMode(6, "Pit. & Roll.", (1.97, 1.97), 2.242, -13.0),
)


def math_frequencies_hz() -> tuple[float, ...]:
    """The paper's math-model frequencies in mode order (ascending)."""
    return tuple(m.math_hz for m in TABLE1)


def measured_frequencies_hz() -> tuple[float, ...]:
    """The paper's measured frequencies (middle of a range) in mode order."""
    return tuple(m.test_mid_hz for m in TABLE1)


def percent_difference(ours: float, theirs: float) -> float:
    """(ours − theirs) / theirs in %."""
    return 100.0 * (ours - theirs) / theirs
