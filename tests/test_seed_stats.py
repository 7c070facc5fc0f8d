"""Spread over seeds and the paired-gap rule that calls a finding (oracles: hand computation)."""

import math

import pytest

from lt3d.eval.seed_stats import PairedGap, Spread


def test_spread_is_mean_and_sample_sd():
    s = Spread.of([1.0, 2.0, 3.0])
    assert s.mean == 2.0 and s.sd == 1.0  # sqrt(((-1)^2 + 0 + 1^2) / (3 - 1))
    one = Spread.of([4.0])
    assert one.mean == 4.0 and math.isnan(one.sd)
    assert all(math.isnan(v) for v in (Spread.of([1.0, float("nan")]).mean, Spread.of([]).mean))


def test_a_gap_every_seed_agrees_on_and_larger_than_its_sd_is_called():
    g = PairedGap.of([5.0, 6.0, 7.0], [1.0, 1.0, 1.0])
    assert g.gaps == (4.0, 5.0, 6.0) and (g.up, g.down) == (3, 0)
    assert g.spread.mean == 5.0 and g.spread.sd == 1.0 and g.called
    assert PairedGap.of([0.0, 1.0], [2.0, 2.5]).called  # gaps -2, -1.5: mean -1.75, sd 0.354


@pytest.mark.parametrize(
    "method, base, why",
    [
        ([2.0, 0.0, 3.0], [1.0, 1.0, 1.0], "gaps 1, -1, 2: the seeds disagree"),
        ([1.5, 1.6, 4.0], [1.0, 1.0, 1.0], "gaps 0.5, 0.6, 3.0: all up, but mean 1.37 < sd 1.42"),
        ([3.0], [1.0], "one seed has no spread"),
        ([3.0, float("nan")], [1.0, 1.0], "a seed without the figure"),
        ([1.0, 1.0], [1.0, 1.0], "no change"),
    ],
)
def test_other_gaps_are_not_called(method, base, why):
    assert not PairedGap.of(method, base).called, why


def test_a_gap_needs_a_value_per_seed_on_both_sides():
    with pytest.raises(ValueError, match="one value per seed"):
        PairedGap.of([1.0, 2.0], [1.0])
