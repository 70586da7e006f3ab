"""Generate the malformed-input corpus under ``tests/corpus/cases/`` (issue 8).

Every case is a folder with the bad file(s) and an ``expect.yaml`` that says which file must
be named and a fragment of the reason. The products start as valid MER-layout PDS3 files
(``write_pds3``, small 64 x 64 images, the real Opportunity front-hazcam camera model) and are
then broken on purpose, so the corpus is reproducible and nobody edits binaries by hand:

    .venv/bin/python tests/corpus/make_corpus.py            # rewrites tests/corpus/cases/

Stages: ``read`` (the product itself is rejected), ``pair`` (the products read but cannot
form a stereo pair), ``measure`` (a pair forms but cannot be measured), ``targets`` (the
targets file is rejected).
"""

from __future__ import annotations

import argparse
import re
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import yaml

HERE = Path(__file__).resolve().parent
REPO = HERE.parents[1]
SHARED = REPO.parent / "shared"
HAZCAM_EDR = SHARED / "data" / "mer" / "1F483288473EFFCMUFP1214L0M1.IMG"

sys.path.insert(0, str(REPO))

from epec_ground.downlink.pds3 import read_pds3, write_pds3  # noqa: E402

SHAPE = (64, 64)
JOINTS = [0.0, -0.6, 1.2, 1.0, 0.0]


