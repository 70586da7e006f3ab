"""Property tests (hypothesis): unprojection then projection at any range returns the pixel,
for every model and linearity type; two eyes ~10 cm apart triangulate a point back."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from camera_models import triangulate

MODEL_NAMES = [
    "mer2_navcam_left_cahv",
    "mer2_navcam_left_cahvor",
    "mer1_fhaz_left_cahvore",  # general, L = 0.37
    "mer1_fhaz_left_cahvore_t1",  # perspective, L = 1
    "mer1_fhaz_left_cahvore_t2",  # fisheye, L = 0
]
EXTRA_LINEARITY = -0.25  # the general type with L < 0 (chi = sin(L theta) / L)

pixels_in_image = st.tuples(
    st.floats(0.0, 1023.0, allow_nan=False), st.floats(0.0, 1023.0, allow_nan=False)
)
ranges_m = st.floats(0.05, 1000.0, allow_nan=False)


def _unit_optical_axis(model):
    """cmod uses O as given; the labels round it (|O| - 1 ~ 1e-7), which leaves a 1e-4 px
    mismatch between cmod's project and unproject. A unit O closes the loop exactly."""
    if model.kind == "CAHV":
        return model
    return model.replace(o=model.o / np.linalg.norm(model.o))


@pytest.fixture(scope="module")
def round_trip_models(oracle_models):
    models = {name: _unit_optical_axis(oracle_models[name]) for name in MODEL_NAMES}
    models["cahvore_negative_linearity"] = models["mer1_fhaz_left_cahvore"].replace(
        linearity=EXTRA_LINEARITY
    )
    return models


@pytest.mark.parametrize("name", [*MODEL_NAMES, "cahvore_negative_linearity"])
@settings(max_examples=60, deadline=None)
@given(pixel=pixels_in_image, range_m=ranges_m)
def test_project_of_unproject_returns_the_pixel(round_trip_models, name, pixel, range_m):
    model = round_trip_models[name]
    origin, direction = model.unproject(np.array(pixel))
    assert np.all(np.isfinite(direction))
    assert abs(np.linalg.norm(direction) - 1.0) < 1e-12
    back, range_back = model.project(origin + range_m * direction)
    np.testing.assert_allclose(back, pixel, rtol=0, atol=1e-6)
    assert range_back > 0


@settings(max_examples=30, deadline=None)
@given(pixel=pixels_in_image, range_m=st.floats(0.2, 20.0))
def test_round_trip_with_the_label_optical_axis_is_within_cmod_precision(
    oracle_models, pixel, range_m
):
    model = oracle_models["mer1_fhaz_left_cahvore"]  # |O| = 1 - 2.8e-7, as in the label
    origin, direction = model.unproject(np.array(pixel))
    back, _ = model.project(origin + range_m * direction)
    assert np.max(np.abs(back - pixel)) < 1e-3


@pytest.mark.parametrize("name", [*MODEL_NAMES, "cahvore_negative_linearity"])
@settings(max_examples=40, deadline=None)
@given(pixel=pixels_in_image, range_m=st.floats(0.3, 10.0), baseline_m=st.floats(0.05, 0.2))
def test_stereo_pair_triangulates_the_point(round_trip_models, name, pixel, range_m,
                                            baseline_m):
    left = round_trip_models[name]
    hc, _ = left.image_center_px()
    right_axis = (left.h - hc * left.a) / np.linalg.norm(left.h - hc * left.a)
    right = left.transformed(np.eye(3), baseline_m * right_axis)
    origin, direction = left.unproject(np.array(pixel))
    point = origin + range_m * direction
    pixel_left, _ = left.project(point)
    pixel_right, _ = right.project(point)
    # near corner pixels and short ranges the right eye may see the point beyond its
    # model's field (NaN, by design): such points are not a stereo observation
    assume(np.all(np.isfinite(pixel_right)))
    origin_l, dir_l = left.unproject(pixel_left)
    origin_r, dir_r = right.unproject(pixel_right)
    found, gap_m = triangulate(origin_l, dir_l, origin_r, dir_r)
    np.testing.assert_allclose(found, point, rtol=0, atol=1e-7)
    assert gap_m < 1e-9
