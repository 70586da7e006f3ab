"""Uplink files (SPEC §4): canonical form, lossless floats, digest, strict reading."""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given, settings
from hypothesis import strategies as st

from epec_ground.base.errors import InputError, TamperError
from epec_ground.checks import Check
from epec_ground.uplink import (
    CommandValues,
    CorrectionValues,
    ProvenanceValues,
    approval_path_for,
    build_uplink,
    canonical_bytes,
    compute_digest,
    format_float,
    read_approval,
    read_uplink,
    uplink_filename,
    verify_digest,
    write_approval,
    write_uplink,
)


def sample_doc(**overrides):
    fields = dict(
        vehicle="MER1", sol=698, target_id="T1", tool="MB",
        joints_rad=np.array([0.1234567890123, -1.2345678901234567, 2.5, 1e-5, -3.0]),
        position_m=[0.95, -0.02, 0.18], approach=[0.0, 0.0, 1.0],
        designated_position_m=[0.948, -0.0213, 0.1795],
        correction_m=[0.002, 0.0013, 0.0005], source="fresh",
        observations=["1F483288473EFFCMUFP1214L0M1", "1F483288473EFFCMUFP1214R0M1"],
        checks=[Check("ray_gap", True, 0.0004, 0.003),
                Check("vicinity", True, None, 0.004, "no history nearby"),
                {"name": "correction_magnitude", "passed": True, "value": 0.0025,
                 "limit": 0.03}],
        software_version="0.1.0", config_sha256="ab" * 32,
        inputs=[{"path": "sol0698/1F483288473EFFCMUFP1214L0M1.IMG", "sha256": "0" * 64}],
        prepared_by="alice",
    )
    fields.update(overrides)
    sections = {"command": (CommandValues, ("joints_rad", "position_m", "approach", "gravity")),
                "correction": (CorrectionValues, ("correction_m", "source", "observations",
                                                  "recorrection")),
                "provenance": (ProvenanceValues, ("software_version", "config_sha256",
                                                  "inputs"))}
    for section, (record, names) in sections.items():
        fields[section] = record(**{n: fields.pop(n) for n in names if n in fields})
    return build_uplink(**fields)


def with_trailer(content: bytes) -> bytes:
    """A file whose digest is right for ``content`` (to test what comes after the digest)."""
    return content + f'digest: "sha256:{hashlib.sha256(content).hexdigest()}"\n'.encode()


@pytest.fixture()
def uplink_file(tmp_path) -> Path:
    return write_uplink(tmp_path / uplink_filename("MER1", 698, "T1"), sample_doc())


def test_file_layout_follows_spec(uplink_file):
    text = uplink_file.read_text(encoding="utf-8")
    lines = text.split("\n")
    assert uplink_file.name == "MER1_sol0698_T1.yaml"
    assert lines[:6] == ["schema: epec-uplink/1", "vehicle: MER1", "sol: 698",
                         "target_id: T1", "tool: MB", "command:"]
    assert "\r" not in text and text.endswith("\n")
    top_keys = [line.split(":")[0] for line in lines if line and not line.startswith(" ")]
    assert top_keys == ["schema", "vehicle", "sol", "target_id", "tool", "command",
                        "designated_position_m", "correction", "checks", "provenance",
                        "prepared_by", "digest"]
    assert "  - {name: ray_gap, passed: true, value: 0.0004, limit: 0.003}" in lines
    assert lines[-2].startswith('digest: "sha256:') and lines[-1] == ""
    parsed = yaml.safe_load(text)
    assert parsed["command"]["joints_rad"][3] == 1e-5
    assert parsed["digest"] == compute_digest(sample_doc())


def test_write_is_byte_reproducible(tmp_path):
    a = write_uplink(tmp_path / "a.yaml", sample_doc())
    b = write_uplink(tmp_path / "sub" / "b.yaml", sample_doc())
    assert a.read_bytes() == b.read_bytes()
    assert not list(tmp_path.glob("**/*.tmp"))


