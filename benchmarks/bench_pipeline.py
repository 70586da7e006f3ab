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

from benchmarks._report import WRITE, markdown_table, write_section  # noqa: E402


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


# --- scale (issue 13): peak memory and a large history, each case in a fresh process -------

_SCALE_CHILD = """
import json, resource, sys, time
from epec_ground.config import EpecConfig
from epec_ground.history import History
from epec_ground.pipeline import process_sol
downlink, out, history = sys.argv[1:4]
# The simulated stereo calibration opens the ray gap to about a centimetre (tests/e2e).
config = EpecConfig.model_validate({"checks": {"max_ray_gap_m": 0.025}})
with History.open(history) as h:
    t0 = time.perf_counter()
    result = process_sol(downlink, config=config, history=h, out_dir=out, report=False)
    seconds = time.perf_counter() - t0
print(json.dumps({"seconds": seconds, "maxrss_kib": resource.getrusage(
    resource.RUSAGE_SELF).ru_maxrss, "uplinks": len(result.uplink_paths),
    "accepted": sum(o.accepted for o in result.observations)}))
"""


#: Linux keeps a process's peak RSS across fork and exec (the forking parent's peak, here
#: hundreds of MB of rendered images, would be the child's floor): a small launcher starts
#: the measured process, whose own ``ru_maxrss`` is then its own peak.
_LAUNCHER = ("import subprocess, sys\n"
             "p = subprocess.run(sys.argv[1:], capture_output=True, text=True)\n"
             "sys.stdout.write(p.stdout); sys.stderr.write(p.stderr); sys.exit(p.returncode)\n")


def _render_pairs(rover, folder: Path, sol: int, pairs: int, targets: int = 20) -> Path:
    """A sol of ``pairs`` stereo pairs: ``targets`` designated targets (the hazcam view
    holds about 30 at 8 cm apart), each imaged ``pairs / targets`` times from stand-off
    poses jittered by up to 2 cm (every pair its own clock, product ids and images)."""
    from epec_ground.base.errors import UnreachableError
    from epec_ground.sim.rover import STANDOFF_M

    downlink = folder / f"sol{sol:04d}"
    downlink.mkdir(parents=True)
    rng = np.random.default_rng([rover.seed, 7, sol])
    sim_targets = rover.draw_targets(min(targets, pairs), rng)
    observations = []
    for index in range(pairs):
        target = sim_targets[index % len(sim_targets)]
        nominal = target.designated_position_m - STANDOFF_M * target.approach
        for jitter_m in (0.02, 0.01, 0.005, 0.0):         # the nominal stand-off is reachable
            try:
                joints = rover.command_joints(nominal + rng.uniform(-jitter_m, jitter_m, 3),
                                              target.approach)
                break
            except UnreachableError:
                continue
        observations.append(rover._image_pair(downlink, sol, index, joints, target.id, rng))
    by_target: dict[str, list[str]] = {}
    for o in observations:
        by_target.setdefault(o.target_id, []).extend([o.left_product_id, o.right_product_id])
    import yaml

    (downlink / "targets.yaml").write_text(yaml.safe_dump({
        "schema": "epec-targets/1", "vehicle": rover.vehicle, "targets": [
            {"id": t.id, "position_m": [float(v) for v in t.designated_position_m],
             "approach": [float(v) for v in t.approach], "tool": t.tool,
             "observations": by_target[t.id]} for t in sim_targets]}, sort_keys=False))
    return downlink


def _scale_run(downlink: Path, out: Path, history: Path) -> dict:
    import json
    import subprocess

    proc = subprocess.run([sys.executable, "-c", _LAUNCHER, sys.executable, "-c", _SCALE_CHILD,
                           str(downlink), str(out), str(history)],
                          capture_output=True, text=True, check=True,
                          env={**os.environ, "PYTHONPATH": str(Path(__file__).resolve()
                                                                .parents[1])})
    return json.loads(proc.stdout.strip().splitlines()[-1])