def _image(seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return rng.integers(200, 3000, size=SHAPE, dtype=np.uint16)


def _product(path: Path, model, *, eye="LEFT", vehicle="MER1", sol=100, sclk=5000.0,
             counter=(1, 2, 3, 0, 0), product_id=None, joints=JOINTS, gravity=(0.0, 0.0, 1.0)):
    product_id = product_id or f"1F{int(sclk):09d}EFFCORPUS{eye[0]}0M1"
    write_pds3(path, _image(), product_id=product_id, vehicle=vehicle,
               instrument_id=f"FRONT_HAZCAM_{eye}", sol=sol, sclk_s=sclk,
               motion_counter=counter, camera_model=model, joints_rad=joints, gravity=gravity)
    return path


def _relabel(path: Path, old: str, new: str) -> None:
    """Replace text inside the attached label, keeping the label area's size (the image
    offset stays right, so only the intended lie is in the file)."""
    data = path.read_bytes()
    end = data.index(b"\r\nEND\r\n") + 7
    label_area = end
    while label_area < len(data) and data[label_area:label_area + 1] == b" ":
        label_area += 1
    label = data[:end]
    assert old.encode("latin1") in label, f"{old!r} not in label of {path.name}"
    label = label.replace(old.encode("latin1"), new.encode("latin1"), 1)
    pad = label_area - len(label)
    assert pad >= 0, "replacement does not fit in the label records"
    path.write_bytes(label + b" " * pad + data[label_area:])


def _set_value(path: Path, key: str, value: str) -> None:
    """Give the first label statement ``key = ...`` a new value (text as written)."""
    text = path.read_bytes()[:path.read_bytes().index(b"\r\nEND\r\n")].decode("latin1")
    match = re.search(rf"(?m)^(\s*{re.escape(key)}\s*=\s*)(.*?)\r$", text)
    assert match, f"{key} not in label of {path.name}"
    indent = match.group(1)[: len(match.group(1)) - len(match.group(1).lstrip())]
    _relabel(path, match.group(0), f"{indent}{key} = {value}\r")


def _raw_relabel(path: Path, old: bytes, new: bytes) -> None:
    data = path.read_bytes()
    assert old in data
    path.write_bytes(data.replace(old, new, 1))


CASES: list[tuple[str, str, str, Callable]] = []


def case(name: str, stage: str, reason: str):
    """Register a corpus case: the builder writes its files into the case folder."""

    def register(builder):
        CASES.append((name, stage, reason, builder))
        return builder

    return register


# ------------------------------------------------------------------ products that lie

def _label_case(name, key, value, reason, *, rename=None):
    @case(name, "read", reason)
    def build(folder, model):
        path = _product(folder / "BAD_L.IMG", model)
        if rename:
            _relabel(path, key, rename)
        else:
            _set_value(path, key, value)
        return "BAD_L.IMG"


_LABEL_LIES = [
    # (case, keyword, new value as written in the label, fragment of the reason)
    ("lines_exceed_file", "LINES", "640", "truncated"),
    ("image_pointer_past_end", "^IMAGE", "9999", "truncated"),
    ("image_pointer_before_start", "^IMAGE", "-3", "before the start"),
    ("image_pointer_not_a_number", "^IMAGE", "SOMEWHERE", "record number"),
    ("record_bytes_zero", "RECORD_BYTES", "0", "RECORD_BYTES"),
    ("sample_type_real", "SAMPLE_TYPE", "IEEE_REAL", "SAMPLE_TYPE"),
    ("sample_type_unknown", "SAMPLE_TYPE", "BCD_DIGITS", "SAMPLE_TYPE"),
    ("sample_bits_12", "SAMPLE_BITS", "12", "SAMPLE_BITS"),
    ("sample_bits_32", "SAMPLE_BITS", "32", "SAMPLE_BITS"),
    ("bands_three", "BANDS", "3", "BANDS"),
    ("memory_bomb", "LINE_SAMPLES", "900000000", "pixel limit"),
    ("negative_lines", "LINES", "-64", "not positive"),
    ("bit_mask_negative", "SAMPLE_BIT_MASK", "-1", "SAMPLE_BIT_MASK"),
    ("camera_model_unknown_type", "MODEL_TYPE", "PINHOLE", "GEOMETRIC_CAMERA_MODEL"),
    ("camera_model_short_vector", "MODEL_COMPONENT_1", "(0.6,0.0)", "GEOMETRIC_CAMERA_MODEL"),
    ("camera_model_site_frame", "REFERENCE_COORD_SYSTEM_NAME", "SITE_FRAME", "not ROVER_FRAME"),
    ("joints_infinite", "ARTICULATION_DEVICE_ANGLE", "(1e999,-0.6,1.2,1.0,0.0)", "not finite"),
    ("joints_absurd", "ARTICULATION_DEVICE_ANGLE", "(9e9,-0.6,1.2,1.0,0.0)", "absurd"),
    ("joints_nan", "ARTICULATION_DEVICE_ANGLE", "(NaN,-0.6,1.2,1.0,0.0)", "not finite"),
    ("joints_not_numbers", "ARTICULATION_DEVICE_ANGLE", "(ZERO,-0.6,1.2,1.0,0.0)",
     "not numbers"),
    ("joints_four", "ARTICULATION_DEVICE_ANGLE", "(0.0,-0.6,1.2,1.0)", "expected 5"),
    ("joints_in_degrees", "ARTICULATION_DEVICE_ANGLE",
     "(0.0,-34<deg>,1.2,1.0,0.0)", "not in rad"),
    ("gravity_zero", "ARTICULATION_DEV_VECTOR", "(0.0,0.0,0.0)", "gravity"),
    ("product_id_path_traversal", "PRODUCT_ID", '"../../etc/passwd"', "not a product identifier"),
    ("sol_not_a_number", "PLANET_DAY_NUMBER", "SOON", "PLANET_DAY_NUMBER"),
    ("sol_negative", "PLANET_DAY_NUMBER", "-100", "out of range"),
    ("sclk_not_a_number", "SPACECRAFT_CLOCK_START_COUNT", "LATER", "SPACECRAFT_CLOCK_START_COUNT"),
    ("frame_contradicts_instrument", "FRAME_ID", "RIGHT", "contradicts"),
    ("non_ascii_label", "INSTRUMENT_ID", "FRONT_HAZCAM_L\xc9FT", "not ASCII"),
    ("binary_junk_in_label", "INSTRUMENT_ID", "FRONT\x00\x01\x02LEFT", "binary"),
    ("pvl_syntax_error", "MODEL_COMPONENT_2", "((((((((", "cannot be parsed"),
]
for _name, _key, _value, _reason in _LABEL_LIES:
    _label_case(_name, _key, _value, _reason)

_label_case("camera_model_missing", "= GEOMETRIC_CAMERA_MODEL\r", None,
            "GEOMETRIC_CAMERA_MODEL", rename="= GEOMETRIC_CAMERA_MODEX\r")
_label_case("product_id_missing", " PRODUCT_ID ", None, "PRODUCT_ID", rename=" PRODUCT_XX ")
_label_case("vehicle_missing", " INSTRUMENT_HOST_ID ", None, "INSTRUMENT_HOST_ID",
            rename=" INSTRUMENT_HOST_XX ")


@case("joints_four_values", "read", "expected 5")
def _joints_four(folder, model):
    _product(folder / "BAD_L.IMG", model, joints=[0.0, -0.6, 1.2, 1.0])
    return "BAD_L.IMG"


@case("truncated_image", "read", "truncated")
def _truncated(folder, model):
    path = _product(folder / "BAD_L.IMG", model)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 1000])
    return "BAD_L.IMG"


@case("truncated_label", "read", "END statement")
def _truncated_label(folder, model):
    path = _product(folder / "BAD_L.IMG", model)
    path.write_bytes(path.read_bytes()[:700])
    return "BAD_L.IMG"


