"""``epec-tune``: detection thresholds from a labelled set (paper §3.2, Table I).

Either a hand-tagged file of detections (CSV or YAML: a ``correct`` column plus any of
``score``, ``contrast``, ``aspect_error`` or ``aspect_ratio`` + ``predicted_aspect_ratio``,
``peak_curvature``, ``ray_gap_m``), or ``--synthetic N``: N rendered scenes per imaging
condition and per kind of negative, detected with the thresholds off and labelled against
the renderer's truth (correct = centre within 1 px); with ``--right-camera-model`` the
scenes are stereo pairs and the ray gap of the two detections joins the search. An
exhaustive search then finds the thresholds that keep the most correct detections with
false positives under ``--max-false-positive-rate``, and writes them into a configuration
YAML.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import TYPE_CHECKING

import click
import numpy as np

from epec_ground.base.errors import InputError
from epec_ground.cli._common import command, exit_status_help, run_guarded
from epec_ground.config import load_config, save_config

if TYPE_CHECKING:   # the detector loads numba: --help answers without it
    from epec_ground.fiducial.tune import LabelledSet

EXIT_STATUSES = exit_status_help(
    "0  thresholds written",
    "1  written, but no correct detection passes them",
    "2  bad usage or input that cannot be read")


@command("epec-tune", EXIT_STATUSES)
@click.argument("labels", required=False, type=click.Path(dir_okay=False, path_type=Path))
@click.option("--synthetic", "per_kind", type=click.IntRange(min=1), default=None,
              help="Render N scenes per condition and per negative kind instead of LABELS.")
@click.option("--camera-model", type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Camera of the synthetic scenes (PDS3 product, JPL model file, YAML/JSON).")
@click.option("--right-camera-model",
              type=click.Path(exists=True, dir_okay=False, path_type=Path),
              help="Right eye: synthetic stereo pairs, adding the ray gap to the search.")
@click.option("--seed", type=click.IntRange(min=0), default=0, show_default=True,
              help="Seed of --synthetic.")
@click.option("--config", "config_path", type=click.Path(dir_okay=False, path_type=Path),
              help="Base configuration (defaults when omitted).")
@click.option("--out", "out_path", type=click.Path(dir_okay=False, path_type=Path),
              required=True, help="Configuration YAML to write with the tuned thresholds.")
@click.option("--max-false-positive-rate", type=click.FloatRange(0, 1), default=0.01,
              show_default=True)
@click.option("--save-labels", type=click.Path(dir_okay=False, path_type=Path),
              help="Also write the synthetic labelled set as CSV.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def main(labels, per_kind, camera_model, right_camera_model, seed, config_path, out_path,
         max_false_positive_rate, save_labels, as_json):
    """Tune the ring-detection thresholds on LABELS (CSV/YAML) or on --synthetic scenes."""
    run_guarded("epec-tune", lambda: _run(labels, per_kind, camera_model, right_camera_model,
                                          seed, config_path, out_path, max_false_positive_rate,
                                          save_labels, as_json),
                json_error=(lambda message: {"error": message}) if as_json else None)


def _run(labels, per_kind, camera_model, right_camera_model, seed, config_path, out_path,
         max_false_positive_rate, save_labels, as_json) -> int:
    from epec_ground.fiducial.tune import (
        apply_thresholds,
        labelled_from_rows,
        load_labelled,
        tune_thresholds,
    )

    config = load_config(config_path)
    if (labels is None) == (per_kind is None):
        raise click.UsageError("give either LABELS or --synthetic N")
    if per_kind is not None:
        if camera_model is None:
            raise click.UsageError("--synthetic needs --camera-model")
        from camera_models import CameraModelError, load_model

        models = []
        for path in [camera_model] + ([right_camera_model] if right_camera_model else []):
            try:
                models.append(load_model(path))
            except CameraModelError as exc:
                raise InputError(str(exc), path=path) from exc
        from epec_ground.sim.scenes import synthetic_rows

        rows = synthetic_rows(models[0], per_kind, config, np.random.default_rng(seed),
                              progress=lambda k: click.echo(f"rendered {k}", err=True),
                              right_camera=models[1] if len(models) > 1 else None)
        if save_labels is not None:
            _write_csv(rows, save_labels)
        labelled = labelled_from_rows(rows, "synthetic set")
    else:
        labelled = load_labelled(labels)
    result = tune_thresholds(labelled, max_false_positive_rate)
    save_config(apply_thresholds(config, result.thresholds), out_path)
    _print(result, labelled, out_path, as_json)
    return 0 if result.true_positives > 0 else 1


def _write_csv(rows: list[dict], path: Path) -> None:
    from epec_ground.base.fileio import atomic_write_text

    header = ["kind", "correct", "score", "contrast", "aspect_error", "peak_curvature"]
    if rows and "ray_gap_m" in rows[0]:
        header.append("ray_gap_m")
    lines = [",".join(header)] + [",".join(str(r[h]) for h in header) for r in rows]
    atomic_write_text(path, "\n".join(lines) + "\n")


def _print(result, labelled: LabelledSet, out_path: Path, as_json: bool) -> None:
    summary = {
        "thresholds": result.thresholds, "true_positives": result.true_positives,
        "false_positives": result.false_positives, "positives": result.positives,
        "negatives": result.negatives, "detection_rate": result.detection_rate,
        "false_positive_rate": result.false_positive_rate, "config": str(out_path),
    }
    if as_json:
        click.echo(json.dumps(summary, indent=2))
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"Thresholds ({labelled.positives} correct, "
                        f"{labelled.negatives} incorrect detections)")
    table.add_column("metric")
    table.add_column("threshold", justify="right")
    for name, value in result.thresholds.items():
        table.add_row(name, "off" if value is None else f"{value:.4g}")
    console = Console()
    console.print(table)
    console.print(f"kept {result.true_positives}/{result.positives} correct "
                  f"({100 * result.detection_rate:.1f} %), let through "
                  f"{result.false_positives}/{result.negatives} incorrect "
                  f"({100 * result.false_positive_rate:.2f} %); wrote {out_path}")
