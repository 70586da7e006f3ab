"""The on-board compression a product's label states (issue 29 item 6): MER EDRs'
COMPRESSION_PARMS (INST_CMPRS_MODE, INST_CMPRS_RATE, INST_CMPRS_NAME) and the lab sidecar's
``compression``, read into ``Product.compression``."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from epec_ground.base.errors import InputError
from epec_ground.downlink.lab import read_lab
from epec_ground.downlink.pds3 import read_pds3, write_pds3

#: INST_CMPRS_RATE of the COMPRESSION_PARMS group of each stored EDR (the result; the
#: IMAGE_REQUEST_PARMS group asked for 4.0 / 3.0 with INST_CMPRS_MODE 1).
REAL_RATES = {"1F483288473EFFCMUFP1214L0M1.IMG": 4.02106,
              "1F490747543EFFCNY9P1214L0M1.IMG": 4.01996,
              "2n292280938effb100p0703l0m1.img": 3.02716,
              "2n295043924fflb1dnp1979l0m1.img": 3.03036}


@pytest.mark.parametrize("name", sorted(REAL_RATES))
def test_real_edrs_are_icer_lossy_at_their_stated_rate(mer_data_dir, name):
    compression = read_pds3(mer_data_dir / name).compression
    assert compression.lossy
    assert compression.mode == 2
    assert compression.rate_bpp == pytest.approx(REAL_RATES[name])
    assert compression.name.startswith("ICER ADAPTIVE VARIABLE-LENGTH CODING")


def _write(tmp_path, model, extra=None):
    image = np.random.default_rng(1).integers(0, 4096, size=(32, 48), dtype=np.uint16)
    return write_pds3(tmp_path / "P.IMG", image, product_id="1F000000001EFFTEST0001L0M1",
                      vehicle="MER1", instrument_id="FRONT_HAZCAM_LEFT", sol=12,
                      sclk_s=1000.25, motion_counter=(1, 2, 3, 0, 0), camera_model=model,
                      joints_rad=[0.1, -0.2, 0.3, -0.4, 0.5], extra=extra)


@pytest.fixture(scope="module")
def model(mer_data_dir):
    return read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG").camera_model


@pytest.mark.parametrize("group, lossy, rate", [
    ({"INST_CMPRS_MODE": 2, "INST_CMPRS_NAME": "ICER", "INST_CMPRS_RATE": 1.5}, True, 1.5),
    ({"INST_CMPRS_MODE": 3, "INST_CMPRS_NAME": "LOCO LOSSLESS", "INST_CMPRS_RATE": 7.1},
     False, 7.1),
    ({"INST_CMPRS_MODE": 0}, False, None),
    ({"INST_CMPRS_RATE": 2.0}, True, 2.0),
])
def test_written_compression_group_reads_back(tmp_path, model, group, lossy, rate):
    product = read_pds3(_write(tmp_path, model, {"COMPRESSION_PARMS": group}))
    assert product.compression.lossy is lossy
    assert product.compression.rate_bpp == rate


def test_top_level_keywords_count_when_there_is_no_group(tmp_path, model):
    product = read_pds3(_write(tmp_path, model, {"INST_CMPRS_MODE": 2,
                                                 "INST_CMPRS_RATE": 2.5}))
    assert product.compression.lossy and product.compression.rate_bpp == 2.5


def test_a_label_without_compression_keywords_states_none(tmp_path, model):
    assert read_pds3(_write(tmp_path, model)).compression is None


@pytest.mark.parametrize("rate", [-1.0, 0.0, 100.0, "fast"])
def test_a_rate_that_is_not_bits_per_pixel_is_named(tmp_path, model, rate):
    path = _write(tmp_path, model, {"COMPRESSION_PARMS": {"INST_CMPRS_MODE": 2,
                                                          "INST_CMPRS_RATE": rate}})
    with pytest.raises(InputError, match="INST_CMPRS_RATE") as caught:
        read_pds3(path)
    assert "P.IMG" in str(caught.value)


def _lab(tmp_path, model, compression):
    image = np.zeros((24, 32), np.uint16)
    assert cv2.imwrite(str(tmp_path / "lab_L.png"), image)
    side = dict(vehicle="MER1", instrument="FRONT_HAZCAM_LEFT", sol=7, sclk=12.5,
                camera_model=model.to_dict(), joints_rad=[0.0, -0.5, 0.5, 0.2, 0.1])
    if compression is not None:
        side["compression"] = compression
    (tmp_path / "lab_L.png.yaml").write_text(yaml.safe_dump(side))
    return read_lab(tmp_path / "lab_L.png")


@pytest.mark.parametrize("given, lossy, rate", [
    ({"name": "ICER", "rate_bpp": 2.0}, True, 2.0),
    ({"name": "LOCO"}, False, None),
    ({"rate_bpp": 8.0, "lossy": False}, False, 8.0),
    ({"lossy": True}, True, None),
])
def test_lab_sidecar_compression(tmp_path, model, given, lossy, rate):
    compression = _lab(tmp_path, model, given).compression
    assert compression.lossy is lossy and compression.rate_bpp == rate


def test_lab_sidecar_without_compression_states_none(tmp_path, model):
    assert _lab(tmp_path, model, None).compression is None


def test_lab_sidecar_bad_rate_is_named(tmp_path, model):
    with pytest.raises(InputError, match="INST_CMPRS_RATE"):
        _lab(tmp_path, model, {"name": "ICER", "rate_bpp": -2.0})
