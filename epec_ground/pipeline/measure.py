"""Stage 1 of a sol: read, pair and measure the downlink (no history; paper §3, Figure 2).

:func:`measure_sol` runs in worker processes (``--workers N``) and returns a picklable
:class:`SolMeasurements`.
"""

from __future__ import annotations

import dataclasses
import os
from collections import Counter
from pathlib import Path
from typing import Any

from camera_models import CameraModelError
from epec_ground.arm import load_arm
from epec_ground.base.errors import EpecError, InputError
from epec_ground.base.fileio import name_as_text, refuse_symlinked_folders, sha256_file
from epec_ground.calibration.correction import measure_calibrated
from epec_ground.calibration.selection import calibration_file, refuse_calibration_after
from epec_ground.config import EpecConfig
from epec_ground.downlink.pairing import StereoPair, pair_products
from epec_ground.downlink.product import Problem
from epec_ground.downlink.scan import scan_downlink, with_image
from epec_ground.downlink.targets import load_targets
from epec_ground.epec import Measurement, measure
from epec_ground.pipeline.results import PairResult, SolMeasurements
from epec_ground.report.overlays import write_pair_overlay

TARGETS_FILE = "targets.yaml"
#: The folders a sol's outputs go to under its output folder (never symbolic links).
OUTPUT_SUBFOLDERS = ("uplink", "pictures")


class UnreadableSolError(InputError):
    """A downlink directory with no usable product; ``problems`` names each bad file."""

    def __init__(self, message: str, *, path=None, problems=()):
        super().__init__(message, path=path)
        self.problems = list(problems)


def default_out_dir(vehicle: str, sol: int, base: str | Path = "epec-out") -> Path:
    """``./epec-out/<vehicle>/sol<NNNN>/`` (SPEC §4)."""
    return Path(base) / vehicle / f"sol{int(sol):04d}"


def _dominant_vehicle_sol(products) -> tuple[str, int]:
    counts = Counter((p.vehicle, int(p.sol)) for p in products)
    return min(counts, key=lambda key: (-counts[key], key))


def measure_sol(downlink_dir: str | Path, arm_source: Any, config: EpecConfig, *,
                out_dir: str | Path | None = None, out_base: str | Path = "epec-out",
                targets_path: str | Path | None = None, vehicle: str | None = None,
                pictures: bool = True, monitor: bool = False,
                scanned: tuple | None = None) -> SolMeasurements:
    """Stage 1: read, pair and measure one sol's downlink (no history needed).

    Parameters
    ----------
    downlink_dir : directory of PDS3 / lab products (and usually ``targets.yaml``).
    arm_source : an ``Arm``, or what ``load_arm`` takes (``"MER1"``, a YAML path), or None
        for the flight arm of the products' vehicle.
    config : the whole configuration.
    out_dir : where the report pictures go (default ``out_base/<vehicle>/sol<NNNN>``).
    targets_path : ``--targets FILE`` (default ``downlink_dir/targets.yaml`` when present).
    vehicle : only this vehicle's products are used (``--vehicle``); the others are named.
    monitor : measure only (``--monitor``, paper §5.2): no targets are read, no command made.
    scanned : what :func:`sol_products` returned for this directory (a batch scans its
        folders first, :func:`planned_outputs`), not read again.

    Raises ``InputError`` when the directory cannot be read at all (missing, no readable
    product, no targets file without ``monitor``, unreadable targets file, targets for
    another vehicle, a folder or targets name that is not printable UTF-8 text).
    """
    downlink = Path(downlink_dir)
    targets_path = _sol_inputs(downlink, targets_path, monitor)
    products, problems, vehicle_sol = scanned if scanned is not None else sol_products(
        downlink, vehicle)
    problems = list(problems)
    targets = None if targets_path is None else load_targets(targets_path)
    if vehicle_sol is None:
        raise UnreadableSolError("no readable image product in the downlink directory"
                                 + (f" ({len(problems)} unreadable)" if problems else ""),
                                 path=downlink, problems=problems)
    sol_vehicle, sol = vehicle_sol
    targets_sha = None if targets is None else _targets_sha256(targets, targets_path,
                                                               sol_vehicle)
    arm = resolve_arm(arm_source, sol_vehicle)
    if targets is not None:
        _check_target_tools(targets, targets_path, arm)
    calibration = calibration_file(config, sol_vehicle)   # wrong vehicle: the sol fails
    if calibration is not None:       # one that has seen this sol or a later one too
        refuse_calibration_after(calibration, sol)
        calibration.check_arm(arm)      # another nominal arm: the sol fails, not its pairs
    out = Path(out_dir) if out_dir is not None else default_out_dir(sol_vehicle, sol, out_base)
    out_root = Path(out_dir) if out_dir is not None else Path(out_base)
    refuse_symlinked_folders(out, OUTPUT_SUBFOLDERS, root=out_root)
    pairs, pairing_problems = pair_products(products, config.pairing)
    problems += pairing_problems
    results = _measure_pairs(pairs, arm, config, calibration, out if pictures else None,
                             problems)
    return SolMeasurements(
        downlink_dir=str(downlink), vehicle=sol_vehicle, sol=sol, pairs=tuple(results),
        problems=tuple(sorted(problems, key=lambda q: (q.path, q.reason))), targets=targets,
        targets_path=None if targets_path is None else str(targets_path),
        targets_sha256=targets_sha, out_dir=str(out), product_count=len(products),
        out_root=str(out_root))


