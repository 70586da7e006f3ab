"""targets.yaml (SPEC §3): validated with a named reason, and pairs associated with targets."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from epec_ground.downlink.targets import associate, load_targets
from epec_ground.errors import InputError

GOOD = {
    "schema": "epec-targets/1",
    "vehicle": "MER1",
    "targets": [
        {"id": "T1", "position_m": [0.95, -0.02, 0.18], "approach": [0.0, 0.0, 1.0],
         "tool": "MB", "observations": ["1F0001L0M1", "1F0001R0M1"]},
        {"id": "T2", "position_m": [0.80, 0.20, 0.15], "approach": [0.0, 0.0, 1.001]},
        {"id": "T3", "position_m": [0.85, 0.30, 0.20]},
    ],
}


def write(tmp_path, doc, name="targets.yaml"):
    path = tmp_path / name
    path.write_text(doc if isinstance(doc, str) else yaml.safe_dump(doc), encoding="utf-8")
    return path


def test_a_good_file_loads_with_defaults_and_a_normalized_approach(tmp_path):
    ts = load_targets(write(tmp_path, GOOD))
    assert ts.vehicle == "MER1" and [t.id for t in ts.targets] == ["T1", "T2", "T3"]
    assert ts.by_id("T1").observations == ("1F0001L0M1", "1F0001R0M1")
    assert ts.by_id("T2").approach == pytest.approx((0.0, 0.0, 1.0))
    assert ts.by_id("T3").tool == "MB" and ts.by_id("T3").observations == ()


@pytest.mark.parametrize("mutate, expected", [
    (lambda d: d.update(schema="epec-targets/2"), "unknown schema"),
    (lambda d: d["targets"][0].update(observations=["../../etc/passwd"]), "plain name"),
    (lambda d: d["targets"][0].update(observations=["/abs/1F0001L0M1.IMG"]), "plain name"),
    (lambda d: d["targets"][0].update(id="T1/../x"), "target id"),
    (lambda d: d["targets"][1].update(id="T1"), "appears twice"),
    (lambda d: d["targets"][0].update(position_m=[1.0, 2.0]), "targets.0.position_m"),
    (lambda d: d["targets"][0].update(approach=[0.0, 0.0, 0.0]), "unit vector"),
    (lambda d: d["targets"][0].update(colour="red"), "colour"),
    (lambda d: d["targets"][2].update(observations=["1F0001L0M1"]), "listed under targets"),
])
def test_bad_files_name_the_file_and_the_reason(tmp_path, mutate, expected):
    doc = yaml.safe_load(yaml.safe_dump(GOOD))
    mutate(doc)
    path = write(tmp_path, doc)
    with pytest.raises(InputError) as info:
        load_targets(path)
    assert str(path) in str(info.value) and expected in str(info.value)
    assert "\n" not in str(info.value)


def test_yaml_tags_and_non_mappings_are_refused(tmp_path):
    with pytest.raises(InputError, match="not valid YAML"):
        load_targets(write(tmp_path, "!!python/object/apply:os.system ['true']\n"))
    with pytest.raises(InputError, match="mapping"):
        load_targets(write(tmp_path, "- 1\n- 2\n"))
    with pytest.raises(InputError, match="cannot read"):
        load_targets(tmp_path / "missing.yaml")


def test_association_explicit_first_then_nearest_open_target(tmp_path):
    targets = load_targets(write(tmp_path, GOOD)).targets
    near_t3 = np.array([0.86, 0.31, 0.20])
    assert associate(("1F0001L0M1", "1F0001R0M1"), near_t3, targets, 0.15) == "T1"
    assert associate(("X", "Y"), near_t3, targets, 0.15) == "T3"
    # T1 lists its observations: a pair right at T1 but not listed is not T1's.
    assert associate(("X", "Y"), np.array([0.95, -0.02, 0.18]), targets, 0.15) is None
    assert associate(("X", "Y"), np.array([0.0, 0.0, 0.0]), targets, 0.15) is None
    assert associate(("X", "Y"), near_t3, (), 0.15) is None