def big_history(path: Path, records: int, sol_count: int, target_ids: int,
                seed: int = 13) -> float:
    """A history of ``records`` accepted corrections over ``sol_count`` earlier sols (and
    one uplink per target id T1..T``target_ids`` per sol, as a long mission reusing target
    ids): the seconds it took to record."""
    from epec_ground.history import History, ObservationRecord, UplinkRecord

    rng = np.random.default_rng(seed)
    per_sol = records // sol_count
    t0 = time.perf_counter()
    with History.open(path) as history:
        for k in range(sol_count):
            sol = 100 + k                 # earlier than the benchmark sols (700 + pairs)
            kin = rng.uniform((0.6, -0.5, -0.1), (1.2, 0.4, 0.5), size=(per_sol, 3))
            corr = rng.normal(0.0, 0.003, size=(per_sol, 3))
            obs = [ObservationRecord(
                vehicle="MER1", sol=sol, sclk_s=1.3e8 + sol * 1e4 + i,
                left_product_id=f"L{sol}_{i}", right_product_id=f"R{sol}_{i}", target_id=None,
                status="accepted", reasons=(), joints_rad=(0.1, -0.5, 1.5, -0.5, 0.2),
                kinematic_position_m=tuple(kin[i]), vision_position_m=tuple(kin[i] - corr[i]),
                correction_m=tuple(corr[i]), ray_gap_m=5e-4, left_px=(500.0, 500.0),
                right_px=(480.0, 500.0), score_left=0.9, score_right=0.9, contrast_left=100.0,
                contrast_right=100.0, source_dir="/bench") for i in range(per_sol)]
            uplinks = [UplinkRecord(
                vehicle="MER1", sol=sol, target_id=f"T{t + 1}", path=f"/bench/{sol}_{t}.yaml",
                digest=f"sha256:{sol:032x}{t:032x}", tool="MB",
                joints_rad=tuple(rng.uniform(-1, 1, 5)), position_m=(0.9, 0.0, 0.2),
                approach=(0.0, 0.0, 1.0), designated_position_m=(0.9, 0.0, 0.2),
                correction_m=(0.0, 0.0, 0.0), source="fresh") for t in range(target_ids)]
            history.record_sol("MER1", sol, obs, uplinks)
    return time.perf_counter() - t0


def scale(args) -> int:
    """Peak memory (``ru_maxrss``) of one sol against its number of pairs, and the same sol
    against an empty and a 1e5-record history, into the "pipeline-scale" section."""
    from epec_ground.sim.rover import SyntheticRover

    work = Path(tempfile.mkdtemp(prefix="epec-bench-scale-"))
    try:
        rover = SyntheticRover("MER1", "combined1", seed=5 if args.seed is None else args.seed)
        t0 = time.perf_counter()
        sols = {n: _render_pairs(rover, work / f"pairs{n}", 700 + n, n)
                for n in args.scale_pairs}
        render_s = time.perf_counter() - t0
        largest = max(args.scale_pairs)
        if args.postgres:
            return _scale_postgres(args, sols[largest], work, largest)
        memory = {}
        for n, downlink in sols.items():
            memory[n] = _scale_run(downlink, work / f"out{n}", work / f"empty{n}.sqlite")
        t0 = time.perf_counter()
        big_history(work / "big.sqlite", args.history_records, args.history_sols,
                    args.history_targets)
        build_s = time.perf_counter() - t0
        timing = {"empty": [], "big": []}
        for rep in range(args.repeats):        # alternated, so the load drifts into both
            for case in ("empty", "big"):
                history = work / f"{case}-{rep}.sqlite"
                if case == "big":
                    shutil.copy(work / "big.sqlite", history)
                timing[case].append(_scale_run(sols[largest], work / f"t-{case}-{rep}",
                                               history)["seconds"])
    finally:
        shutil.rmtree(work, ignore_errors=True)
    mem_rows = [[str(n), f"{m['maxrss_kib'] / 1024:.0f}", f"{m['seconds']:.1f}",
                 str(m["accepted"]), str(m["uplinks"])] for n, m in sorted(memory.items())]
    empty_s, big_s = min(timing["empty"]), min(timing["big"])
    ratio = big_s / empty_s
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    body = (
        f"Sols of 20 designated targets, each imaged several times from jittered stand-off "
        f"poses (the hazcam view holds about 30 targets 8 cm apart). "
        f"Each case runs `process_sol` (no report) in a fresh process, so `ru_maxrss` is the "
        f"peak of that sol alone (imports included). The products are read as labels first "
        f"and each pair's images only while it is measured (`scan_downlink(images=False)`, "
        f"`with_image`). Rendering took {render_s:.0f} s (not part of the tool).\n\n"
        + markdown_table(["pairs", "peak RSS MB", "seconds", "accepted", "uplinks"], mem_rows)
        + f"\n\nGoal: under 300 MB for 200 pairs (before: 4.3 MB per pair, 891 MB).\n\n"
        f"The {largest}-pair sol against an empty history and against one of "
        f"{args.history_records:,} accepted corrections over {args.history_sols} earlier sols "
        f"with uplinks for T1..T{args.history_targets} every sol (built in {build_s:.0f} s), "
        f"alternated, best of {args.repeats}: empty {empty_s:.2f} s, large {big_s:.2f} s, "
        f"ratio **{ratio:.2f}x** (goal: within 1.2x; the sol's history reads are one query "
        f"per pair for its vicinity, one for all earlier uplinks of its candidate targets, "
        f"and the hash chain of the sols relied on). Load average {load} on "
        f"{os.cpu_count()} cores.")
    print(body)
    if args.write or WRITE:   # _report takes --write off the command line (or EPEC_BENCH_WRITE)
        write_section("pipeline-scale", "Pipeline at scale: memory and a large history",
                      ".venv/bin/python benchmarks/bench_pipeline.py --scale --write", body)
    return 0


