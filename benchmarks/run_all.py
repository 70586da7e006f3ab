"""Regenerate every section of docs/benchmarks.md, one benchmark script after another
(`make bench`). Each script measures EPEC Ground beside its baseline in the same run; run
this on a quiet machine, since the figures are wall-clock measurements. Arguments (``--write``
under ``make bench``) are passed on to every script."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
SCRIPTS = ["bench_camera_models.py", "bench_arm.py", "bench_render.py",
           "bench_sim_at_target.py", "bench_detector.py", "bench_sigma.py", "bench_pipeline.py",
           "bench_trend.py", "bench_calibration.py", "bench_uncertainty.py"]


def main() -> int:
    failed = []
    for name in SCRIPTS:
        start = time.perf_counter()
        print(f"== benchmarks/{name}", flush=True)
        code = subprocess.call([sys.executable, str(HERE / name), *sys.argv[1:]],
                               cwd=HERE.parent)
        print(f"== benchmarks/{name}: exit {code} after {time.perf_counter() - start:.0f} s",
              flush=True)
        if code:
            failed.append(name)
    if failed:
        print("failed: " + ", ".join(failed), file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    raise SystemExit(main())
