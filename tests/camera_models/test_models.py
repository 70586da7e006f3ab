"""Model objects: immutability, copies, rigid motion, CAHV internals, input checks, and the
defined results (NaN with a documented reason) for points and pixels without an answer."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from camera_models import CAHV, CAHVOR, CAHVORE, CameraModelError
from camera_models._base import CHUNK_ROWS


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q, r = np.linalg.qr(rng.normal(size=(3, 3)))
    q *= np.sign(np.diag(r))
    return q if np.linalg.det(q) > 0 else -q


def _points_in_view(model, rng, n=200, ranges=(0.5, 8.0)):
    pixels = rng.uniform(0, 1023, (n, 2))
    origins, directions = model.unproject(pixels)
    return origins + directions * rng.uniform(*ranges, (n, 1))


def test_models_are_frozen_with_read_only_float64_vectors(oracle_models):
    for model in oracle_models.values():
        with pytest.raises(dataclasses.FrozenInstanceError):
            model.c = np.zeros(3)
        for name in model.VECTOR_NAMES:
            vec = getattr(model, name)
            assert vec.dtype == np.float64 and vec.shape == (3,)
            with pytest.raises(ValueError):
                vec[0] = 1.0


def test_kind_repr_to_dict(oracle_models):
    model = oracle_models["mer1_fhaz_left_cahvore"]
    assert model.kind == "CAHVORE"
    text = repr(model)
    assert text.startswith("CAHVORE(c=[0.609331, -0.041064, -0.233849]")
    assert text.endswith("linearity=0.37)")
    d = model.to_dict()
    assert list(d) == ["model_type", "c", "a", "h", "v", "o", "r", "e", "linearity"]
    assert d["model_type"] == "CAHVORE" and d["linearity"] == 0.37
    assert list(oracle_models["mer2_navcam_left_cahv"].to_dict()) == ["model_type", "c", "a",
                                                                       "h", "v"]


def test_replace_makes_a_changed_copy(oracle_models):
    model = oracle_models["mer2_navcam_left_cahvor"]
    moved = model.replace(c=model.c + [0.01, 0, 0])
    assert moved != model and moved.c[0] == pytest.approx(model.c[0] + 0.01)
    assert np.array_equal(moved.o, model.o)
    assert model.replace() == model
    with pytest.raises(CameraModelError, match="unknown field"):
        model.replace(e=[0, 0, 0])
    cahvore = oracle_models["mer1_fhaz_left_cahvore"]
    assert cahvore.replace(linearity=1.0).model_type == (1, 1.0)
    assert cahvore.replace(linearity=0.0).model_type == (2, 0.0)


def test_image_center_and_focal_lengths():
    hs, vs, hc, vc = 1000.0, 990.0, 511.5, 500.25
    a = np.array([0.0, 0.0, 1.0])
    model = CAHV(c=[1, 2, 3], a=a, h=hs * np.array([1.0, 0, 0]) + hc * a,
                 v=vs * np.array([0, 1.0, 0]) + vc * a)
    assert model.image_center_px() == pytest.approx((hc, vc))
    assert model.focal_lengths_px() == pytest.approx((hs, vs))
    pixel, range_m = model.project([1.0, 2.0, 13.0])
    np.testing.assert_allclose(pixel, [hc, vc])
    assert range_m == pytest.approx(10.0)


@pytest.mark.parametrize(
    "name",
    ["mer2_navcam_left_cahv", "mer2_navcam_left_cahvor", "mer1_fhaz_left_cahvore",
     "mer1_fhaz_left_cahvore_t1", "mer1_fhaz_left_cahvore_t2"],
)
def test_transformed_is_the_same_camera_moved(oracle_models, name):
    rng = np.random.default_rng(7)
    model = oracle_models[name]
    rotation, translation = _rotation(rng), rng.normal(size=3)
    moved = model.transformed(rotation, translation)
    assert moved.kind == model.kind
    np.testing.assert_allclose(moved.c, rotation @ model.c + translation)
    np.testing.assert_allclose(moved.h, rotation @ model.h)
    points = _points_in_view(model, rng)
    pixels, range_m = model.project(points)
    pixels_moved, range_moved = moved.project(points @ rotation.T + translation)
    np.testing.assert_allclose(pixels_moved, pixels, atol=1e-8)
    np.testing.assert_allclose(range_moved, range_m, rtol=1e-12)
    origins, directions = model.unproject(pixels)
    origins_moved, directions_moved = moved.unproject(pixels)
    np.testing.assert_allclose(origins_moved, origins @ rotation.T + translation, atol=1e-12)
    np.testing.assert_allclose(directions_moved, directions @ rotation.T, atol=1e-12)


def test_transformed_rejects_a_non_rotation(oracle_models):
    model = oracle_models["mer2_navcam_left_cahv"]
    with pytest.raises(CameraModelError, match="rotation"):
        model.transformed(np.diag([1.0, 1.0, -1.0]), np.zeros(3))
    with pytest.raises(CameraModelError, match="rotation"):
        model.transformed(2 * np.eye(3), np.zeros(3))


@pytest.mark.parametrize(
    "name",
    ["mer2_navcam_left_cahv", "mer2_navcam_left_cahvor", "mer1_fhaz_left_cahvore",
     "mer1_fhaz_left_cahvore_t2"],
)
def test_jacobians_match_central_differences(oracle_models, name):
    rng = np.random.default_rng(11)
    model = oracle_models[name].transformed(_rotation(rng), rng.normal(size=3))
    points = _points_in_view(model, rng, n=20)
    _, _, d_pixel = model.project(points, jacobian=True)
    step = 1e-6
    for k in range(3):
        delta = np.zeros(3)
        delta[k] = step
        numeric = (model.project(points + delta)[0] - model.project(points - delta)[0]) / (
            2 * step
        )
        np.testing.assert_allclose(d_pixel[:, :, k], numeric, rtol=1e-5, atol=1e-4)
    pixels = rng.uniform(0, 1023, (20, 2))
    _, _, d_origin, d_direction = model.unproject(pixels, jacobian=True)
    step = 1e-4
    # cmod's CAHVOR direction partial neglects the renormalisation of the distorted ray
    # (documented): it is within a few percent of the matrix size, the others are exact.
    direction_rtol = 0.03 if model.kind == "CAHVOR" else 1e-5
    for k in range(2):
        delta = np.zeros(2)
        delta[k] = step
        plus, minus = model.unproject(pixels + delta), model.unproject(pixels - delta)
        np.testing.assert_allclose(
            d_origin[:, :, k], (plus[0] - minus[0]) / (2 * step), rtol=1e-4, atol=1e-10
        )
        numeric = (plus[1] - minus[1]) / (2 * step)
        scale = np.abs(numeric).max(axis=1, keepdims=True)
        assert np.all(np.abs(d_direction[:, :, k] - numeric) <= direction_rtol * scale)


def test_many_points_are_processed_in_blocks_identically(oracle_models):
    rng = np.random.default_rng(3)
    model = oracle_models["mer1_fhaz_left_cahvore"]
    points = _points_in_view(model, rng, n=CHUNK_ROWS + 17)
    pixels, range_m, d_pixel = model.project(points, jacobian=True)
    tail = model.project(points[-17:], jacobian=True)
    np.testing.assert_array_equal(pixels[-17:], tail[0])
    np.testing.assert_array_equal(d_pixel[-17:], tail[2])
    origins, directions = model.unproject(pixels)
    np.testing.assert_array_equal(directions[:5], model.unproject(pixels[:5])[1])
    empty_pixels, empty_range = model.project(np.zeros((0, 3)))
    assert empty_pixels.shape == (0, 2) and empty_range.shape == (0,)


@pytest.mark.parametrize(
    "name",
    ["mer2_navcam_left_cahv", "mer2_navcam_left_cahvor", "mer1_fhaz_left_cahvore",
     "mer1_fhaz_left_cahvore_t1", "mer1_fhaz_left_cahvore_t2"],
)
def test_points_behind_the_camera_project_to_nan(oracle_models, name):
    model = oracle_models[name]
    in_front = model.c + 2.0 * model.a
    behind = model.c - 2.0 * model.a
    pixels, range_m, d_pixel = model.project(np.array([in_front, behind]), jacobian=True)
    assert np.all(np.isfinite(pixels[0])) and np.all(np.isfinite(d_pixel[0]))
    assert np.all(np.isnan(pixels[1])) and np.all(np.isnan(d_pixel[1]))
    assert range_m[0] > 0
    # a point at the camera centre has no direction at all
    pixel, _ = model.project(model.c)
    assert np.all(np.isnan(pixel))


def test_cahvore_field_angle_beyond_the_model_is_nan(oracle_models):
    perspective = oracle_models["mer1_fhaz_left_cahvore_t1"]
    side = np.cross(perspective.o, [0.0, 1.0, 0.0])
    side /= np.linalg.norm(side)
    at_95_deg = perspective.c + np.cos(np.radians(95)) * perspective.o + np.sin(
        np.radians(95)
    ) * side
    pixel, _ = perspective.project(at_95_deg)
    assert np.all(np.isnan(pixel))  # theta * L >= pi/2: cmod's "theta out of bounds"
    at_60_deg = perspective.c + 0.5 * perspective.o + np.sqrt(0.75) * side
    assert np.all(np.isfinite(perspective.project(at_60_deg)[0]))


def test_unprojection_without_a_ray_is_nan():
    a = np.array([0.0, 0.0, 1.0])
    h = 500 * np.array([1.0, 0, 0]) + 512 * a
    v = 500 * np.array([0, 1.0, 0]) + 512 * a
    # strong negative distortion: no undistorted ray far outside the image
    cahvor = CAHVOR(c=[0, 0, 0], a=a, h=h, v=v, o=a, r=[0.0, -0.4, 0.0])
    _, directions, _, d_direction = cahvor.unproject([[512, 512], [1e5, 512]], jacobian=True)
    assert np.all(np.isfinite(directions[0])) and np.all(np.isnan(directions[1]))
    assert np.all(np.isnan(d_direction[1]))
    # linearity < 0: |L chi| > 1 has no field angle
    cahvore = CAHVORE(c=[0, 0, 0], a=a, h=h, v=v, o=a, r=[0, 0, 0], e=[0, 0, 0],
                      linearity=-0.5)
    origins, directions = cahvore.unproject([[600, 512], [512 + 500 * 3.0, 512]])
    assert np.all(np.isfinite(directions[0]))
    assert np.all(np.isnan(directions[1])) and np.all(np.isnan(origins[1]))


def test_optical_axis_pixel_takes_the_small_angle_branch():
    a = np.array([0.0, 0.0, 1.0])
    model = CAHVORE(c=[0.1, 0.2, 0.3], a=a, h=[500, 0, 512], v=[0, 500, 512], o=a,
                    r=[0.0, 0.01, 0.0], e=[0.001, 0.0, 0.0], linearity=0.5)
    origin, direction, d_origin, d_direction = model.unproject([512.0, 512.0], jacobian=True)
    np.testing.assert_allclose(origin, model.c)
    np.testing.assert_allclose(direction, a)
    assert np.all(d_origin == 0) and np.all(np.isfinite(d_direction))
    pixel, range_m, d_pixel = model.project(model.c + [0, 0, 2.0], jacobian=True)
    np.testing.assert_allclose(pixel, [512.0, 512.0])
    np.testing.assert_allclose(d_pixel[:, :2], [[250.0, 0.0], [0.0, 250.0]])


def test_bad_inputs_raise_naming_the_input(oracle_models):
    model = oracle_models["mer2_navcam_left_cahv"]
    with pytest.raises(CameraModelError, match=r"points: expected shape \(3,\) or \(N, 3\)"):
        model.project(np.zeros((4, 2)))
    with pytest.raises(CameraModelError, match="pixels"):
        model.unproject(np.zeros(3))
    with pytest.raises(CameraModelError, match="vector H: expected 3 values"):
        CAHV(c=[0, 0, 0], a=[0, 0, 1], h=[1, 0], v=[0, 1, 0])
    with pytest.raises(CameraModelError, match="vector C: non-finite"):
        CAHV(c=[np.nan, 0, 0], a=[0, 0, 1], h=[1, 0, 0], v=[0, 1, 0])
    with pytest.raises(CameraModelError, match="coplanar"):
        CAHV(c=[0, 0, 0], a=[0, 0, 1], h=[1, 0, 0], v=[2, 0, 0])
    with pytest.raises(CameraModelError, match="linearity"):
        CAHVORE(c=[0, 0, 0], a=[0, 0, 1], h=[1, 0, 0], v=[0, 1, 0], o=[0, 0, 1],
                r=[0, 0, 0], e=[0, 0, 0], linearity=float("inf"))
    with pytest.raises(CameraModelError, match="MTYPE"):
        CAHVORE.from_model_type(4, 0.0, c=[0, 0, 0], a=[0, 0, 1], h=[1, 0, 0], v=[0, 1, 0],
                                o=[0, 0, 1], r=[0, 0, 0], e=[0, 0, 0])
    # non-finite points are not an error: they give NaN, like points without an image
    pixel, _ = model.project([np.nan, 0.0, 1.0])
    assert np.all(np.isnan(pixel))


def test_models_compare_and_hash_by_value(oracle_models):
    model = oracle_models["mer1_fhaz_left_cahvore"]
    twin = CAHVORE(**{k: v for k, v in model.to_dict().items() if k != "model_type"})
    assert twin == model and hash(twin) == hash(model)
    assert len({model, twin}) == 1
    assert model != oracle_models["mer1_fhaz_left_cahvore_t1"]