@case("empty_file", "read", "empty")
def _empty(folder, model):
    (folder / "BAD_L.IMG").write_bytes(b"")
    return "BAD_L.IMG"


@case("random_bytes", "read", "not a PDS3 product")
def _random(folder, model):
    (folder / "BAD_L.IMG").write_bytes(np.random.default_rng(3).bytes(5000))
    return "BAD_L.IMG"


@case("image_in_other_file", "read", "another file")
def _other_file(folder, model):
    path = _product(folder / "BAD_L.IMG", model)
    data = path.read_bytes()
    start = data.index(b"^IMAGE")
    stop = data.index(b"\r\n", start)
    line = data[start:stop]
    new = b'^IMAGE = ("OTHER.IMG",2)'
    _raw_relabel(path, line, new.ljust(len(line)))
    return "BAD_L.IMG"


# ------------------------------------------------------------------ pairs that do not pair

@case("unpaired_left_eye", "pair", "unpaired: no FRONT_HAZCAM RIGHT image")
def _unpaired(folder, model):
    _product(folder / "ONLY_L.IMG", model)
    return "ONLY_L.IMG"


@case("eyes_from_different_vehicles", "pair", "unpaired: no FRONT_HAZCAM RIGHT image")
def _vehicles(folder, model):
    _product(folder / "V_L.IMG", model, vehicle="MER1")
    _product(folder / "V_R.IMG", model, eye="RIGHT", vehicle="MER2", sclk=5000.2)
    return "V_L.IMG"


@case("eyes_from_different_sols", "pair", "unpaired: no FRONT_HAZCAM RIGHT image")
def _sols(folder, model):
    _product(folder / "S_L.IMG", model, sol=100)
    _product(folder / "S_R.IMG", model, eye="RIGHT", sol=101, sclk=5000.2)
    return "S_L.IMG"


@case("eyes_clocks_apart", "pair", "within 1 s of sclk")
def _clocks(folder, model):
    _product(folder / "C_L.IMG", model, sclk=5000.0)
    _product(folder / "C_R.IMG", model, eye="RIGHT", sclk=5030.0)
    return "C_L.IMG"


@case("eyes_motion_counters_differ", "pair", "IDD motion counter")
def _counters(folder, model):
    _product(folder / "M_L.IMG", model, counter=(1, 2, 3, 0, 0))
    _product(folder / "M_R.IMG", model, eye="RIGHT", sclk=5000.2, counter=(1, 2, 4, 0, 0))
    return "M_L.IMG"


@case("duplicate_product", "read", "duplicate product")
def _duplicate(folder, model):
    _product(folder / "D1_L.IMG", model, product_id="1F000005000EFFDUPL0M1")
    _product(folder / "D2_L.IMG", model, product_id="1F000005000EFFDUPL0M1")
    return "D2_L.IMG"


@case("pair_without_idd_state", "measure", "IDD")
def _no_idd(folder, model):
    _product(folder / "N_L.IMG", model, joints=None)
    _product(folder / "N_R.IMG", model, eye="RIGHT", sclk=5000.2, joints=None)
    return "N_L.IMG"


# ------------------------------------------------------------------ lab products

def _lab(folder: Path, model, name="LAB_L.png", image=None, **fields) -> Path:
    image = _image() if image is None else image
    cv2.imwrite(str(folder / name), image)
    side = dict(vehicle="MER1", instrument="FRONT_HAZCAM_LEFT", sol=100, sclk=5000.0,
                motion_counter=[1, 2, 3], camera_model=model.to_dict(), joints_rad=JOINTS)
    side.update(fields)
    (folder / f"{name}.yaml").write_text(yaml.safe_dump(side))
    return folder / name


@case("lab_missing_sidecar", "read", "no sidecar")
def _lab_nosidecar(folder, model):
    cv2.imwrite(str(folder / "LAB_L.png"), _image())
    return "LAB_L.png"


@case("lab_sidecar_python_tag", "read", "not valid YAML")
def _lab_tag(folder, model):
    path = _lab(folder, model)
    (folder / f"{path.name}.yaml").write_text(
        "!!python/object/apply:os.system ['touch corpus-pwned']\n")
    return "LAB_L.png"


@case("lab_sidecar_not_mapping", "read", "mapping")
def _lab_list(folder, model):
    path = _lab(folder, model)
    (folder / f"{path.name}.yaml").write_text("- just\n- a list\n")
    return "LAB_L.png"


@case("lab_rgb_image", "read", "channels")
def _lab_rgb(folder, model):
    _lab(folder, model, image=np.zeros((16, 16, 3), np.uint8))
    return "LAB_L.png"


@case("lab_float_tiff", "read", "8- or 16-bit")
def _lab_float(folder, model):
    _lab(folder, model, name="LAB_L.tif", image=np.zeros((16, 16), np.float32))
    return "LAB_L.tif"


