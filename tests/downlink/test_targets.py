"""targets.yaml (SPEC §3): validated with a named reason, and pairs associated with targets."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from epec_ground.base.errors import InputError
from epec_ground.downlink.targets import load_targets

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
    from epec_ground.downlink.targets import associate_pairs

    targets = load_targets(write(tmp_path, GOOD)).targets
    near_t3 = np.array([0.86, 0.31, 0.20])

    def one(ids, position):
        return associate_pairs([(ids, position)], targets, 0.15, 0.005).target_ids[0]

    assert one(("1F0001L0M1", "1F0001R0M1"), near_t3) == "T1"
    assert one(("X", "Y"), near_t3) == "T3"
    # T1 lists its observations: a pair right at T1 but not listed is not T1's.
    assert one(("X", "Y"), np.array([0.95, -0.02, 0.18])) is None
    assert one(("X", "Y"), np.array([0.0, 0.0, 0.0])) is None
    assert associate_pairs([(("X", "Y"), near_t3)], (), 0.15, 0.005).target_ids == (None,)


def _row(*xs_m, listed=None):
    """Targets along x at ``xs_m`` (the last ones may list observations)."""
    from epec_ground.downlink.targets import Target

    listed = listed or {}
    return [Target(id=f"T{k + 1}", position_m=(0.9 + x, 0.0, 0.2),
                   observations=listed.get(f"T{k + 1}", ())) for k, x in enumerate(xs_m)]


def _pair(name, x_m):
    return ((f"{name}L", f"{name}R"), np.array([0.9 + x_m, 0.0, 0.2]))


def test_association_is_one_to_one():
    """Nearest-target association gave T2 both pairs and T1 none (issue 12 item 5)."""
    from epec_ground.downlink.targets import associate_pairs

    targets = _row(0.0, 0.03)
    pairs = [_pair("A", 0.017), _pair("B", 0.035)]   # A is nearer T2 (13 mm) than T1 (17 mm)
    result = associate_pairs(pairs, targets, 0.15, 0.005)
    assert result.target_ids == ("T1", "T2") and result.ambiguous == {}


def test_eight_targets_from_a_stand_off_each_get_their_pair():
    from epec_ground.downlink.targets import associate_pairs

    rng = np.random.default_rng(3)
    xs = np.arange(8) * 0.03
    targets = _row(*xs)
    # imaged 3 cm behind each target (the stand-off) with ~1 cm of kinematic error in x
    pairs = [((f"P{k}L", f"P{k}R"), np.array([0.9 + x + rng.uniform(-0.012, 0.012), 0.0,
                                              0.2 - 0.03])) for k, x in enumerate(xs)]
    result = associate_pairs(pairs, targets, 0.15, 0.001)
    assert result.target_ids == tuple(t.id for t in targets)


def test_an_ambiguous_association_names_both_targets():
    from epec_ground.downlink.targets import associate_pairs

    targets = _row(0.0, 0.03)
    result = associate_pairs([_pair("A", 0.014)], targets, 0.15, 0.005)   # 14 mm vs 16 mm
    assert set(result.ambiguous) == {"T1", "T2"}
    reason = result.ambiguous["T1"]
    assert reason.startswith("ambiguous association: pair AL is 14.0 mm from target T1 and "
                             "could as well be target T2's (16.0 mm)")
    assert "observations in targets.yaml" in reason
    # beyond the margin it is decided
    assert associate_pairs([_pair("A", 0.005)], targets, 0.15, 0.005).ambiguous == {}
    # two pairs of one target are no doubt about which target they imaged
    two = associate_pairs([_pair("A", 0.001), _pair("B", 0.002)], _row(0.0), 0.15, 0.005)
    assert two.target_ids == ("T1", "T1") and two.ambiguous == {}
    # a pair left over between two targets joins neither
    three = associate_pairs([_pair("A", 0.0), _pair("B", 0.03), _pair("C", 0.016)],
                            _row(0.0, 0.03), 0.15, 0.005)
    assert three.target_ids == ("T1", "T2", None) and three.ambiguous == {}


def test_explicit_observations_always_win():
    from epec_ground.downlink.targets import associate_pairs

    targets = _row(0.0, 0.03, listed={"T2": ("AL",)})
    pairs = [_pair("A", 0.0), _pair("B", 0.029)]      # A sits on T1 but T2 lists it
    result = associate_pairs(pairs, targets, 0.15, 0.005)
    assert result.target_ids == ("T2", "T1") and result.ambiguous == {}
    far = associate_pairs([_pair("C", 0.5)], targets, 0.15, 0.005)
    assert far.target_ids == (None,)
