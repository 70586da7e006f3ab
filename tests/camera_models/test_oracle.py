"""Agreement with JPL's cmod (approx = 0) over every vector of the shared oracle file:
pixels to 1e-6 px, ray origins and directions to 1e-9, Jacobians to 1e-6 relative."""

from __future__ import annotations

import numpy as np
import pytest

PIXEL_TOL_PX = 1e-6
RAY_TOL = 1e-9
JACOBIAN_RTOL = 1e-6


def _assert_jacobian_close(got: np.ndarray, want: np.ndarray, what: str) -> None:
    # relative to each matrix's largest entry, so that exact zeros compare sensibly
    scale = np.max(np.abs(want), axis=(-2, -1), keepdims=True)
    err = np.abs(got - want)
    bad = err > JACOBIAN_RTOL * scale
    assert not bad.any(), f"{what}: {int(bad.sum())} entries off, max err {err.max():.3g}"


def _vectors(oracle: dict, kind: str, name: str) -> list[dict]:
    rows = [row for row in oracle[kind] if row["model"] == name]
    assert rows, f"no {kind} vectors for {name}"
    return rows


def test_oracle_covers_all_three_kinds_and_linearity_types(oracle, oracle_models):
    kinds = {m.kind for m in oracle_models.values()}
    assert kinds == {"CAHV", "CAHVOR", "CAHVORE"}
    linearities = {m.linearity for m in oracle_models.values() if m.kind == "CAHVORE"}
    assert linearities == {1.0, 0.0, 0.37}
    assert len(oracle["project"]) == 500 and len(oracle["unproject"]) == 500


#: Every camera model of the oracle file (its "models" keys).
ORACLE_MODELS = [
    "mer2_navcam_left_cahv",
    "mer2_navcam_left_cahvor",
    "mer1_fhaz_left_cahvore",
    "mer1_fhaz_left_cahvore_t1",
    "mer1_fhaz_left_cahvore_t2",
]


@pytest.mark.parametrize("name", ORACLE_MODELS)
def test_project_matches_cmod(oracle, oracle_models, name):
    model = oracle_models[name]
    rows = _vectors(oracle, "project", name)
    points = np.array([r["point"] for r in rows])
    pixels, range_m, d_pixel = model.project(points, jacobian=True)
    np.testing.assert_allclose(pixels, [r["pixel"] for r in rows], rtol=0, atol=PIXEL_TOL_PX)
    np.testing.assert_allclose(range_m, [r["range"] for r in rows], rtol=1e-12, atol=1e-12)
    _assert_jacobian_close(d_pixel, np.array([r["d_pixel_d_point"] for r in rows]), name)
    # the Jacobian-free path gives the same pixels
    pixels_only, range_only = model.project(points)
    np.testing.assert_array_equal(pixels_only, pixels)
    np.testing.assert_array_equal(range_only, range_m)


@pytest.mark.parametrize("name", ORACLE_MODELS)
def test_unproject_matches_cmod(oracle, oracle_models, name):
    model = oracle_models[name]
    rows = _vectors(oracle, "unproject", name)
    pixels = np.array([r["pixel"] for r in rows])
    origins, directions, d_origin, d_direction = model.unproject(pixels, jacobian=True)
    np.testing.assert_allclose(origins, [r["origin"] for r in rows], rtol=0, atol=RAY_TOL)
    np.testing.assert_allclose(directions, [r["direction"] for r in rows], rtol=0, atol=RAY_TOL)
    _assert_jacobian_close(d_origin, np.array([r["d_origin_d_pixel"] for r in rows]), name)
    _assert_jacobian_close(d_direction, np.array([r["d_direction_d_pixel"] for r in rows]), name)
    origins_only, directions_only = model.unproject(pixels)
    np.testing.assert_array_equal(directions_only, directions)
    np.testing.assert_array_equal(origins_only, origins)


def test_single_point_and_pixel_give_unbatched_results(oracle, oracle_models):
    for name, model in oracle_models.items():
        row = _vectors(oracle, "project", name)[0]
        pixel, range_m, d_pixel = model.project(row["point"], jacobian=True)
        assert pixel.shape == (2,) and np.shape(range_m) == () and d_pixel.shape == (2, 3)
        np.testing.assert_allclose(pixel, row["pixel"], atol=PIXEL_TOL_PX)
        urow = _vectors(oracle, "unproject", name)[0]
        origin, direction, d_o, d_d = model.unproject(urow["pixel"], jacobian=True)
        assert origin.shape == (3,) and direction.shape == (3,)
        assert d_o.shape == (3, 2) and d_d.shape == (3, 2)
        np.testing.assert_allclose(direction, urow["direction"], atol=RAY_TOL)


def test_leading_dimensions_are_kept(oracle, oracle_models):
    model = oracle_models["mer1_fhaz_left_cahvore"]
    rows = _vectors(oracle, "project", "mer1_fhaz_left_cahvore")[:12]
    points = np.array([r["point"] for r in rows]).reshape(3, 4, 3)
    pixels, range_m, d_pixel = model.project(points, jacobian=True)
    assert pixels.shape == (3, 4, 2) and range_m.shape == (3, 4) and d_pixel.shape == (3, 4, 2, 3)
    np.testing.assert_allclose(pixels.reshape(12, 2), [r["pixel"] for r in rows], atol=1e-6)
    origins, directions, d_o, d_d = model.unproject(pixels, jacobian=True)
    assert origins.shape == directions.shape == (3, 4, 3) and d_d.shape == (3, 4, 3, 2)
    assert isinstance(model.project(points[0, 0])[1], float)
