"""Reading and writing camera models: the real MER labels, JPL text files, YAML/JSON,
mappings, PDS groups, and the errors that name the file and the reason."""

from __future__ import annotations

import re

import numpy as np
import pytest

from camera_models import (
    CAHV,
    CAHVORE,
    CameraModelError,
    load_model,
    model_from_pds_group,
    model_to_pds_group,
    save_model,
)
from camera_models.io import read_pds_label_text

MER_PRODUCTS = {
    "1F483288473EFFCMUFP1214L0M1.IMG": "CAHVORE",
    "1F490747543EFFCNY9P1214L0M1.IMG": "CAHVORE",
    "2n292280938effb100p0703l0m1.img": "CAHVOR",
    "2n295043924fflb1dnp1979l0m1.img": "CAHV",
}


def _label_components(path) -> dict[int, list[float]]:
    """MODEL_COMPONENT_n values straight from the label text (independent of pvl)."""
    text = path.read_bytes()[: 13 * 2048].decode("latin-1")
    group = text[text.index("GROUP                             = GEOMETRIC_CAMERA_MODEL"):]
    group = group[: group.index("END_GROUP")]
    out = {}
    for n, value in re.findall(r"MODEL_COMPONENT_(\d)\s*=\s*(\([^)]*\)|\S+)", group):
        out[int(n)] = [float(x) for x in value.strip("()").split(",")]
    return out


@pytest.mark.parametrize("name", sorted(MER_PRODUCTS))
def test_mer_product_models_equal_label_values_exactly(mer_data_dir, name):
    path = mer_data_dir / name
    model = load_model(path)
    assert model.kind == MER_PRODUCTS[name]
    components = _label_components(path)
    for index, vec_name in enumerate(model.VECTOR_NAMES, start=1):
        assert getattr(model, vec_name).tolist() == components[index], vec_name
    if model.kind == "CAHVORE":
        assert components[8] == [3.0] and components[9] == [0.37]
        assert model.linearity == 0.37
        assert model.model_type == (3, 0.37)


def test_attached_label_reads_only_the_label(mer_data_dir, tmp_path):
    source = mer_data_dir / "2n292280938effb100p0703l0m1.img"
    text = read_pds_label_text(source)
    assert text.rstrip().endswith("END")
    assert len(text) <= 13 * 2048
    # an image part that would break any parser if it were read
    poisoned = tmp_path / "poisoned.img"
    raw = source.read_bytes()
    poison = b"\xff\x00GROUP = GEOMETRIC_CAMERA_MODEL\nMODEL_TYPE = NONSENSE\n" * 1000
    poisoned.write_bytes(raw[: 13 * 2048] + poison)
    assert load_model(poisoned) == load_model(source)


def test_detached_label(mer_data_dir, tmp_path):
    source = mer_data_dir / "1F483288473EFFCMUFP1214L0M1.IMG"
    label = tmp_path / "product.LBL"
    label.write_text(read_pds_label_text(source), encoding="latin-1")
    assert load_model(label) == load_model(source)


def test_pds_group_round_trip_and_types(oracle_models):
    for model in oracle_models.values():
        group = model_to_pds_group(model)
        assert group["MODEL_TYPE"] == model.kind
        assert group["REFERENCE_COORD_SYSTEM_NAME"] == "ROVER_FRAME"
        assert group["MODEL_COMPONENT_1"] == tuple(model.c.tolist())
        assert all(isinstance(x, float) for x in group["MODEL_COMPONENT_3"])
        assert model_from_pds_group(group) == model
    expected_types = {
        "mer1_fhaz_left_cahvore": (3.0, 0.37),
        "mer1_fhaz_left_cahvore_t1": (1.0, 1.0),
        "mer1_fhaz_left_cahvore_t2": (2.0, 0.0),
    }
    for name, (mtype, mparm) in expected_types.items():
        group = model_to_pds_group(oracle_models[name])
        assert group["MODEL_COMPONENT_ID"] == ("C", "A", "H", "V", "O", "R", "E", "T", "P")
        assert (group["MODEL_COMPONENT_8"], group["MODEL_COMPONENT_9"]) == (mtype, mparm)


