"""Fuzzing the readers (issue 8): no input crashes them.

Hypothesis builds PDS3 labels from plausible and hostile statements, mutates bytes of a valid
product, and writes arbitrary targets files and lab sidecars. Each reader must either return
a usable object or raise ``InputError`` with a one-line message naming the file; any other
exception is a crash the batch would not survive.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from epec_ground.base.errors import InputError
from epec_ground.downlink.lab import read_lab
from epec_ground.downlink.pds3 import read_pds3, write_pds3
from epec_ground.downlink.targets import load_targets

FUZZ = settings(max_examples=60, deadline=None,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])


@pytest.fixture(scope="module")
def hazcam_model(mer_data_dir):
    return read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG").camera_model


@pytest.fixture(scope="module")
def valid_product_bytes(tmp_path_factory, hazcam_model):
    path = tmp_path_factory.mktemp("fuzz") / "GOOD_L.IMG"
    write_pds3(path, np.full((16, 16), 500, np.uint16), product_id="GOOD_L", vehicle="MER1",
               instrument_id="FRONT_HAZCAM_LEFT", sol=1, sclk_s=1.0,
               motion_counter=(1, 1, 1, 0, 0), camera_model=hazcam_model,
               joints_rad=[0, -0.5, 0.5, 0.2, 0.1], gravity=[0, 0, 1])
    return path.read_bytes()


def _assert_reader_survives(reader, path):
    try:
        result = reader(path)
    except InputError as exc:
        message = str(exc)
        assert str(path) in message
        assert "\n" not in message
        return None
    return result


_KEYS = st.sampled_from([
    "RECORD_BYTES", "LABEL_RECORDS", "^IMAGE", "LINES", "LINE_SAMPLES", "SAMPLE_TYPE",
    "SAMPLE_BITS", "SAMPLE_BIT_MASK", "BANDS", "INSTRUMENT_HOST_ID", "INSTRUMENT_ID", "FRAME_ID",
    "PRODUCT_ID", "PLANET_DAY_NUMBER", "SPACECRAFT_CLOCK_START_COUNT", "ROVER_MOTION_COUNTER",
    "MODEL_TYPE", "MODEL_COMPONENT_1", "ARTICULATION_DEVICE_ANGLE", "LINE_PREFIX_BYTES",
])
_VALUES = st.one_of(
    st.integers(-10**12, 10**12).map(str),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.sampled_from(["MSB_INTEGER", "LSB_UNSIGNED_INTEGER", "IEEE_REAL", "CAHVORE", "CAHV",
                     "LEFT", "RIGHT", "MER1", "FRONT_HAZCAM_LEFT", '"../x"', "(1,2,3)",
                     '("OTHER.IMG",2)', "2#0000111111111111#", "1 <BYTES>", "()", "NULL"]),
    st.lists(st.floats(-10, 10), min_size=0, max_size=7).map(
        lambda v: "(" + ",".join(repr(x) for x in v) + ")"),
    st.text(alphabet=st.characters(min_codepoint=32, max_codepoint=126), max_size=20),
)


@FUZZ
@given(statements=st.lists(st.tuples(_KEYS, _VALUES), min_size=0, max_size=25),
       image_bytes=st.binary(max_size=2048))
def test_generated_labels_never_crash_the_reader(tmp_path, statements, image_bytes):
    text = "PDS_VERSION_ID = PDS3\r\n"
    text += "".join(f"{key} = {value}\r\n" for key, value in statements)
    text += "END\r\n"
    path = tmp_path / "FUZZ_L.IMG"
    path.write_bytes(text.encode("ascii", "replace") + image_bytes)
    _assert_reader_survives(read_pds3, path)


@FUZZ
@given(data=st.data())
def test_mutated_products_never_crash_the_reader(tmp_path, valid_product_bytes, data):
    blob = bytearray(valid_product_bytes)
    label_end = blob.index(b"\r\nEND\r\n") + 7
    for _ in range(data.draw(st.integers(1, 8))):
        index = data.draw(st.integers(0, label_end + 64))
        blob[index] = data.draw(st.integers(0, 255))
    cut = data.draw(st.one_of(st.none(), st.integers(0, len(blob))))
    path = tmp_path / "MUT_L.IMG"
    path.write_bytes(bytes(blob if cut is None else blob[:cut]))
    product = _assert_reader_survives(read_pds3, path)
    if product is not None:
        assert product.image_dn.ndim == 2
        assert product.joints_rad is None or np.all(np.isfinite(product.joints_rad))


_YAML_SCALARS = st.one_of(st.none(), st.booleans(), st.integers(-10**6, 10**6),
                          st.floats(allow_nan=True, allow_infinity=True),
                          st.text(max_size=12))
_YAML_VALUES = st.recursive(_YAML_SCALARS,
                            lambda inner: st.one_of(st.lists(inner, max_size=6),
                                                    st.dictionaries(st.text(max_size=8), inner,
                                                                    max_size=6)),
                            max_leaves=20)


@FUZZ
@given(doc=st.dictionaries(
    st.sampled_from(["schema", "vehicle", "targets", "extra"]),
    st.one_of(_YAML_VALUES, st.lists(st.dictionaries(
        st.sampled_from(["id", "position_m", "approach", "tool", "observations"]),
        _YAML_VALUES), max_size=4))))
def test_targets_files_never_crash_the_loader(tmp_path, doc):
    path = tmp_path / "targets.yaml"
    path.write_text(yaml.safe_dump(doc))
    targets = _assert_reader_survives(load_targets, path)
    if targets is not None:
        for target in targets.targets:
            assert all(math.isfinite(v) for v in target.position_m)


@FUZZ
@given(text=st.text(max_size=300))
def test_targets_text_never_crashes_the_loader(tmp_path, text):
    path = tmp_path / "targets.yaml"
    path.write_text(text, encoding="utf-8", errors="surrogatepass")
    _assert_reader_survives(load_targets, path)


@FUZZ
@given(fields=st.dictionaries(
    st.sampled_from(["vehicle", "instrument", "camera", "eye", "sol", "sclk", "camera_model",
                     "joints_rad", "gravity", "motion_counter", "product_id"]),
    _YAML_VALUES))
def test_lab_sidecars_never_crash_the_reader(tmp_path, hazcam_model, fields):
    image = tmp_path / "LAB_L.png"
    cv2.imwrite(str(image), np.zeros((8, 8), np.uint8))
    base = dict(vehicle="MER1", instrument="FRONT_HAZCAM_LEFT", sol=1, sclk=1.0,
                camera_model=hazcam_model.to_dict(), joints_rad=[0, 0, 0, 0, 0])
    base.update(fields)
    (tmp_path / "LAB_L.png.yaml").write_text(yaml.safe_dump(base))
    _assert_reader_survives(read_lab, image)
