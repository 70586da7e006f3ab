"""Small hand-built sols for the unit and CLI tests: real rendered hazcam crops of the MB ring
written as PDS3 products, with a known "hardware" offset between where the arm model puts
the fiducial and where it really is.

The cameras are the nominal MER1 front hazcam pair (``epec_ground.sim.perturb.hazcam_pair``)
cropped to a small window around the ring (exact for CAHVORE: ``crop_camera_model``), so a
pair renders in a fraction of a second. The whole-loop tests on the synthetic rover are in
``tests/e2e/test_loop.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import yaml

from epec_ground.config import EpecConfig
from epec_ground.downlink.pds3 import read_pds3, write_pds3
from epec_ground.sim.conditions import Conditions
from epec_ground.sim.experiments import AT_TARGET_POSITION_M, facing_cameras, mer_models
from epec_ground.sim.render import crop_camera_model, render_pair

CROP_PX = 160
SUPERSAMPLES = 3


@lru_cache(maxsize=1)
def models():
    """Nominal MER1 arm and hazcam pair."""
    return mer_models("MER1")


def at_target_pose(position_m=AT_TARGET_POSITION_M):
    """Joints, approach and rigid kinematic MB pose placing the MB face at ``position_m``
    turned toward the cameras."""
    sim = models()
    position = np.asarray(position_m, dtype=float)
    approach = facing_cameras(sim, position)[0]
    joints = sim.arm.inverse(position, approach, tool="MB")
    return joints, approach


@dataclass(frozen=True)
class PairSpec:
    """One pair to render: the arm at ``joints_rad`` (encoder), the real fiducial displaced
    by ``offset_m`` from the arm model's prediction (so correction_m = -offset_m)."""

    joints_rad: tuple[float, ...]
    offset_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    conditions: str = "nominal"
    gravity: tuple[float, float, float] | None = None
    left_id: str | None = None
    right_id: str | None = None


def sclk_for(index: int, sol: int = 698) -> float:
    """The spacecraft clock of the ``index``-th pair of a sol (10 minutes apart)."""
    return 150_000_000.0 + 600.0 * index + 86400.0 * (sol - 698)


def product_id_for(sclk_s: float, index: int, eye_letter: str) -> str:
    """A MER-style EDR product id (``1F<sclk>EFF<index>P1214L0M1``)."""
    return f"1F{int(sclk_s):09d}EFF{index:02d}P1214{eye_letter}0M1"


def rewrite_product(path: Path, dest: Path | None = None, *, image=None, camera_model=None,
                    joints_rad=None, sol: int | None = None, index: int | None = None) -> Path:
    """Write the product at ``path`` again (to the folder ``dest``, default in place) with
    its pixels (``image``: float image -> image) or its camera model (``camera_model``:
    model -> model) changed, or its label moved to another ``sol``/pair ``index`` (new
    clock, product id and IDD motion counter) or to other ``joints_rad``."""
    product = read_pds3(path)
    pixels = product.image_dn
    if image is not None:
        pixels = np.clip(np.round(image(pixels.astype(float))), 0, 4095).astype(pixels.dtype)
    sclk, pid = product.sclk_s, product.product_id
    counter = product.motion_counter
    if sol is not None or index is not None:
        sol = product.sol if sol is None else sol
        index = int(counter[2]) - 40 if index is None else index
        sclk = sclk_for(index, sol)
        pid = product_id_for(sclk, index, product.eye[0])
        counter = (12, 0, 40 + index, 0, 0)
    out = (path.parent if dest is None else dest) / f"{pid}.IMG"
    write_pds3(out, pixels, product_id=pid, vehicle=product.vehicle,
               instrument_id=f"{product.camera}_{product.eye}",
               sol=product.sol if sol is None else sol, sclk_s=sclk, motion_counter=counter,
               camera_model=product.camera_model if camera_model is None
               else camera_model(product.camera_model),
               joints_rad=list(product.joints_rad if joints_rad is None else joints_rad),
               gravity=product.gravity)
    if out != path and dest is None:
        path.unlink()
    return out


