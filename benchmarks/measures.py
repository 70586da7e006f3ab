"""What each section of docs/benchmarks.md measures: the files and folders whose change can
move its figures (its benchmark script included). ``_report.write_section`` records them
with the commit measured; ``benchmarks/stale.py`` (``make bench-stale``) lists the sections
whose measured code changed since. Plain Python, no dependencies: it runs without .venv."""

from __future__ import annotations

#: section name (its ``<!-- BEGIN name -->`` marker) -> paths, relative to the repository.
MEASURES: dict[str, tuple[str, ...]] = {
    "arm": ("epec_ground/arm/", "epec_ground/base/", "benchmarks/bench_arm.py"),
    "camera_models": ("camera_models/", "benchmarks/bench_camera_models.py"),
    "render": ("epec_ground/sim/render.py", "epec_ground/sim/terrain.py",
               "epec_ground/sim/conditions.py", "epec_ground/base/", "camera_models/",
               "benchmarks/bench_render.py"),
    "sim-at-target": ("epec_ground/sim/", "epec_ground/arm/", "epec_ground/base/",
                      "camera_models/",
                      "benchmarks/bench_sim_at_target.py"),
    "trend": ("epec_ground/history/", "epec_ground/base/", "epec_ground/trend.py",
              "epec_ground/cli/trend.py", "benchmarks/bench_trend.py"),
    "pipeline": ("epec_ground/", "camera_models/", "benchmarks/bench_pipeline.py"),
    "pipeline-scale": ("epec_ground/", "camera_models/", "benchmarks/bench_pipeline.py"),
    "pipeline-scale-postgresql": ("epec_ground/", "camera_models/",
                                  "benchmarks/bench_pipeline.py", "benchmarks/bench_history.py"),
    "detector": ("epec_ground/fiducial/", "epec_ground/sim/", "epec_ground/config.py",
                 "epec_ground/base/",
                 "camera_models/", "benchmarks/bench_detector.py",
                 "benchmarks/detector_baselines.py", "benchmarks/detector_previous.py"),
    "calibration": ("epec_ground/", "camera_models/", "benchmarks/bench_calibration.py"),
    "calibration-honesty": ("epec_ground/", "camera_models/", "benchmarks/bench_calibration.py"),
    "uncertainty": ("epec_ground/", "camera_models/", "benchmarks/bench_uncertainty.py"),
    "history-backends": ("epec_ground/history/", "epec_ground/base/",
                         "benchmarks/bench_history.py"),
    "history_log": ("epec_ground/history/", "epec_ground/base/", "epec_ground/cli/history.py",
                    "benchmarks/bench_history_log.py"),
    "history_log-postgresql": ("epec_ground/history/", "epec_ground/base/",
                               "epec_ground/cli/history.py",
                               "benchmarks/bench_history_log.py"),
    "sigma": ("epec_ground/fiducial/", "epec_ground/sim/", "epec_ground/downlink/",
              "epec_ground/config.py", "epec_ground/base/", "camera_models/",
              "benchmarks/bench_sigma.py"),
    "mutants": ("epec_ground/", "camera_models/", "tests/", "benchmarks/mutants.py"),
}


def measured_paths(section: str) -> tuple[str, ...]:
    """The paths of ``section``; KeyError for an unknown one."""
    return MEASURES[section]
