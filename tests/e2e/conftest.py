"""One synthetic mission loop shared by the end-to-end tests (rendered once per session).

Opportunity with the combined-1 model errors of paper Table II (``SyntheticRover``):

1. sol 698: 20 targets, each imaged from the rover's stand-off pose (3 cm behind the target
   along the approach, paper §3.1); ``epec-correct`` writes the uplinks;
2. the rover executes them (true final error of a correction computed 3 cm away) and
   downlinks sol 699: a pair per target with the arm at the uplinked command;
3. sol 699: ``epec-correct`` verifies the sol-698 commands (Table IV) and, the arm now being
   at the target, computes the corrections *at the target* and uplinks them again (paper §3:
   "recalculating it as the arm approaches its final position");
4. the rover executes those: the true final error of a correction computed at the target.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import pytest
import yaml
from click.testing import CliRunner

from epec_ground.cli.correct import main
from epec_ground.sim.rover import ExecuteResult, SyntheticRover

TARGETS = 20
SEED = 11
#: The simulated hardware's stereo calibration is off by several pixels (Table II camera
#: errors), which opens the ray gap to about a centimetre: the limit a tuning would set.
#: Sol 699 re-corrects every target however small its final error, to measure the
#: correction computed at the target itself (paper Table III).
#: Its image-centre errors (5 px) make a correction measured 3 cm away honestly uncertain
#: by a few mm (epec_ground.uncertainty): inside the vehicle's 1 cm requirement, the default.
SIM_CONFIG = {"schema": "epec-config/1",
              "checks": {"max_ray_gap_m": 0.025},
              "verification": {"recorrect_threshold_m": 1e-5}}


@dataclass(frozen=True)
class MissionLoop:
    folder: Path
    rover: SyntheticRover
    config_path: Path
    history_path: Path
    out_698: Path
    out_699: Path
    summary_698: dict
    summary_699: dict
    exit_698: int
    exit_699: int
    stderr_699: str
    first: ExecuteResult       # sol-698 uplinks executed (correction 3 cm from the target)
    second: ExecuteResult      # sol-699 uplinks executed (correction at the target)


def _correct(*args) -> tuple[int, str]:
    result = CliRunner().invoke(main, [str(a) for a in args] + ["--new-history"])
    assert "Traceback" not in result.stderr, result.stderr
    return result.exit_code, result.stderr


@pytest.fixture(scope="session")
def mission_loop(tmp_path_factory) -> MissionLoop:
    folder = tmp_path_factory.mktemp("mission")
    config_path = folder / "sim-config.yaml"
    config_path.write_text(yaml.safe_dump(SIM_CONFIG), encoding="utf-8")
    history = folder / "history.sqlite"
    rover = SyntheticRover("MER1", "combined1", seed=SEED)
    rover.render_sol(folder / "downlink" / "sol0698", 698, targets=TARGETS,
                     truth_path=folder / "truth_698.yaml")

    out_698 = folder / "out" / "sol0698"
    exit_698, stderr_698 = _correct(folder / "downlink" / "sol0698", "--out", out_698,
                           "--history", history, "--config", config_path)
    assert exit_698 == 0, stderr_698
    first = rover.execute(sorted((out_698 / "uplink").glob("*.yaml")),
                          folder / "truth_698.yaml", out_dir=folder / "downlink" / "sol0699",
                          sol=699, verification_truth_path=folder / "truth_699.yaml")

    out_699 = folder / "out" / "sol0699"
    exit_699, stderr_699 = _correct(folder / "downlink" / "sol0699", "--out", out_699,
                                    "--history", history, "--config", config_path)
    second = rover.execute(sorted((out_699 / "uplink").glob("*.yaml")),
                           folder / "truth_699.yaml")
    return MissionLoop(
        folder=folder, rover=rover, config_path=config_path, history_path=history,
        out_698=out_698, out_699=out_699,
        summary_698=json.loads((out_698 / "summary.json").read_text()),
        summary_699=json.loads((out_699 / "summary.json").read_text()),
        exit_698=exit_698, exit_699=exit_699, stderr_699=stderr_699, first=first,
        second=second)


@dataclass(frozen=True)
class PostgresLoop:
    history: str
    out_698: Path
    out_699: Path
    exit_698: int
    exit_699: int
    stderr: str


@pytest.fixture(scope="session")
def mission_loop_postgresql(mission_loop) -> PostgresLoop:
    """The same two sols corrected against a PostgreSQL history (issue 25), from the
    downlinks the SQLite loop rendered (sol 699 images the SQLite loop's sol-698 commands,
    which the PostgreSQL run must reproduce byte for byte)."""
    from tests.historydb import admin_uri, drop_postgres_history, new_postgres_history

    admin_uri()                       # skipped, saying why, without a server
    history = new_postgres_history("loop")
    folder = mission_loop.folder
    out_698, out_699 = folder / "out-pg" / "sol0698", folder / "out-pg" / "sol0699"
    exit_698, stderr_698 = _correct(folder / "downlink" / "sol0698", "--out", out_698,
                                    "--history", history, "--config", mission_loop.config_path)
    exit_699, stderr_699 = _correct(folder / "downlink" / "sol0699", "--out", out_699,
                                    "--history", history, "--config", mission_loop.config_path)
    yield PostgresLoop(history, out_698, out_699, exit_698, exit_699, stderr_698 + stderr_699)
    drop_postgres_history(history)
