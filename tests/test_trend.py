"""Trend statistics and drift flags (paper §5.2, Figure 16)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epec_ground.config import TrendConfig
from epec_ground.history import CorrectionArrays, VerificationRecord
from epec_ground.report.plots import plot_field, plot_trend
from epec_ground.trend import (
    CSV_COLUMNS,
    compute_trend,
    cusum_region,
    detect_drift,
    grouped_percentile,
    page_cusum,
    per_sol_stats,
    trend_csv,
)

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def field_m(position_m):
    """A smooth correction field: 5 mm offset plus ~1 mm per 10 cm of gradient."""
    gradient = np.array([[0.01, -0.004, 0.002], [0.003, 0.008, -0.002], [-0.002, 0.004, 0.01]])
    return np.array([0.004, -0.002, 0.003]) + (position_m - [0.8, 0.0, 0.2]) @ gradient.T


def synthetic(rng, sols=120, per_sol=6, vehicles=("MER1",), step=None, noise_m=0.0007):
    """Corrections of targets that wander over a 0.45 m workspace, one cluster per sol.

    ``step = (vehicle, from_sol, axis, size_m, center_m, radius_m)`` adds a sustained change
    to the corrections inside a sphere."""
    columns = {k: [] for k in ("vehicle", "sol", "kin", "corr")}
    for vehicle in vehicles:
        for sol in range(sols):
            center = rng.uniform([0.6, -0.2, 0.0], [1.05, 0.25, 0.45])
            kin = center + rng.normal(0.0, 0.02, (per_sol, 3))
            corr = field_m(kin) + rng.normal(0.0, noise_m, (per_sol, 3))
            if step and vehicle == step[0] and sol >= step[1]:
                inside = np.linalg.norm(kin - step[4], axis=1) < step[5]
                corr[inside, step[2]] += step[3]
            columns["vehicle"] += [vehicle] * per_sol
            columns["sol"] += [sol] * per_sol
            columns["kin"].append(kin)
            columns["corr"].append(corr)
    kin, corr = np.vstack(columns["kin"]), np.vstack(columns["corr"])
    return CorrectionArrays(np.array(columns["vehicle"]), np.array(columns["sol"]), kin,
                            kin - corr, corr)


@settings(max_examples=40, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=1, max_size=60))
def test_page_cusum_matches_its_recursion(increments):
    expected, s = [], 0.0
    for x in increments:
        s = max(0.0, s + x)
        expected.append(s)
    np.testing.assert_allclose(page_cusum(np.array(increments)), expected, atol=1e-9)


def test_grouped_percentile_matches_numpy():
    rng = np.random.default_rng(1)
    sizes = [1, 2, 7, 20, 3]
    values = rng.normal(size=sum(sizes))
    starts = np.cumsum([0] + sizes[:-1])
    got = grouped_percentile(values, starts, 95.0)
    expected = [np.percentile(values[a:a + n], 95.0) for a, n in zip(starts, sizes)]
    np.testing.assert_allclose(got, expected, rtol=1e-12)


def test_per_sol_stats_and_verifications():
    arrays = synthetic(np.random.default_rng(2), sols=4, per_sol=5, vehicles=("MER1", "MER2"))
    verifications = [VerificationRecord("MER1", 2, "T1", None, (0.9, 0, 0.2), (0.9, 0, 0.2),
                                        (0.001, 0.0, 0.0), 0.001),
                     VerificationRecord("MER2", 9, "T4", None, (0.9, 0, 0.2), (0.9, 0, 0.2),
                                        (0.0, 0.002, 0.0), 0.002)]
    stats = per_sol_stats(arrays, verifications)
    assert [(s.vehicle, s.sol) for s in stats] == (
        [("MER1", i) for i in range(4)] + [("MER2", i) for i in range(4)] + [("MER2", 9)])
    one = stats[2]
    mine = (arrays.vehicle == "MER1") & (arrays.sol == 2)
    norms = np.linalg.norm(arrays.correction_m[mine], axis=1)
    assert one.records == 5 and one.verifications == 1 and one.mean_final_error_m == 0.001
    assert one.mean_norm_m == pytest.approx(norms.mean(), rel=1e-12)
    assert one.p95_norm_m == pytest.approx(np.percentile(norms, 95), rel=1e-12)
    np.testing.assert_allclose(one.mean_correction_m, arrays.correction_m[mine].mean(axis=0))
    assert stats[-1].records == 0 and stats[-1].verifications == 1


def test_drift_flag_fires_on_a_sustained_step():
    center = np.array([0.8, 0.0, 0.2])
    arrays = synthetic(np.random.default_rng(3), sols=500, per_sol=6,
                       step=("MER1", 300, 2, 0.004, center, 0.5))
    flags = detect_drift(arrays, TrendConfig())
    assert regions_with_enough_sols(arrays, TrendConfig()) >= 3
    assert flags, "a +4 mm z step over the whole workspace must be flagged"
    assert {(f.component, f.direction) for f in flags} == {("z", "+")}
    first = min(flags, key=lambda f: f.alarm_sol)
    assert 300 <= first.change_sol <= first.alarm_sol <= 380
    assert all(f.change_sol >= 300 for f in flags)
    assert all(f.shift_m == pytest.approx(0.004, abs=0.0015) for f in flags)


def test_no_drift_flag_on_noise_and_workspace_variation():
    # 3 vehicles x 400 sols: the correction varies by ~4 mm over the workspace and targets
    # move every sol, which a per-region test must not mistake for drift.
    arrays = synthetic(np.random.default_rng(4), sols=400, per_sol=6,
                       vehicles=("MER1", "MER2", "LAB"))
    config = TrendConfig()
    assert regions_with_enough_sols(arrays, config) >= 40    # the test has something to look at
    assert detect_drift(arrays, config) == []


def regions_with_enough_sols(arrays, config):
    """Regions with enough sols for the CUSUM (baseline + min_sols)."""
    cells = np.floor(arrays.kinematic_position_m / config.region_size_m).astype(int)
    sols_by_region = {}
    for vehicle, cell, sol in zip(arrays.vehicle, map(tuple, cells), arrays.sol):
        sols_by_region.setdefault((vehicle, cell), set()).add(int(sol))
    needed = config.baseline_sols + config.min_sols
    return sum(len(sols) >= needed for sols in sols_by_region.values())


def test_drift_config_is_honoured():
    center = np.array([0.8, 0.0, 0.2])
    arrays = synthetic(np.random.default_rng(5), sols=500, per_sol=6,
                       step=("MER1", 300, 0, -0.004, center, 0.5))
    assert {(f.component, f.direction) for f in detect_drift(arrays, TrendConfig())} == {
        ("x", "-")}
    # A shift threshold far above the step and a large decision interval: no flag.
    assert detect_drift(arrays, TrendConfig(drift_threshold_m=0.02,
                                            decision_sigmas=50.0)) == []


def one_region(rng, step_m=0.0, sols=60, step_sol=30, noise_m=0.001):
    """One region, one correction a sol at its centre, 1 mm noise per component, and a
    +z step of ``step_m`` from ``step_sol`` on."""
    corrections_m = rng.normal(0.0, noise_m, (sols, 3))
    corrections_m[step_sol:, 2] += step_m
    return np.arange(sols), np.zeros((sols, 3)), corrections_m


def test_drift_sensitivity_at_the_defaults():
    """Detection delay and false alarms of the CUSUM at the defaults (3 mm threshold,
    decision interval 5 sigma), over 300 seeded regions each. Measured: a 4-sigma step is
    flagged 1 sol after it starts (median; mean 1.48, at most 4, never before it); 11 false
    alarms in 300 x 100 noise-only sols x 3 components x 2 directions (one per ~16,000
    samples). A decision interval twice as large gives a median delay of 3 sols and no false
    alarm, half as large 198 false alarms: both fail here."""
    config = TrendConfig()
    rng = np.random.default_rng(7)
    delays = []
    for _ in range(300):
        flags = cusum_region(*one_region(rng, step_m=0.004), np.zeros(3), config)
        (flag,) = [f for f in flags if (f["component"], f["direction"]) == ("z", "+")]
        delays.append(flag["alarm_sol"] - 30)
    delays = np.array(delays)
    assert np.median(delays) == 1
    assert 1.2 <= delays.mean() <= 1.8
    assert delays.min() >= 0 and delays.max() <= 5
    rng = np.random.default_rng(8)
    false_alarms = sum(len(cusum_region(*one_region(rng, sols=112), np.zeros(3), config))
                       for _ in range(300))
    assert 4 <= false_alarms <= 25


def test_csv_and_pictures(tmp_path):
    arrays = synthetic(np.random.default_rng(6), sols=30, per_sol=4, vehicles=("MER1", "MER2"))
    result = compute_trend(arrays, [], TrendConfig())
    lines = trend_csv(result).splitlines()
    assert lines[0] == ",".join(CSV_COLUMNS)
    assert len(lines) == 1 + 60
    first = lines[1].split(",")
    assert first[:3] == ["MER1", "0", "4"]
    assert float(first[3]) == result.per_sol[0].mean_norm_m
    trend_png = plot_trend(result, arrays, [], tmp_path / "trend.png")
    field_png = plot_field(arrays, ["MER1", "MER2"], tmp_path / "field.png")
    assert trend_png.read_bytes()[:8] == PNG_MAGIC and field_png.read_bytes()[:8] == PNG_MAGIC


def test_empty_history_still_draws(tmp_path):
    empty = CorrectionArrays(np.array([], dtype=str), np.zeros(0, dtype=int),
                             np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3)))
    result = compute_trend(empty, [], TrendConfig())
    assert result.records == 0 and result.vehicles == () and result.drift == ()
    assert plot_trend(result, empty, [], tmp_path / "t.png").read_bytes()[:8] == PNG_MAGIC
    assert plot_field(empty, [], tmp_path / "f.png").read_bytes()[:8] == PNG_MAGIC


def test_field_arrows_and_sol_ticks_stay_inside_their_panels(tmp_path, monkeypatch):
    """field.png cut the arrows pointing out of the cloud of anchors (quiver leaves the heads
    out of the data limits); trend.png labelled sols 698.5, 699.0..."""
    import epec_ground.report.plots as plots

    drawn = []
    original = plots._figure_bytes

    def capture(fig):
        data = original(fig)   # draws the figure: aspect and margins are applied
        drawn.append([(ax.get_xlim(), ax.get_ylim(), ax.get_xticks(),
                       [np.asarray(c.U) for c in ax.collections if hasattr(c, "U")])
                      for ax in fig.axes])
        return data

    monkeypatch.setattr(plots, "_figure_bytes", capture)
    anchors_m = np.array([[0.86, 0.09, 0.10], [0.99, -0.19, 0.02], [1.01, 0.08, 0.04]])
    corrections_m = np.array([[0.015, 0.007, 0.018], [0.022, -0.009, 0.014],
                              [0.023, -0.003, 0.014]])
    arrays = CorrectionArrays(np.array(["MER1"] * 3), np.array([698, 698, 701]),
                              anchors_m + corrections_m, anchors_m, corrections_m)
    plot_field(arrays, ["MER1"], tmp_path / "field.png")
    panels = drawn[-1][:2]             # the two quiver axes (then come the colour bars)
    for (i, j), (xlim, ylim, _ticks, quivers) in zip(((0, 1), (0, 2)), panels):
        magnify = float(quivers[0][0] / corrections_m[0, i])   # the stated arrow factor
        assert magnify >= 1.0
        lo_y, hi_y = sorted(ylim)
        for head in anchors_m + magnify * corrections_m:
            assert xlim[0] <= head[i] <= xlim[1] and lo_y <= head[j] <= hi_y
    result = compute_trend(arrays, [], TrendConfig())
    plot_trend(result, arrays, [], tmp_path / "trend.png")
    ticks = np.concatenate([t for _x, _y, t, _q in drawn[-1]])
    assert np.all(ticks == np.round(ticks))


def _capture_figures(monkeypatch):
    import epec_ground.report.plots as plots

    figures = []
    original = plots._figure_bytes

    def capture(fig):
        figures.append(fig)
        return original(fig)

    monkeypatch.setattr(plots, "_figure_bytes", capture)
    return figures


def test_no_line_is_drawn_across_sols_without_data(tmp_path, monkeypatch):
    """trend.png joined sol 100 to sol 698 with a straight line as if measured between."""
    from epec_ground.report.plots import gap_broken

    x, y = gap_broken([100, 101, 698, 699, 701], [1.0, 2.0, 3.0, 4.0, 5.0])
    assert np.array_equal(np.isnan(x), [False, False, True, False, False, True, False])
    assert np.array_equal(x[~np.isnan(x)], [100, 101, 698, 699, 701])
    figures = _capture_figures(monkeypatch)
    sols = np.repeat([100, 101, 698, 699], 3)
    rng = np.random.default_rng(1)
    corrections = rng.normal(0.005, 0.001, (sols.size, 3))
    arrays = CorrectionArrays(np.array(["MER1"] * sols.size), sols,
                              np.zeros((sols.size, 3)) + 0.9, np.zeros((sols.size, 3)) + 0.9,
                              corrections)
    plot_trend(compute_trend(arrays, [], TrendConfig()), arrays, [], tmp_path / "trend.png")
    lines = [line for ax in figures[-1].axes for line in ax.get_lines()
             if line.get_linestyle() in ("-", "--") and len(line.get_xdata()) > 2]
    assert len(lines) == 5      # mean, p95, x, y, z
    for line in lines:
        xs = np.asarray(line.get_xdata(), dtype=float)
        between = np.flatnonzero((xs > 101) & (xs < 698))
        assert between.size == 0
        nan_at = np.flatnonzero(np.isnan(xs))
        assert nan_at.size == 1 and xs[nan_at[0] - 1] == 101 and xs[nan_at[0] + 1] == 698


def test_the_field_is_coloured_by_sol(tmp_path, monkeypatch):
    figures = _capture_figures(monkeypatch)
    anchors_m = np.array([[0.86, 0.09, 0.10], [0.99, -0.19, 0.02], [1.01, 0.08, 0.04]])
    corrections_m = np.full((3, 3), 0.01)
    arrays = CorrectionArrays(np.array(["MER1"] * 3), np.array([100, 400, 701]),
                              anchors_m + corrections_m, anchors_m, corrections_m)
    plot_field(arrays, ["MER1"], tmp_path / "field.png")
    quivers = [c for ax in figures[-1].axes for c in ax.collections if hasattr(c, "U")]
    assert len(quivers) == 2
    for quiver in quivers:
        assert np.array_equal(quiver.get_array(), [100, 400, 701])
        assert quiver.get_clim() == (100, 701)
    labels = {ax.get_ylabel() for ax in figures[-1].axes}
    assert "sol" in labels
