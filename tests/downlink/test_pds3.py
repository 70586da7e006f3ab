"""PDS3 reader and writer: real MER EDRs load exactly; labels that lie are named."""

from __future__ import annotations

import numpy as np
import pytest

from epec_ground.base.errors import InputError
from epec_ground.downlink.pds3 import read_pds3, write_pds3

REAL = {
    "1F483288473EFFCMUFP1214L0M1.IMG": ("MER1", "FRONT_HAZCAM", 4000, "CAHVORE"),
    "1F490747543EFFCNY9P1214L0M1.IMG": ("MER1", "FRONT_HAZCAM", 4084, "CAHVORE"),
    "2n292280938effb100p0703l0m1.img": ("MER2", "NAVCAM", None, "CAHVOR"),
    "2n295043924fflb1dnp1979l0m1.img": ("MER2", "NAVCAM", None, "CAHV"),
}


@pytest.mark.parametrize("name", sorted(REAL))
def test_real_mer_products_load(mer_data_dir, name):
    vehicle, camera, sol, kind = REAL[name]
    product = read_pds3(mer_data_dir / name)
    assert (product.vehicle, product.camera, product.eye) == (vehicle, camera, "LEFT")
    assert product.camera_model.kind == kind
    assert product.image_dn.shape == (1024, 1024)
    assert product.image_dn.dtype == np.uint16
    assert int(product.image_dn.max()) <= 4095
    assert 0 < float(product.image_dn.mean()) < 4095
    if sol is not None:
        assert product.sol == sol
    assert product.joints_rad is not None and product.joints_rad.shape == (5,)
    assert len(product.sha256) == 64


def test_real_hazcam_telemetry_values(mer_data_dir):
    product = read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG")
    assert product.product_id == "1F483288473EFFCMUFP1214L0M1"
    assert product.sclk_s == pytest.approx(483288473.496)
    assert product.motion_counter == (194, 835, 1, 0, 0)
    np.testing.assert_array_equal(product.joints_rad,
                                  [-0.11828, -0.900024, 0.500028, 1.57071, -1.57093])
    g = np.array([0.0471938, -0.155783, 0.986663])
    np.testing.assert_allclose(product.gravity, g / np.linalg.norm(g))
    np.testing.assert_array_equal(product.camera_model.c, [0.609331, -0.041064, -0.233849])
    assert product.camera_model.linearity == pytest.approx(0.37)


def _model(mer_data_dir):
    return read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG").camera_model


def _write(tmp_path, mer_data_dir, **overrides):
    rng = np.random.default_rng(1)
    image = rng.integers(0, 4096, size=(64, 96), dtype=np.uint16)
    kwargs = dict(product_id="1F000000001EFFTEST0001L0M1", vehicle="MER1",
                  instrument_id="FRONT_HAZCAM_LEFT", sol=12, sclk_s=1000.25,
                  motion_counter=(1, 2, 3, 0, 0), camera_model=_model(mer_data_dir),
                  joints_rad=[0.1, -0.2, 0.3, -0.4, 0.5], gravity=[0.0, 0.0, 1.0])
    kwargs.update(overrides)
    path = write_pds3(tmp_path / "P.IMG", image, **kwargs)
    return path, image


def test_write_read_round_trip(tmp_path, mer_data_dir):
    path, image = _write(tmp_path, mer_data_dir)
    product = read_pds3(path)
    np.testing.assert_array_equal(product.image_dn, image)
    assert product.sol == 12 and product.sclk_s == 1000.25 and product.eye == "LEFT"
    np.testing.assert_array_equal(product.joints_rad, [0.1, -0.2, 0.3, -0.4, 0.5])
    np.testing.assert_array_equal(product.gravity, [0.0, 0.0, 1.0])
    original = _model(mer_data_dir)
    for name in ("c", "a", "h", "v", "o", "r", "e"):
        np.testing.assert_array_equal(getattr(product.camera_model, name), getattr(original, name))
    assert (path.stat().st_size % (96 * 2)) == 0


# Labels that lie (sizes, pointers, sample types, camera models, joints...) are covered case by
# case by the generated corpus: tests/corpus/make_corpus.py and tests/test_corpus.py.


@pytest.mark.parametrize("name", sorted(REAL))
def test_fast_label_decoder_gives_pvls_own_result(mer_data_dir, name):
    import pvl

    from epec_ground.downlink.pds3 import parse_label

    data = (mer_data_dir / name).read_bytes()
    end = data.index(b"\r\nEND\r\n") + 7
    assert parse_label(data, name) == pvl.loads(data[:end].decode("ascii"))


def test_odl_version_label_is_named_an_unsupported_dialect(tmp_path, mer_data_dir):
    from epec_ground.base.errors import InputError

    real = (mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG").read_bytes()
    odl = tmp_path / "1F483288473EFFCMUFP1214L0M1.IMG"
    odl.write_bytes(real.replace(b"PDS_VERSION_ID", b"ODL_VERSION_ID", 1))
    with pytest.raises(InputError) as caught:
        read_pds3(odl)
    message = str(caught.value)
    assert "unsupported label dialect" in message and "ODL_VERSION_ID" in message
    assert "not a PDS3 product" not in message
    assert str(odl) in message or odl.name in message
    garbage = tmp_path / "junk.IMG"
    garbage.write_bytes(b"hello world")
    with pytest.raises(InputError, match="not a PDS3 product"):
        read_pds3(garbage)


def test_the_camera_unit_is_read_from_the_label(tmp_path, mer_data_dir):
    """INSTRUMENT_SERIAL_NUMBER names the unit a calibration is tied to (SPEC §8); the
    real EDRs carry it; PDS's "unknown" values and a missing keyword give None."""
    assert read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG").serial_number == "120"
    assert read_pds3(mer_data_dir / "2n292280938effb100p0703l0m1.img").serial_number == "112"
    assert read_pds3(_write(tmp_path, mer_data_dir)[0]).serial_number is None
    for given, read in ((121, "121"), ("SN 7 ", "SN 7"), ("UNK", None), ("N/A", None)):
        path, _ = _write(tmp_path, mer_data_dir,
                         extra={"INSTRUMENT_SERIAL_NUMBER": given})
        assert read_pds3(path).serial_number == read


def test_a_serial_number_that_is_not_one_value_is_named(tmp_path, mer_data_dir):
    path, _ = _write(tmp_path, mer_data_dir, extra={"INSTRUMENT_SERIAL_NUMBER": (1, 2)})
    with pytest.raises(InputError, match="INSTRUMENT_SERIAL_NUMBER") as info:
        read_pds3(path)
    assert str(path) in str(info.value)
