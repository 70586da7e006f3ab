"""``epec-trend``: outputs, filters, JSON, exit codes."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
from click.testing import CliRunner

from epec_ground.cli.trend import main
from epec_ground.history import History, ObservationRecord, VerificationRecord


def record(vehicle, sol, index, kinematic_m, correction_m, status="accepted"):
    kinematic_m = tuple(float(c) for c in kinematic_m)
    correction_m = tuple(float(c) for c in correction_m)
    return ObservationRecord(
        vehicle=vehicle, sol=sol, sclk_s=None, left_product_id=f"{vehicle}{sol}_{index}L",
        right_product_id=f"{vehicle}{sol}_{index}R", target_id=None, status=status,
        reasons=(), joints_rad=(0.0,) * 5, kinematic_position_m=kinematic_m,
        vision_position_m=tuple(np.subtract(kinematic_m, correction_m)),
        correction_m=correction_m, ray_gap_m=None, left_px=None, right_px=None,
        score_left=None, score_right=None, contrast_left=None, contrast_right=None,
        source_dir="/d")


@pytest.fixture(scope="module")
def history_path(tmp_path_factory):
    """Two vehicles, 40 sols; MER2's corrections step by +5 mm in z from sol 25."""
    path = tmp_path_factory.mktemp("trend") / "history.sqlite"
    rng = np.random.default_rng(11)
    with History.open(path) as history:
        for sol in range(40):
            for vehicle in ("MER1", "MER2"):
                kin = np.array([0.85, 0.05, 0.2]) + rng.normal(0.0, 0.02, (4, 3))
                corr = np.array([0.005, -0.002, 0.003]) + rng.normal(0.0, 0.0005, (4, 3))
                if vehicle == "MER2" and sol >= 25:
                    corr[:, 2] += 0.005
                observations = [record(vehicle, sol, i, kin[i], corr[i]) for i in range(4)]
                observations.append(record(vehicle, sol, 9, kin[0], corr[0], "rejected"))
                verifications = [VerificationRecord(vehicle, sol, "T1", None, (0.9, 0, 0.2),
                                                    (0.9, 0, 0.2), (0.001, 0.0, 0.0), 0.001)
                                 ] if sol % 10 == 0 else []
                history.record_sol(vehicle, sol, observations, verifications=verifications)
    return path


def run(*args):
    result = CliRunner().invoke(main, [str(a) for a in args])
    assert "Traceback" not in result.output
    return result


def test_outputs_and_table(history_path, tmp_path):
    out = tmp_path / "out"
    result = run("--history", history_path, "--out", out)
    assert result.exit_code == 0, result.output
    for name in ("trend.png", "field.png", "trend.csv"):
        assert (out / name).stat().st_size > 0
    assert "MER1" in result.output and "MER2" in result.output
    assert "Drift flags" in result.output and "+z" in result.output
    rows = list(csv.DictReader((out / "trend.csv").open()))
    assert len(rows) == 80 and rows[0]["vehicle"] == "MER1" and rows[0]["records"] == "4"
    assert rows[0]["verifications"] == "1" and float(rows[0]["mean_final_error_m"]) == 0.001


def test_json_figures_and_drift(history_path, tmp_path):
    result = run("--history", history_path, "--out", tmp_path, "--json")
    assert result.exit_code == 0
    out = json.loads(result.output)
    by_vehicle = {v["vehicle"]: v for v in out["vehicles"]}
    assert by_vehicle["MER1"]["records"] == 160 and by_vehicle["MER1"]["sols"] == 40
    assert by_vehicle["MER1"]["verifications"] == 4
    assert by_vehicle["MER1"]["drift_flags"] == 0
    flags = [d for d in out["drift"] if d["vehicle"] == "MER2"]
    assert flags and all(d["component"] == "z" and d["direction"] == "+" for d in flags)
    assert 25 <= min(d["change_sol"] for d in flags) <= 30
    assert flags[0]["shift_m"] == pytest.approx(0.005, abs=0.001)
    # units in keys: the CUSUM and its decision interval are in noise sigmas
    assert flags[0]["statistic_sigmas"] > flags[0]["threshold_sigmas"] > 0
    assert out["config"]["method"] == "cusum"


def test_filters(history_path, tmp_path):
    out = json.loads(run("--history", history_path, "--out", tmp_path, "--json",
                         "--vehicle", "MER2", "--from-sol", 5, "--to-sol", 14).output)
    assert [v["vehicle"] for v in out["vehicles"]] == ["MER2"]
    assert {s["sol"] for s in out["sols"]} == set(range(5, 15))
    assert out["records"] == 40 and out["drift"] == []



def test_a_vehicle_the_history_does_not_record_is_named(history_path, tmp_path):
    """``--vehicle MER3`` (a typo) was an empty table, exit 0, and nothing else."""
    result = run("--history", history_path, "--out", tmp_path, "--json", "--vehicle", "mer3")
    assert result.exit_code == 0 and json.loads(result.stdout)["records"] == 0
    assert "records no sol of MER3 (it records MER1, MER2)" in result.stderr
    assert "note" not in run("--history", history_path, "--out", tmp_path,
                             "--vehicle", "MER2").stderr


def test_bad_usage_and_unreadable_history(history_path, tmp_path):
    assert run("--history", history_path, "--from-sol", 9, "--to-sol", 3).exit_code == 2
    missing = run("--history", tmp_path / "none.sqlite", "--out", tmp_path)
    assert missing.exit_code == 2 and "no such history" in missing.output
    assert not (tmp_path / "none.sqlite").exists()
    corrupt = tmp_path / "corrupt.sqlite"
    corrupt.write_bytes(b"\x00garbage" * 300)
    result = run("--history", corrupt, "--out", tmp_path)
    assert result.exit_code == 2 and result.output.count("\n") == 1


def test_the_terminal_table_is_readable_at_80_columns(history_path, tmp_path):
    """At 80 columns each row was folded over several lines."""
    import io

    from rich.console import Console

    from epec_ground.cli.trend import render
    from epec_ground.config import TrendConfig
    from epec_ground.trend import compute_trend

    with History.open(history_path) as history:
        arrays = history.correction_arrays()
        verifications = history.verifications()
    result = compute_trend(arrays, verifications, TrendConfig())
    assert result.drift
    buffer = io.StringIO()
    render(Console(file=buffer, width=80, no_color=True), result,
           {"trend_png": tmp_path / "trend.png"}, "")
    lines = buffer.getvalue().splitlines()
    assert max(len(line) for line in lines) <= 80
    for vehicle in result.vehicles:     # one line per vehicle, all of its figures on it
        (row,) = [line for line in lines if line.lstrip().startswith(vehicle.vehicle)
                  and f"({vehicle.sols})" in line]
        assert f"{vehicle.first_sol}–{vehicle.last_sol}" in row
    for flag in result.drift:           # one line per drift flag, the CUSUM on it
        assert any(f"{flag.statistic:.1f} / {flag.threshold:g}" in line
                   and line.lstrip().startswith(flag.vehicle) for line in lines)