def test_read_gives_the_same_values(uplink_file):
    doc = read_uplink(uplink_file)
    assert doc.command.joints_rad == tuple(sample_doc()["command"]["joints_rad"])
    assert doc.to_dict()["checks"][1] == {"name": "vicinity", "passed": True, "value": None,
                                          "limit": 0.004, "detail": "no history nearby"}
    assert doc.model_dump()["schema"] == "epec-uplink/1"
    assert verify_digest(uplink_file) == doc.digest == compute_digest(doc)


finite = st.floats(min_value=-1e6, max_value=1e6, allow_nan=False, allow_infinity=False)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=5, max_size=5), st.lists(finite, min_size=3, max_size=3),
       st.lists(st.floats(-1.0, 1.0), min_size=3, max_size=3).filter(
           lambda v: math.fsum(x * x for x in v) > 1e-6))
def test_floats_round_trip_losslessly(joints, position, direction):
    norm = math.sqrt(math.fsum(x * x for x in direction))
    approach = [x / norm for x in direction]
    doc = sample_doc(joints_rad=joints, position_m=position, approach=approach)
    reread = yaml.safe_load(canonical_bytes(doc))
    assert reread["command"]["joints_rad"] == [float(j) for j in joints]
    assert reread["command"]["position_m"] == [float(p) for p in position]
    assert reread["command"]["approach"] == approach


@pytest.mark.parametrize("value, text", [(1e-05, "1.0e-05"), (1e16, "1.0e+16"), (0.1, "0.1"),
                                         (-0.0, "-0.0"), (2.0, "2.0"), (1.5e-300, "1.5e-300")])
def test_format_float_is_yaml_float(value, text):
    assert format_float(value) == text
    assert yaml.safe_load(text) == value


def test_every_sampled_single_byte_edit_is_named_as_tampering(uplink_file, tmp_path):
    original = uplink_file.read_bytes()
    rng = np.random.default_rng(20070501)
    edited = tmp_path / "edited.yaml"
    for trial in range(200):
        i = int(rng.integers(len(original)))
        kind = trial % 3
        if kind == 0:   # replace one byte by another value
            new = int(rng.integers(1, 256))
            data = original[:i] + bytes([(original[i] + new) % 256]) + original[i + 1:]
        elif kind == 1:  # delete one byte
            data = original[:i] + original[i + 1:]
        else:            # insert one byte
            data = original[:i] + bytes([int(rng.integers(256))]) + original[i:]
        edited.write_bytes(data)
        with pytest.raises(TamperError) as err:
            read_uplink(edited)
        assert str(edited) in str(err.value) and "edited" in str(err.value)


def test_whitespace_and_trailing_edits_are_tampering(uplink_file):
    original = uplink_file.read_bytes()
    for data in (original + b"\n", original.replace(b"sol: 698", b"sol:  698"),
                 original.replace(b"\n", b"\r\n", 1), b"# note\n" + original):
        uplink_file.write_bytes(data)
        with pytest.raises(TamperError):
            read_uplink(uplink_file)


def test_python_object_tags_never_execute(tmp_path):
    marker = tmp_path / "pwned"
    content = canonical_bytes(sample_doc()).replace(
        b"tool: MB", f'tool: !!python/object/apply:os.system ["touch {marker}"]'.encode())
    path = tmp_path / "tagged.yaml"
    path.write_bytes(with_trailer(content))
    for verify in (True, False):
        with pytest.raises(InputError, match="schema error: YAML tag refused"):
            read_uplink(path, verify=verify)
    assert not marker.exists()