@case("lab_corrupt_png", "read", "not a readable")
def _lab_corrupt(folder, model):
    path = _lab(folder, model)
    path.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 40)
    return "LAB_L.png"


@case("lab_camera_model_path_traversal", "read", "leaves the downlink folder")
def _lab_traversal(folder, model):
    _lab(folder, model, camera_model="../../../../etc/passwd")
    return "LAB_L.png"


@case("lab_joints_wrong_count", "read", "expected 5")
def _lab_joints(folder, model):
    _lab(folder, model, joints_rad=[0.1, 0.2, 0.3])
    return "LAB_L.png"


@case("lab_sol_boolean", "read", "sidecar field sol")
def _lab_sol_boolean(folder, model):
    _lab(folder, model, sol=True)        # YAML `sol: true` is not sol 1
    return "LAB_L.png"


# ------------------------------------------------------------------ targets files

def _targets(folder: Path, text: str) -> str:
    (folder / "targets.yaml").write_text(text)
    return "targets.yaml"


_HEAD = "schema: epec-targets/1\nvehicle: MER1\ntargets:\n"
_T1 = "{id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB}"

_TARGETS_FILES = [
    # (case, fragment of the reason, the whole targets.yaml)
    ("targets_python_tag", "targets",
     _HEAD + "  - !!python/object/apply:os.system ['touch corpus-pwned']\n"),
    ("targets_observation_path_traversal", "observations",
     _HEAD + "  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1],\n"
             "     tool: MB, observations: ['../../etc/passwd']}\n"),
    ("targets_observation_absolute_path", "observations",
     _HEAD + "  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1],\n"
             "     tool: MB, observations: ['/etc/passwd']}\n"),
    ("targets_wrong_schema", "schema", "schema: epec-targets/99\nvehicle: MER1\ntargets: []\n"),
    ("targets_nan_position", "position_m",
     _HEAD + "  - {id: T1, position_m: [.nan, 0.0, 0.2], approach: [0, 0, 1], tool: MB}\n"),
    ("targets_not_yaml", "YAML", "schema: [unclosed\n  : : :\n"),
    ("targets_duplicate_ids", "appears twice", _HEAD + f"  - {_T1}\n  - {_T1}\n"),
    # A target id becomes part of the uplink file name: it must not be a path.
    ("targets_id_path_traversal", "plain name",
     _HEAD + "  - {id: ../../uplink/evil, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1],"
             " tool: MB}\n"),
    ("targets_approach_not_unit", "unit vector",
     _HEAD + "  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 2], tool: MB}\n"),
]


def _targets_case(name: str, reason: str, text: str) -> None:
    @case(name, "targets", reason)
    def build(folder, model):
        return _targets(folder, text)


for _name, _reason, _text in _TARGETS_FILES:
    _targets_case(_name, _reason, _text)


@case("targets_alias_bomb", "targets", "observations")
def _t_alias_bomb(folder, model):
    """YAML aliases nested nine deep (9**9 leaves if expanded): refused without expanding."""
    lines = ["schema: epec-targets/1", "vehicle: MER1", "targets:",
             "  - {id: T1, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1], tool: MB,",
             "     observations: &o0 [A, A, A, A, A, A, A, A, A]}"]
    for i in range(1, 10):
        lines.append(f"  - {{id: T{i + 1}, position_m: [0.9, 0.0, 0.2], approach: [0, 0, 1],"
                     " tool: MB,")
        lines.append(f"     observations: &o{i} [" + ", ".join([f"*o{i - 1}"] * 9) + "]}")
    return _targets(folder, "\n".join(lines) + "\n")


@case("targets_other_vehicle", "targets", "targets are for MER2")
def _t_vehicle(folder, model):
    return _targets(folder, f"schema: epec-targets/1\nvehicle: MER2\ntargets:\n  - {_T1}\n")


def generate(out: Path) -> list[dict]:
    """Write every case under ``out`` and return the manifest."""
    model = read_pds3(HAZCAM_EDR).camera_model
    if out.exists():
        shutil.rmtree(out)
    manifest = []
    for name, stage, reason, builder in CASES:
        folder = out / name
        folder.mkdir(parents=True)
        named = builder(folder, model)
        expect = {"case": name, "stage": stage, "file": named, "reason": reason}
        (folder / "expect.yaml").write_text(yaml.safe_dump(expect, sort_keys=False))
        manifest.append(expect)
    return manifest


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=HERE / "cases")
    args = parser.parse_args()
    manifest = generate(args.out)
    print(f"{len(manifest)} cases written to {args.out}")


if __name__ == "__main__":
    main()