def test_pds_group_components_follow_model_component_id(oracle_models):
    model = oracle_models["mer2_navcam_left_cahv"]
    group = {
        "MODEL_TYPE": "CAHV",
        "MODEL_COMPONENT_ID": ["A", "C", "V", "H"],
        "MODEL_COMPONENT_1": list(model.a),
        "MODEL_COMPONENT_2": list(model.c),
        "MODEL_COMPONENT_3": list(model.v),
        "MODEL_COMPONENT_4": list(model.h),
    }
    assert model_from_pds_group(group) == model


JPL_CAHVORE_TEXT = """\
Model = CAHVORE3,0.37 = general

Dimensions = 1024 1024

C = 0.609331 -0.041064 -0.233849
A = 0.703447 -0.005161 0.710729
H = 351.362 452.204 353.494
V = 35.8065 -1.75143 682.705
O = 0.704402 -0.006062 0.709775
R = 3e-06 -0.012015 -0.007525
E = 0.001442 0.001522 0.000483

T = 3
P = 0.37

S =
{covariance}

Hs    = 496.123
Hc    = 503.872
Vs    = 482.541
Vc    = 507.329
Theta = -1.571

S internal =
{internal}
"""


def _covariance(n: int) -> str:
    return "\n".join(" ".join(["0.000000e+00"] * n) for _ in range(n))


def test_jpl_text_files_with_extra_lines(tmp_path, oracle_models):
    cahvore = tmp_path / "fhaz.cahvore"
    cahvore.write_text(
        JPL_CAHVORE_TEXT.format(covariance=_covariance(21), internal=_covariance(5))
    )
    assert load_model(cahvore) == oracle_models["mer1_fhaz_left_cahvore"]
    # the Model line alone also gives the type
    no_tp = tmp_path / "fhaz_no_tp.cahvore"
    no_tp.write_text(re.sub(r"(?m)^[TP] = .*$", "", cahvore.read_text()))
    assert load_model(no_tp) == oracle_models["mer1_fhaz_left_cahvore"]
    fisheye = tmp_path / "fisheye.cahvore"
    fisheye.write_text(
        cahvore.read_text().replace("T = 3", "T = 2").replace("CAHVORE3,0.37", "CAHVORE2")
    )
    assert load_model(fisheye).linearity == 0.0

    navcam = oracle_models["mer2_navcam_left_cahvor"]
    lines = [f"{n.upper()} = " + " ".join(str(x) for x in getattr(navcam, n))
             for n in navcam.VECTOR_NAMES]
    cahvor = tmp_path / "navcam.cahvor"
    cahvor.write_text(
        "Dimensions = 1024 1024\n" + "\n".join(lines) + "\n\nS =\n" + _covariance(18)
        + "\n\nHs    = 1.0\nHc    = 2.0\nVs    = 3.0\nVc    = 4.0\nTheta = -1.5\n"
    )
    assert load_model(cahvor) == navcam


@pytest.mark.parametrize("suffix", [".yaml", ".yml", ".json", "text"])
def test_save_and_load_round_trip_exactly(tmp_path, oracle_models, suffix):
    for name, model in oracle_models.items():
        ext = "." + model.kind.lower() if suffix == "text" else suffix
        path = save_model(model, tmp_path / f"{name}{ext}")
        loaded = load_model(path)
        assert loaded == model
        assert type(loaded) is type(model)


def test_mappings(oracle, oracle_models):
    for name, model in oracle_models.items():
        assert load_model(model.to_dict()) == model
        # the oracle's own form: kind + mtype/mparm (+ unused vectors for CAHV)
        assert load_model(oracle["models"][name]) == model
    assert load_model(oracle_models["mer2_navcam_left_cahv"]) is oracle_models[
        "mer2_navcam_left_cahv"
    ]
    upper = {k.upper(): v for k, v in oracle_models["mer1_fhaz_left_cahvore"].to_dict().items()}
    assert load_model(upper) == oracle_models["mer1_fhaz_left_cahvore"]


def test_yaml_wrapped_in_camera_model_key(tmp_path, oracle_models):
    import yaml

    model = oracle_models["mer2_navcam_left_cahvor"]
    path = tmp_path / "sidecar.yaml"
    path.write_text(yaml.safe_dump({"camera_model": model.to_dict(), "sol": 3}))
    assert load_model(path) == model