def _check_target_tools(targets, targets_path, arm) -> None:
    """``InputError`` naming the targets file and the target whose ``tool`` the sol's arm
    does not have (before any pair is measured: SPEC §4, one line naming file and reason)."""
    for index, target in enumerate(targets.targets):
        if target.tool.upper() not in (name.upper() for name in arm.tool_names):
            raise InputError(f"invalid targets at targets.{index}.tool: target {target.id}: "
                             f"{target.tool!r} is not a tool of arm {arm.name} (known: "
                             f"{', '.join(arm.tool_names)})", path=targets_path)


def _sol_inputs(downlink: Path, targets_path: str | Path | None, monitor: bool
                ) -> Path | None:
    """The targets file of a sol (:func:`targets_file`) after checking that the downlink
    directory is one and that both names can be recorded (printable UTF-8 text)."""
    if not downlink.is_dir():
        what = ("is a broken link" if downlink.is_symlink() and not downlink.exists()
                else "is not a directory" if downlink.exists() else "does not exist")
        raise InputError(f"downlink directory {what}", path=downlink)
    targets_path = targets_file(downlink, targets_path, monitor)
    for named, kind in ((downlink, "downlink directory"), (targets_path, "targets file")):
        if named is not None and name_as_text(Path(named).resolve().name) is None:
            raise InputError(f"{kind} name is not printable UTF-8 text (a control character "
                             "or a byte that is not UTF-8); an uplink could not record it: "
                             "rename it", path=named)
    return targets_path


def _targets_sha256(targets, targets_path: Path, sol_vehicle: str) -> str:
    """The targets file's sha256, after checking that its targets are the sol vehicle's."""
    targets_sha = sha256_file(targets_path)
    if targets.vehicle != sol_vehicle:
        raise InputError(f"targets are for {targets.vehicle} but the products are "
                         f"{sol_vehicle}'s", path=targets_path)
    return targets_sha


def _measure_pairs(pairs, arm, config: EpecConfig, calibration, pictures_out: Path | None,
                   problems: list[Problem]) -> list[PairResult]:
    """Each pair's images read and measured (through ``calibration`` when one is used),
    its picture drawn into ``pictures_out`` (None: none drawn); a pair that cannot be
    measured is a problem appended to ``problems``, naming it."""
    results: list[PairResult] = []
    for pair in pairs:
        try:
            pair = dataclasses.replace(pair, left=with_image(pair.left),
                                       right=with_image(pair.right))
            if calibration is None or not _its_cameras(calibration, pair):
                m = measure(pair, arm, config)     # its command says why not through it
            else:
                m = measure_calibrated(calibration, pair, arm, config)
        except EpecError as exc:       # the reason names the pair
            problems.append(Problem(pair.left.path, exc.reason))
            continue
        except CameraModelError as exc:
            problems.append(Problem(pair.left.path, f"pair with {Path(pair.right.path).name}: "
                                    f"{exc}"))
            continue
        picture = None
        if pictures_out is not None:
            picture = _draw_picture(pair, m, pictures_out)
        results.append(PairResult(m, pair.left.path, pair.right.path, pair.left.sha256,
                                  pair.right.sha256, pair.left.camera_model,
                                  pair.right.camera_model, picture,
                                  (pair.left.serial_number, pair.right.serial_number)))
    return results


def _its_cameras(calibration, pair: StereoPair) -> bool:
    """Whether ``pair`` was taken by the cameras ``calibration`` was fitted on: their
    nominal models, and no other camera or unit in its labels (``camera_change``)."""
    models = (pair.left.camera_model, pair.right.camera_model)
    return calibration.has_nominal_cameras(*models) and calibration.camera_change(
        pair.camera, models, (pair.left.serial_number, pair.right.serial_number)) is None


