"""Spread over training seeds, and when a difference between two rows is a finding.

Rows of one study share their trainings: with the same seed, "CenterPoint + hierarchy +
rescore" rescored the very boxes of "CenterPoint + hierarchy". The question "does rescoring
help?" is then about the *paired* gap (same seed, method minus its base), whose spread over
seeds is usually far below either row's own spread, because the detector's luck cancels.
For two separate trainings with the same seed (with and without the hierarchy) the pairing
shares nothing but the seed, and the sd of the gaps is then simply the spread of a difference
of two independent figures.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Spread:
    """Mean and sample sd (n - 1) of one figure over seeds; NaN when any seed's value is NaN,
    sd NaN for one seed.
    """

    mean: float
    sd: float

    @classmethod
    def of(cls, values: Sequence[float]) -> Spread:
        if not values or any(math.isnan(v) for v in values):
            return cls(float("nan"), float("nan"))
        return cls(statistics.fmean(values), statistics.stdev(values) if len(values) > 1 else float("nan"))


@dataclass(frozen=True)
class PairedGap:
    """``method - base`` of one figure, seed by seed (the same units as the figure, e.g. mAP
    points). ``up`` / ``down``: how many seeds the gap is > 0 / < 0.
    """

    gaps: tuple[float, ...]

    @property
    def spread(self) -> Spread:
        return Spread.of(self.gaps)

    @property
    def up(self) -> int:
        return sum(g > 0 for g in self.gaps)

    @property
    def down(self) -> int:
        return sum(g < 0 for g in self.gaps)

    @property
    def called(self) -> bool:
        """A finding: at least two seeds, every seed moves the same way, and the mean gap exceeds
        the sd of the gaps (|mean| > sd). Anything less is reported as not called.
        """
        s = self.spread
        n = len(self.gaps)
        return n >= 2 and not math.isnan(s.mean) and (self.up == n or self.down == n) and abs(s.mean) > s.sd

    @classmethod
    def of(cls, method: Sequence[float], base: Sequence[float]) -> PairedGap:
        if len(method) != len(base):
            raise ValueError(f"paired gap needs one value per seed on both sides, got {len(method)} and {len(base)}")
        return cls(tuple(float(m) - float(b) for m, b in zip(method, base)))