def _raises_naming(match: str, source) -> str:
    with pytest.raises(CameraModelError, match=match) as info:
        load_model(source)
    message = str(info.value)
    assert "\n" not in message
    return message


def test_errors_name_the_file_and_the_reason(tmp_path, mer_data_dir):
    missing = tmp_path / "nothing.cahv"
    assert str(missing) in _raises_naming("no such file", missing)

    bad_yaml = tmp_path / "bad.yaml"
    bad_yaml.write_text("model_type: CAHV\nc: [1, 2\n")
    assert str(bad_yaml) in _raises_naming("not valid YAML", bad_yaml)

    no_v = tmp_path / "no_v.json"
    no_v.write_text('{"model_type": "CAHV", "c": [0,0,0], "a": [1,0,0], "h": [0,1,0]}')
    assert str(no_v) in _raises_naming("no vector 'v'", no_v)

    short = tmp_path / "short.cahv"
    short.write_text("C = 0 0 0\nA = 1 0\nH = 0 1 0\nV = 0 0 1\n")
    assert f"{short}:2" in _raises_naming("needs 3 numbers", short)

    wrong_type = tmp_path / "type.json"
    wrong_type.write_text('{"model_type": "PSPH", "c": [0,0,0]}')
    _raises_naming("not CAHV/CAHVOR/CAHVORE", wrong_type)

    bad_mtype = tmp_path / "bad.cahvore"
    bad_mtype.write_text(
        JPL_CAHVORE_TEXT.format(covariance="", internal="").replace("T = 3", "T = 7")
    )
    assert str(bad_mtype) in _raises_naming("expected 1, 2 or 3", bad_mtype)

    label = read_pds_label_text(mer_data_dir / "2n295043924fflb1dnp1979l0m1.img")
    no_group = tmp_path / "no_group.lbl"
    no_group.write_text(re.sub(r"GEOMETRIC_CAMERA_MODEL", "OTHER_GROUP", label))
    assert str(no_group) in _raises_naming("no GEOMETRIC_CAMERA_MODEL", no_group)

    no_end = tmp_path / "no_end.lbl"
    no_end.write_text(label.replace("\nEND", "\nENDX"))
    _raises_naming("no END line", no_end)

    nonsense = tmp_path / "notes.txt"
    nonsense.write_text("hello\n")
    _raises_naming("not a camera model", nonsense)

    with pytest.raises(CameraModelError, match="cannot load"):
        load_model(42)


def test_save_errors(tmp_path, oracle_models):
    model = oracle_models["mer2_navcam_left_cahv"]
    with pytest.raises(CameraModelError, match="does not fit a CAHV model"):
        save_model(model, tmp_path / "m.cahvore")
    with pytest.raises(CameraModelError, match="unknown suffix"):
        save_model(model, tmp_path / "m.txt")
    with pytest.raises(CameraModelError, match="does not exist"):
        save_model(model, tmp_path / "missing_dir" / "m.yaml")
    assert not list(tmp_path.iterdir())


def test_text_output_is_what_jpl_tools_read(tmp_path, oracle_models):
    model = oracle_models["mer1_fhaz_left_cahvore"]
    text = save_model(model, tmp_path / "m.cahvore").read_text()
    assert text.startswith("Model = CAHVORE3,0.37 = general")
    assert "\nC = 0.609331 -0.041064 -0.233849\n" in text
    assert "\nT = 3\nP = 0.37\n" in text
    cahv = CAHV(c=[0, 0, 0], a=[0, 0, 1], h=[1000, 0, 512], v=[0, 1000, 512])
    text = save_model(cahv, tmp_path / "m.cahv").read_text()
    hs = float(re.search(r"Hs\s*=\s*(\S+)", text).group(1))
    assert hs == pytest.approx(1000.0)
    assert np.isclose(float(re.search(r"Vc\s*=\s*(\S+)", text).group(1)), 512.0)
    assert isinstance(load_model(tmp_path / "m.cahv"), CAHV)
    assert not isinstance(load_model(tmp_path / "m.cahvore"), CAHV)
    assert isinstance(load_model(tmp_path / "m.cahvore"), CAHVORE)