def sol_products(downlink: str | Path, vehicle: str | None = None
                 ) -> tuple[list, list[Problem], tuple[str, int] | None]:
    """The products of a downlink directory's sol (labels only: each pair's images are read
    when it is measured), the problems (unreadable files, another vehicle's under
    ``vehicle``, another sol's), and that (vehicle, sol): the one most products belong to;
    None when no product is readable."""
    products, problems = scan_downlink(downlink, images=False)
    problems = list(problems)
    if vehicle is not None:
        keep = [p for p in products if p.vehicle == vehicle]
        others = [p.vehicle for p in products if p.vehicle != vehicle]
        if not keep and others:     # --vehicle names the other rover
            raise UnreadableSolError(
                f"the products are {' and '.join(sorted(set(others)))}, not {vehicle} "
                f"(--vehicle {vehicle}): {len(others)} product"
                f"{'' if len(others) == 1 else 's'}, none of {vehicle}",
                path=downlink, problems=problems)
        problems += [Problem(p.path, f"product of {p.vehicle}, not {vehicle} (--vehicle)")
                     for p in products if p.vehicle != vehicle]
        products = keep
    if not products:
        return [], problems, None
    sol_vehicle, sol = _dominant_vehicle_sol(products)
    foreign = [p for p in products if (p.vehicle, int(p.sol)) != (sol_vehicle, sol)]
    problems += [Problem(p.path, f"product of {p.vehicle} sol {p.sol} in the directory of "
                         f"{sol_vehicle} sol {sol}; not used") for p in foreign]
    products = [p for p in products if (p.vehicle, int(p.sol)) == (sol_vehicle, sol)]
    return products, problems, (sol_vehicle, sol)


def planned_outputs(jobs) -> list[tuple | None]:
    """Before a batch of several downlink directories (``SolJob``) does any work: each
    one's :func:`sol_products` (None when it is not a readable directory: it fails on its
    own), after checking that no two of them would write one output folder (two copies of
    one sol: the second would overwrite the first) and that no folder from the output root
    down is a symbolic link. Raises ``InputError`` naming both folders, or
    ``OutputError`` naming the link: nothing is written, the history is not opened."""
    scanned: list[tuple | None] = []
    owner: dict[Path, str] = {}
    for job in jobs:
        found = None
        if Path(job.downlink_dir).is_dir():
            try:
                found = sol_products(job.downlink_dir, job.vehicle)
            except EpecError:
                found = None
        scanned.append(found)
        if found is None or found[2] is None:
            continue
        sol_vehicle, sol = found[2]
        out = (Path(job.out_dir) if job.out_dir is not None
               else default_out_dir(sol_vehicle, sol, job.out_base))
        refuse_symlinked_folders(out, OUTPUT_SUBFOLDERS, root=job.out_dir or job.out_base)
        key = Path(os.path.abspath(out))
        if key in owner:
            raise InputError(f"{owner[key]} and {job.downlink_dir} both hold {sol_vehicle} sol "
                             f"{sol} and would write one output folder {out} (the second "
                             "overwriting the first); give one of them, or run them "
                             "separately with --out")
        owner[key] = job.downlink_dir
    return scanned


def targets_file(downlink_dir: str | Path, targets_path: str | Path | None,
                 monitor: bool) -> Path | None:
    """The targets file of a sol (SPEC §4): ``targets_path`` (``--targets``), else
    ``DOWNLINK_DIR/targets.yaml``; None when ``monitor`` (measure only). Raises
    ``InputError`` naming the missing ``targets.yaml`` (a sol is never silently only
    monitored), or for ``--targets`` given with ``monitor``."""
    if monitor:
        if targets_path is not None:
            raise InputError("--targets and --monitor contradict each other (monitoring "
                             "makes no command)", path=targets_path)
        return None
    if targets_path is not None:
        return Path(targets_path)
    # lexists: a targets.yaml that is a broken link or not a file is named, not ignored.
    default = Path(downlink_dir) / TARGETS_FILE
    if not os.path.lexists(default):
        raise InputError("no targets file: give --targets FILE, or --monitor to measure the "
                         "sol only (no commands)", path=default)
    return default


def resolve_arm(arm_source: Any, vehicle: str):
    """An ``Arm``: the one given, the one ``load_arm`` reads (a name or YAML path), or the
    flight arm of ``vehicle`` (None)."""
    if arm_source is None:
        return load_arm(vehicle)
    if isinstance(arm_source, str | Path):
        return load_arm(arm_source)
    return arm_source


def _draw_picture(pair: StereoPair, m: Measurement, out: Path) -> str | None:
    name = f"pictures/{m.left_product_id}_{m.right_product_id}.png"
    write_pair_overlay(out / name, pair.left.image_dn, pair.right.image_dn, m)
    return name
