"""``epec_ground.fiducial.warm_up`` (what ``make`` runs after installing): each module's
warm-up, beside its compiled functions, readies every function a detection calls from
Python. Run in a fresh interpreter: in the test process other tests have compiled them."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]

#: The compiled functions a detection calls from Python (the others run inside these).
ENTRY_POINTS = {
    "camera_models.cahvore": ["_project_points"],
    "epec_ground.fiducial.kernels": [
        "bilinear_flat", "score_grid", "sector_gain_grid", "grid_maxima", "noise_sigma_dn",
        "median", "sector_gain_score", "sector_contrast", "edge_score", "contrast_samples",
        "box_noise_sigma_dn", "box_count_at_least", "edge_aspect_ratio", "edge_normals",
        "gaussian_blur", "pyr_down"],
    "epec_ground.fiducial.edges": ["_fit_rounds", "fit_edges", "_covariance_terms",
                                   "_gain_spread", "_fit_summary"],
    "epec_ground.fiducial.template": ["_all_imaged", "ring_points_m", "projected_ring"],
    "epec_ground.fiducial.search": ["_refine", "_level_points", "_sample_points",
                                    "_full_search", "crop_box"],
    "epec_ground.fiducial.detect": ["_measure"],
}

_PROBE = """
import importlib, json, sys
entry = json.loads(sys.argv[1])
if sys.argv[2] == "warm":
    from epec_ground.fiducial import warm_up
    warm_up()
print(json.dumps(sorted(f"{m}.{f}" for m, fs in entry.items() for f in fs
                        if not getattr(importlib.import_module(m), f).signatures)))
"""


def _cold(warm: bool) -> list[str]:
    done = subprocess.run([sys.executable, "-c", _PROBE, json.dumps(ENTRY_POINTS),
                           "warm" if warm else "cold"], capture_output=True, text=True,
                          cwd=REPO, timeout=600)
    assert done.returncode == 0, done.stderr
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_warm_up_readies_every_entry_point_of_a_detection():
    assert _cold(warm=True) == []


def test_without_warm_up_they_are_cold():
    """The probe can fail: a fresh interpreter has compiled none of them."""
    assert len(_cold(warm=False)) == sum(len(f) for f in ENTRY_POINTS.values())