def write_pair(folder: Path, spec: PairSpec, *, index: int, sol: int = 698,
               vehicle: str = "MER1", seed: int = 0, config: EpecConfig | None = None):
    """Render and write one pair; returns (left path, right path, true fiducial position)."""
    config = config or EpecConfig()
    sim = models()
    pose = sim.arm.forward(np.asarray(spec.joints_rad), tool="MB",
                           gravity=None if spec.gravity is None else np.asarray(spec.gravity))
    true_pose = np.array(pose.rover_T_tool)
    true_pose[:3, 3] += np.asarray(spec.offset_m)
    eyes = []
    for camera in (sim.cameras.left, sim.cameras.right):
        centre, _ = camera.project(true_pose[:3, 3])
        origin = np.round(np.asarray(centre) - CROP_PX / 2)
        eyes.append(crop_camera_model(camera, origin))
    rendered = render_pair(eyes[0], eyes[1], true_pose, config.fiducial,
                           Conditions.preset(spec.conditions),
                           np.random.default_rng(seed + 1000 * index),
                           image_shape=(CROP_PX, CROP_PX), supersamples=SUPERSAMPLES)
    sclk = sclk_for(index, sol)
    paths = []
    for eye, model, image, eye_letter in (("LEFT", eyes[0], rendered.left.image_dn, "L"),
                                          ("RIGHT", eyes[1], rendered.right.image_dn, "R")):
        pid = (spec.left_id if eye == "LEFT" else spec.right_id) or \
            product_id_for(sclk, index, eye_letter)
        path = folder / f"{pid}.IMG"
        write_pds3(path, image, product_id=pid, vehicle=vehicle,
                   instrument_id=f"FRONT_HAZCAM_{eye}", sol=sol, sclk_s=sclk,
                   motion_counter=(12, 0, 40 + index, 0, 0), camera_model=model,
                   joints_rad=list(spec.joints_rad), gravity=spec.gravity)
        paths.append(path)
    return paths[0], paths[1], true_pose[:3, 3]


def write_targets(folder: Path, targets, vehicle: str = "MER1") -> Path:
    """``targets.yaml`` from ``[(id, position_m, approach), ...]`` or dicts."""
    entries = []
    for t in targets:
        if isinstance(t, dict):
            entries.append(t)
        else:
            tid, position, approach = t
            entries.append({"id": tid, "position_m": [float(v) for v in position],
                            "approach": [float(v) for v in approach], "tool": "MB"})
    path = folder / "targets.yaml"
    path.write_text(yaml.safe_dump({"schema": "epec-targets/1", "vehicle": vehicle,
                                    "targets": entries}, sort_keys=False), encoding="utf-8")
    return path


def nearby_targets(count: int, spacing_m: float = 0.03):
    """``count`` target positions around the at-target point, with their joints/approach."""
    base = np.asarray(AT_TARGET_POSITION_M, dtype=float)
    out = []
    for k in range(count):
        dy = spacing_m * (k - (count - 1) / 2)
        position = base + np.array([0.0, dy, 0.01 * (k % 2)])
        joints, approach = at_target_pose(position)
        out.append((position, approach, joints))
    return out


def write_sol_of_targets(folder: Path, count: int, offset_m) -> Path:
    """A sol of ``count`` pairs in ``folder`` (made), each imaging the arm at one of
    ``count`` nearby targets (T1...), the fiducial ``offset_m`` off its kinematic position."""
    folder.mkdir(parents=True)
    targets = []
    for k, (position, approach, joints) in enumerate(nearby_targets(count)):
        write_pair(folder, PairSpec(tuple(joints), offset_m), index=k)
        targets.append((f"T{k + 1}", position, approach))
    write_targets(folder, targets)
    return folder
