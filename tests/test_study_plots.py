"""The study's table.png: what its whiskers say (the seeds' sd, the scene-bootstrap interval)."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("matplotlib")

import lt3d.plotting  # noqa: E402
from lt3d.study.plots import seed_bars  # noqa: E402


def _capture(monkeypatch):
    """The figures seed_bars would save (it imports lt3d.plotting.save_figure when called)."""
    figures = []
    monkeypatch.setattr(lt3d.plotting, "save_figure", lambda fig, path, style: figures.append(fig))
    return figures


def _whiskers(ax):
    """(line width, sorted list of (x, y_lo, y_hi)) of every vertical error-bar segment."""
    out = {}
    for coll in ax.collections:
        for seg in coll.get_segments():
            (x0, y0), (x1, y1) = seg
            if x0 == x1:
                out.setdefault(float(coll.get_linewidth()[0]), []).append((round(x0, 9), y0, y1))
    return {w: sorted(v) for w, v in out.items()}


# Four groups (Many, Medium, Few, All) of two methods: (mean, sd) and the intervals (lo, hi), in %.
ROWS = {
    "A": [(10.0, 1.0), (20.0, 2.0), (5.0, 0.5), (12.0, 1.5)],
    "B": [(30.0, 3.0), (8.0, 1.0), (2.0, 0.2), (14.0, 1.0)],
}
CIS = {
    "A": [(7.0, 14.0), (15.0, 22.0), (4.5, 9.0), (10.0, 13.0)],
    "B": [(25.0, 31.0), (6.0, 12.0), (1.0, 3.0), (13.0, 16.0)],
}


def test_with_intervals_the_thin_whiskers_span_lo_to_hi_and_the_thick_ones_the_sd(tmp_path, monkeypatch):
    figures = _capture(monkeypatch)
    seed_bars(tmp_path, ROWS, [0, 1, 2], CIS)
    (ax,) = figures[0].axes
    by_width = _whiskers(ax)
    thin, thick = by_width[min(by_width)], by_width[max(by_width)]
    # by hand: per bar (lo, hi) of the interval, and mean -/+ sd
    expected_ci = sorted((lo, hi) for m in ROWS for lo, hi in CIS[m])
    expected_sd = sorted((mean - sd, mean + sd) for m in ROWS for mean, sd in ROWS[m])
    np.testing.assert_allclose(sorted((lo, hi) for _, lo, hi in thin), expected_ci, atol=1e-9)
    np.testing.assert_allclose(sorted((lo, hi) for _, lo, hi in thick), expected_sd, atol=1e-9)
    assert "scene-bootstrap" in ax.get_title()
    # each bar's two whiskers stand at its own x
    assert {x for x, *_ in thin} == {x for x, *_ in thick}
    assert len({x for x, *_ in thin}) == 8


def test_without_intervals_the_whiskers_are_the_sd(tmp_path, monkeypatch):
    figures = _capture(monkeypatch)
    seed_bars(tmp_path, ROWS, [0, 1], None)
    (ax,) = figures[0].axes
    (segments,) = _whiskers(ax).values()
    heights = sorted(round(hi - lo, 9) for _, lo, hi in segments)
    assert heights == pytest.approx(sorted(2 * sd for m in ROWS for _, sd in ROWS[m]))
    assert "± 1 sd" in ax.get_title()
    assert np.isfinite([lo for _, lo, _ in segments]).all()
