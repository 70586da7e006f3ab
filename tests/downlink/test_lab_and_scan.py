"""Lab products (PNG/TIFF + YAML sidecar) and the downlink scan that names bad products."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import yaml

from epec_ground.base.errors import InputError
from epec_ground.downlink.lab import read_lab
from epec_ground.downlink.pds3 import read_pds3, write_pds3
from epec_ground.downlink.scan import scan_downlink


@pytest.fixture(scope="module")
def hazcam_model(mer_data_dir):
    return read_pds3(mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG").camera_model


def _lab(tmp_path, model, name="lab_L.png", bits=16, **fields):
    image = (np.arange(48 * 64).reshape(48, 64) % (4096 if bits == 16 else 256))
    image = image.astype(np.uint16 if bits == 16 else np.uint8)
    assert cv2.imwrite(str(tmp_path / name), image)
    sidecar = dict(vehicle="MER1", instrument="FRONT_HAZCAM_LEFT", sol=7, sclk=12.5,
                   motion_counter=[1, 2, 3], camera_model=model.to_dict(),
                   joints_rad=[0.0, -0.5, 0.5, 0.2, 0.1], gravity=[0, 0, 1])
    sidecar.update(fields)
    (tmp_path / f"{name}.yaml").write_text(yaml.safe_dump(sidecar))
    return tmp_path / name, image


@pytest.mark.parametrize("name, bits", [("a_L.png", 16), ("b_L.png", 8), ("c_L.tif", 16)])
def test_lab_product_reads(tmp_path, hazcam_model, name, bits):
    path, image = _lab(tmp_path, hazcam_model, name=name, bits=bits)
    product = read_lab(path)
    np.testing.assert_array_equal(product.image_dn, image.astype(np.uint16))
    assert (product.camera, product.eye, product.sol, product.kind) == (
        "FRONT_HAZCAM", "LEFT", 7, "lab")
    assert product.product_id == path.stem
    np.testing.assert_array_equal(product.camera_model.c, hazcam_model.c)


def test_lab_sidecar_python_tag_does_not_execute(tmp_path, hazcam_model):
    path, _ = _lab(tmp_path, hazcam_model)
    side = tmp_path / f"{path.name}.yaml"
    side.write_text("!!python/object/apply:os.system ['touch pwned']\n")
    with pytest.raises(InputError, match="not valid YAML"):
        read_lab(path)
    assert not (tmp_path / "pwned").exists()


@pytest.mark.parametrize(
    "fields, reason",
    [
        ({"joints_rad": [0.0, 1.0]}, "expected 5"),
        ({"joints_rad": [0.0, float("nan"), 0, 0, 0]}, "not finite"),
        ({"camera_model": {"model_type": "CAHV"}}, "camera_model"),
        ({"camera_model": "../../etc/passwd"}, "leaves the downlink folder"),
        ({"sol": "soon"}, "sol"),
        ({"gravity": [0, 0, 0]}, "gravity"),
    ],
)
def test_bad_sidecars_are_named(tmp_path, hazcam_model, fields, reason):
    path, _ = _lab(tmp_path, hazcam_model, **fields)
    with pytest.raises(InputError) as err:
        read_lab(path)
    assert reason in str(err.value) and "\n" not in str(err.value)


def test_missing_sidecar(tmp_path):
    cv2.imwrite(str(tmp_path / "x.png"), np.zeros((4, 4), np.uint8))
    with pytest.raises(InputError, match="no sidecar"):
        read_lab(tmp_path / "x.png")


def test_scan_goes_on_past_bad_products(tmp_path, hazcam_model):
    image = np.full((32, 32), 100, np.uint16)
    common = dict(vehicle="MER1", sol=3, motion_counter=(1, 1, 1, 0, 0),
                  camera_model=hazcam_model, joints_rad=[0, -0.5, 0.5, 0.2, 0.1])
    write_pds3(tmp_path / "A_L.IMG", image, product_id="A_L", instrument_id="FRONT_HAZCAM_LEFT",
               sclk_s=10.0, **common)
    write_pds3(tmp_path / "A_R.IMG", image, product_id="A_R",
               instrument_id="FRONT_HAZCAM_RIGHT", sclk_s=10.2, **common)
    write_pds3(tmp_path / "B_dup.IMG", image, product_id="A_R",
               instrument_id="FRONT_HAZCAM_RIGHT", sclk_s=10.2, **common)
    (tmp_path / "junk.img").write_bytes(b"\x00\x01garbage")
    (tmp_path / "empty.IMG").write_bytes(b"")
    (tmp_path / "notes.txt").write_text("ignored")
    products, problems = scan_downlink(tmp_path)
    assert sorted(p.product_id for p in products) == ["A_L", "A_R"]
    reasons = {p.path.rsplit("/", 1)[-1]: p.reason for p in problems}
    assert set(reasons) == {"B_dup.IMG", "junk.img", "empty.IMG"}
    assert "duplicate product A_R" in reasons["B_dup.IMG"]
    assert "empty" in reasons["empty.IMG"]


def test_scan_of_missing_directory(tmp_path):
    with pytest.raises(InputError, match="cannot list"):
        scan_downlink(tmp_path / "nope")


@pytest.mark.parametrize("suffix", [".png", ".tif"])
def test_a_decompression_bomb_is_refused_from_its_header(tmp_path, hazcam_model, suffix):
    from epec_ground.downlink.lab import declared_image_size

    path, image = _lab(tmp_path, hazcam_model, name=f"bomb_L{suffix}")
    data = bytearray(path.read_bytes())
    assert declared_image_size(bytes(data)) == (image.shape[1], image.shape[0])
    if suffix == ".png":
        data[16:24] = (60000).to_bytes(4, "big") + (60000).to_bytes(4, "big")
    else:
        order = "little" if data[:2] == b"II" else "big"
        ifd = int.from_bytes(data[4:8], order)
        for k in range(int.from_bytes(data[ifd:ifd + 2], order)):
            at = ifd + 2 + 12 * k
            if int.from_bytes(data[at:at + 2], order) in (256, 257):
                kind = int.from_bytes(data[at + 2:at + 4], order)
                data[at + 8:at + 8 + (2 if kind == 3 else 4)] = (60000).to_bytes(
                    2 if kind == 3 else 4, order)
    path.write_bytes(bytes(data))
    with pytest.raises(InputError, match="pixel limit"):
        read_lab(path)


def test_a_camera_model_file_that_is_a_pipe_is_refused_unread(tmp_path, hazcam_model):
    """A sidecar naming a named pipe in the downlink folder as its camera model: refused
    before camera_models opens it (the read would block forever; issue 13)."""
    import os

    os.mkfifo(tmp_path / "model.cahvore")
    path, _ = _lab(tmp_path, hazcam_model, camera_model="model.cahvore")
    with pytest.raises(InputError, match="camera model file is not a regular file"):
        read_lab(path)


def test_a_lab_product_names_its_camera_unit(tmp_path, hazcam_model):
    assert read_lab(_lab(tmp_path, hazcam_model)[0]).serial_number is None
    path, _ = _lab(tmp_path, hazcam_model, name="s_L.png", serial_number=120)
    assert read_lab(path).serial_number == "120"