def _scale_postgres(args, downlink: Path, work: Path, pairs: int) -> int:
    """The large-history timing of :func:`scale` on a PostgreSQL server (``--postgres``: a
    URI where this may CREATE DATABASE): the large history is built once and copied for each
    run (``CREATE DATABASE ... TEMPLATE``), each run into a database of its own."""
    import psycopg
    from bench_history import drop_database, postgres_database

    big = postgres_database(args.postgres)
    made = [big]
    try:
        t0 = time.perf_counter()
        big_history(big, args.history_records, args.history_sols, args.history_targets)
        build_s = time.perf_counter() - t0
        big_name = big.partition("://")[2].partition("/")[2].partition("?")[0]
        timing = {"empty": [], "big": []}
        for rep in range(args.repeats):        # alternated, so the load drifts into both
            for case in ("empty", "big"):
                uri = postgres_database(args.postgres)
                made.append(uri)
                if case == "big":
                    name = uri.partition("://")[2].partition("/")[2].partition("?")[0]
                    with psycopg.connect(args.postgres, autocommit=True) as conn:
                        conn.execute(f'DROP DATABASE "{name}"')
                        conn.execute(f'CREATE DATABASE "{name}" TEMPLATE "{big_name}"')
                timing[case].append(_scale_run(downlink, work / f"t-{case}-{rep}",
                                               uri)["seconds"])
    finally:
        for uri in made:
            drop_database(args.postgres, uri)
    empty_s, big_s = min(timing["empty"]), min(timing["big"])
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    body = (
        f"PostgreSQL (the throw-away server of `scripts/pg-test-server`, Unix socket, same "
        f"machine): the {pairs}-pair sol of the SQLite section against an empty history and "
        f"against one of {args.history_records:,} accepted corrections over "
        f"{args.history_sols} earlier sols with uplinks for T1..T{args.history_targets} every "
        f"sol (built in {build_s:.0f} s), each run in a fresh process and database, "
        f"alternated, best of {args.repeats}: empty {empty_s:.2f} s, large {big_s:.2f} s, "
        f"ratio **{big_s / empty_s:.2f}x** (goal: within 1.2x). Load average {load} on "
        f"{os.cpu_count()} cores.")
    print(body)
    if args.write or WRITE:
        write_section("pipeline-scale-postgresql", "Pipeline at scale on PostgreSQL",
                      "scripts/pg-test-server run sh -c '.venv/bin/python "
                      "benchmarks/bench_pipeline.py --scale --scale-pairs "
                      f"{pairs} --history-records {args.history_records} --history-sols "
                      f"{args.history_sols} --postgres \"$EPEC_TEST_POSTGRES\" --write'",
                      body)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--sols", type=int, default=6)
    parser.add_argument("--pairs-per-sol", type=int, default=10)
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--seed", type=int, default=None,
                        help="the synthetic rover's seed (default 21; 5 with --scale)")
    parser.add_argument("--no-write", action="store_true", help="print, do not update docs")
    parser.add_argument("--scale", action="store_true",
                        help="only the scale section: peak memory per pair count, and a "
                             "large history (written to docs only with --write)")
    parser.add_argument("--write", action="store_true", help="--scale: update docs")
    parser.add_argument("--scale-pairs", type=int, nargs="+", default=[20, 200])
    parser.add_argument("--history-records", type=int, default=100_000)
    parser.add_argument("--history-sols", type=int, default=500)
    parser.add_argument("--history-targets", type=int, default=40)
    parser.add_argument("--postgres", default=None,
                        help="--scale: time the large history on this PostgreSQL server "
                             "instead (a URI where the benchmark may CREATE DATABASE)")
    args = parser.parse_args(argv)
    if args.scale:
        return scale(args)

    from epec_ground.sim.rover import SyntheticRover

    work = Path(tempfile.mkdtemp(prefix="epec-bench-pipeline-"))
    try:
        rover = SyntheticRover("MER1", "combined1", seed=21 if args.seed is None else args.seed)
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
