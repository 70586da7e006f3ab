"""Benchmark ``epec-correct`` end to end: a 20-pair synthetic sol, time per stage, and the
``--workers`` speed-up of mission reprocessing (several sols), into docs/benchmarks.md
section "pipeline".

Run: ``.venv/bin/python benchmarks/bench_pipeline.py`` (about two minutes, most of it rendering
the synthetic sols with ``epec_ground.sim.rover.SyntheticRover``).

Stages, each timed on the same sol:

- read: ``scan_downlink`` (PDS3 labels with pvl, 12-bit images) and ``pair_products``;
- detect: ``detect_ring`` in both eyes of every pair (kinematic pose with sag included);
- triangulate: unprojection of both centres, ``triangulate``, the correction vector;
- IK: ``correct`` for every target (inverse kinematics with sag, command checks);
- write: uplink files, ``summary.json`` and the history transaction;
- report: the overlay pictures and ``report.html``.

The end-to-end row is ``process_sol`` as the CLI runs it (every stage, in one call). The
speed-up rows run the same sols through ``process_sols`` with 1 and 2 worker processes; the
serial run is the baseline and both must give identical uplink files.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks._report import markdown_table, write_section  # noqa: E402


def _render(rover, folder: Path, sol: int, targets: int) -> Path:
    downlink = folder / f"sol{sol:04d}"
    rover.render_sol(downlink, sol, targets=targets, truth_path=folder / f"truth_{sol}.yaml")
    return downlink


def stage_times(downlink: Path, work: Path, repeats: int) -> dict[str, float]:
    """Seconds per stage (best of ``repeats``) on one sol."""
    from camera_models import triangulate
    from epec_ground.arm import load_arm
    from epec_ground.config import EpecConfig
    from epec_ground.downlink.pairing import pair_products
    from epec_ground.downlink.scan import scan_downlink
    from epec_ground.downlink.targets import load_targets
    from epec_ground.epec import correct, kinematic_pose, measure
    from epec_ground.fiducial import detect_ring
    from epec_ground.history import History
    from epec_ground.pipeline import finish_sol, measure_sol

    config = EpecConfig()
    arm = load_arm("MER1")
    best: dict[str, float] = {}

    def keep(name, seconds):
        best[name] = min(best.get(name, np.inf), seconds)

    for rep in range(repeats):
        t0 = time.perf_counter()
        products, _ = scan_downlink(downlink)
        pairs, _ = pair_products(products, config.pairing)
        keep("read", time.perf_counter() - t0)

        t0 = time.perf_counter()
        detections = []
        for pair in pairs:
            pose, _ = kinematic_pose(arm, pair.joints_rad, pair.gravity, config)
            detections.append([detect_ring(eye.image_dn, eye.camera_model, pose.rover_T_tool,
                                           config) for eye in (pair.left, pair.right)])
        keep("detect", time.perf_counter() - t0)

        t0 = time.perf_counter()
        for pair, (left, right) in zip(pairs, detections):
            o_l, d_l = pair.left.camera_model.unproject(left.center_px)
            o_r, d_r = pair.right.camera_model.unproject(right.center_px)
            triangulate(o_l, d_l, o_r, d_r)
        keep("triangulate", time.perf_counter() - t0)

        measurements = [measure(pair, arm, config) for pair in pairs]
        targets = load_targets(downlink / "targets.yaml").targets
        by_id = {pid: m for m in measurements for pid in m.product_ids}
        t0 = time.perf_counter()
        for target in targets:
            m = by_id.get(target.observations[0]) if target.observations else None
            if m is not None and m.correction_m is not None:
                correct(target, m.correction_m, arm, config, seed_joints=m.joints_rad,
                        gravity=m.gravity, extra_checks=m.checks)
        keep("IK", time.perf_counter() - t0)

        out = work / f"stages{rep}"
        sm = measure_sol(downlink, "MER1", config, out_dir=out, pictures=False)
        with History.open(work / f"stages{rep}.sqlite") as history:
            t0 = time.perf_counter()
            finish_sol(sm, "MER1", config, history, report=False)
            keep("write", time.perf_counter() - t0)

        from epec_ground.report.html import write_report
        from epec_ground.report.overlays import write_pair_overlay

        with History.open(work / f"report{rep}.sqlite") as history:
            result = finish_sol(sm, "MER1", config, history, report=False)
        t0 = time.perf_counter()
        for pair, m in zip(pairs, measurements):
            write_pair_overlay(out / "pictures" / f"{m.left_product_id}.png", pair.left.image_dn,
                               pair.right.image_dn, m)
        write_report(out / "report.html", result, config)
        keep("report", time.perf_counter() - t0)
    return best


def end_to_end(downlink: Path, work: Path, repeats: int) -> float:
    from epec_ground.pipeline import process_sol

    best = np.inf
    for rep in range(repeats):
        t0 = time.perf_counter()
        result = process_sol(downlink, "MER1", None, work / f"e2e{rep}.sqlite", work / f"e2e{rep}")
        best = min(best, time.perf_counter() - t0)
        assert result.exit_code in (0, 1)
    return best


def speedup(dirs: list[Path], work: Path) -> dict[int, float]:
    import resource

    from epec_ground.config import EpecConfig
    from epec_ground.history import History
    from epec_ground.pipeline import SolJob, process_sols

    def children_cpu_s():
        usage = resource.getrusage(resource.RUSAGE_CHILDREN)
        return usage.ru_utime + usage.ru_stime

    seconds, files, measured_at = {}, {}, {}
    for workers in (1, 2):
        out = work / f"workers{workers}"
        jobs = [SolJob(str(d), out_base=str(out)) for d in dirs]
        with History.open(work / f"workers{workers}.sqlite") as history:
            t0, cpu0, child0 = time.perf_counter(), time.process_time(), children_cpu_s()

            def on_measured(job, item, workers=workers, t0=t0):
                measured_at[workers] = time.perf_counter() - t0

            process_sols(jobs, "MER1", EpecConfig(), history, workers=workers,
                         on_measured=on_measured)
            seconds[workers] = time.perf_counter() - t0
            seconds[f"cpu_parent_{workers}"] = time.process_time() - cpu0
            seconds[f"cpu_workers_{workers}"] = children_cpu_s() - child0
        files[workers] = {p.relative_to(out).as_posix(): p.read_bytes()
                          for p in out.rglob("*.yaml")}
    # Stage 1 (read, detect, pictures) runs in the workers; stage 2 (history, checks, files)
    # in the parent, overlapping stage 1 since each sol is finished as soon as it arrives.
    seconds["stage1_serial"] = measured_at[1]
    seconds["stage2_serial"] = seconds[1] - measured_at[1]
    if files[1] != files[2]:
        import difflib

        name = next(k for k in sorted(set(files[1]) | set(files[2]))
                    if files[1].get(k) != files[2].get(k))
        diff = difflib.unified_diff(files[1].get(name, b"").decode().splitlines(),
                                    files[2].get(name, b"").decode().splitlines(), lineterm="")
        raise SystemExit(f"--workers 2 wrote different uplink files than the serial run: "
                         f"{name}\n" + "\n".join(list(diff)[:30]))
    return seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--sols", type=int, default=6)
    parser.add_argument("--pairs-per-sol", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--no-write", action="store_true", help="print, do not update docs")
    args = parser.parse_args(argv)

    from epec_ground.sim.rover import SyntheticRover

    work = Path(tempfile.mkdtemp(prefix="epec-bench-pipeline-"))
    try:
        rover = SyntheticRover("MER1", "combined1", seed=21)
        t0 = time.perf_counter()
        big = _render(rover, work / "big", 698, args.pairs)
        render_s = time.perf_counter() - t0
        small = [_render(rover, work / "multi", 710 + k, args.pairs_per_sol)
                 for k in range(args.sols)]
        stages = stage_times(big, work, args.repeats)
        total = end_to_end(big, work, args.repeats)
        workers = speedup(small, work)
    finally:
        shutil.rmtree(work, ignore_errors=True)

    rows = [[name, f"{seconds:.2f}", f"{1000 * seconds / args.pairs:.0f}"]
            for name, seconds in stages.items()]
    rows.append(["**end to end (`process_sol`)**", f"**{total:.2f}**",
                 f"**{1000 * total / args.pairs:.0f}**"])
    n_pairs = args.sols * args.pairs_per_sol
    speed_rows = [[f"{w} ({'serial baseline' if w == 1 else 'processes'})", f"{workers[w]:.2f}",
                   f"{workers[f'cpu_parent_{w}']:.2f}", f"{workers[f'cpu_workers_{w}']:.2f}",
                   f"{workers[1] / workers[w]:.2f}x"] for w in (1, 2)]
    stage1, stage2 = workers["stage1_serial"], workers["stage2_serial"]
    # Two cores run the whole work at best in half its time, and the last sol is finished
    # only after it is measured.
    bound = workers[1] / max((stage1 + stage2) / 2, stage1 / 2 + stage2 / args.sols)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    body = (
        f"One synthetic Opportunity sol of {args.pairs} stereo pairs (1024x1024 front hazcam "
        f"EDRs from `SyntheticRover`, combined-1 errors, {args.pairs} targets), best of "
        f"{args.repeats}. Target: under 20 s end to end on this machine. Rendering the sol "
        f"(not part of the tool) took {render_s:.0f} s.\n\n"
        + markdown_table(["stage", "seconds", "ms per pair"], rows)
        + f"\n\nMission reprocessing: {args.sols} sols of {args.pairs_per_sol} pairs "
        f"({n_pairs} pairs) through `process_sols`, measuring in worker processes (spawn) "
        "while the parent finishes each sol (history transaction, checks, files) as soon as "
        "it is measured, in sol order. The uplink files of both runs are byte-identical "
        "(checked).\n\n"
        + markdown_table(["--workers", "wall s", "parent CPU s", "worker CPU s",
                          "speed-up (wall)"], speed_rows)
        + f"\n\nIn the serial run the measuring stage took {stage1:.2f} s and the parent's "
        f"stage {stage2:.2f} s; with the parent's stage overlapping the workers, two free "
        f"cores bound the speed-up by {bound:.2f}x (all the work over two cores, and the last "
        "sol finished after it is measured). The machine is shared with other jobs (load "
        f"average {load} on {os.cpu_count()} "
        "cores while this ran): with no idle core a second process cannot run faster, so the "
        "wall-clock speed-up here is a lower bound; the CPU columns show the work itself "
        "(each spawned worker also pays about a second of imports).")
    print(body)
    if not args.no_write:
        write_section("pipeline", "Pipeline: epec-correct end to end",
                      ".venv/bin/python benchmarks/bench_pipeline.py", body)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONHASHSEED", "0")
    raise SystemExit(main())