@pytest.mark.parametrize("old, new, message", [
    (b"joints_rad: [0.1234567890123,", b"joints_rad: [.nan,", "joints_rad"),
    (b", -3.0]", b"]", "joints_rad"),
    (b"approach: [0.0, 0.0, 1.0]", b"approach: [0.0, 0.0, 0.9]", "unit vector"),
    (b"schema: epec-uplink/1", b"schema: epec-uplink/2", "unknown schema"),
    (b"source: fresh", b"source: guess", "source"),
    (b"sol: 698", b"sol: true", "sol"),
])
def test_schema_errors_are_input_errors(tmp_path, old, new, message):
    content = canonical_bytes(sample_doc())
    assert old in content
    path = tmp_path / "bad.yaml"
    path.write_bytes(with_trailer(content.replace(old, new)))
    with pytest.raises(InputError, match=message) as err:
        read_uplink(path)
    assert str(path) in str(err.value)


def test_non_canonical_file_with_matching_digest_is_refused(tmp_path):
    content = canonical_bytes(sample_doc()).replace(b"sol: 698", b"sol:    698")
    path = tmp_path / "hand.yaml"
    path.write_bytes(with_trailer(content))
    with pytest.raises(InputError, match="canonical form"):
        read_uplink(path)
    assert read_uplink(path, verify=False).sol == 698


def test_not_an_uplink_and_unreadable(tmp_path):
    other = tmp_path / "notes.yaml"
    other.write_text("hello: world\n")
    with pytest.raises(InputError, match="not an epec-uplink/1 file"):
        read_uplink(other)
    with pytest.raises(InputError, match="cannot read"):
        read_uplink(tmp_path / "missing.yaml")


def test_build_refuses_bad_values():
    with pytest.raises(InputError, match="joints_rad"):
        sample_doc(joints_rad=[0.0, 0.0, float("inf"), 0.0, 0.0])
    with pytest.raises(InputError, match="position_m"):
        sample_doc(position_m=[1.0, 2.0])
    with pytest.raises(InputError, match="cannot be used in a file name"):
        uplink_filename("MER1", 1, "../T1")


def test_gravity_is_optional_and_round_trips(tmp_path):
    path = write_uplink(tmp_path / "g.yaml", sample_doc(gravity=[0.0, 0.6, 0.8]))
    assert "  gravity: [0.0, 0.6, 0.8]\n" in path.read_text()
    assert read_uplink(path).command.gravity == (0.0, 0.6, 0.8)
    assert read_uplink(write_uplink(tmp_path / "n.yaml", sample_doc())).command.gravity is None


def test_approval_file_round_trip_and_tamper(uplink_file):
    doc = read_uplink(uplink_file)
    path = write_approval(uplink_file, doc, "A. Reviewer", "2026-12-12T16:00:00Z")
    assert path == approval_path_for(uplink_file)
    assert path.name == "MER1_sol0698_T1.yaml.approval.yaml"
    approval = read_approval(path)
    assert approval.uplink_digest == doc.digest and approval.reviewer == "A. Reviewer"
    with pytest.raises(InputError, match="approval file, not an uplink"):
        read_uplink(path, verify=False)
    path.write_bytes(path.read_bytes().replace(b"A. Reviewer", b"B. Reviewer"))
    with pytest.raises(TamperError):
        read_approval(path)


def test_prepared_by_is_recorded_and_defaults_to_the_login_name(tmp_path, monkeypatch):
    """Two people per command (SPEC §4-§5): the file says who prepared it."""
    doc = read_uplink(write_uplink(tmp_path / "a.yaml", sample_doc()))
    assert doc.prepared_by == "alice"
    monkeypatch.setenv("LOGNAME", "bob")
    monkeypatch.setenv("USER", "bob")
    assert sample_doc(prepared_by=None)["prepared_by"] == "bob"
    with pytest.raises(InputError, match="prepared_by"):
        sample_doc(prepared_by="two\nlines")


def test_a_file_from_before_prepared_by_still_reads(tmp_path):
    """Older uplinks have no prepared_by: they read (and verify) as they are."""
    old = dict(sample_doc())
    del old["prepared_by"]
    doc = read_uplink(write_uplink(tmp_path / "old.yaml", old))
    assert doc.prepared_by is None
    assert b"prepared_by" not in (tmp_path / "old.yaml").read_bytes()
