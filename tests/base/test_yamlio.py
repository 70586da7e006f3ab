"""The shared YAML reader: every bad file is one ``EpecError`` naming it, never a hang."""

from __future__ import annotations

import os

import pytest

from epec_ground.base.errors import ConfigError, InputError
from epec_ground.base.yamlio import read_yaml_file
from epec_ground.config import load_config
from epec_ground.sim.rover import load_truth
from epec_ground.sim.scenario import load_scenario

LOADERS = [(load_truth, InputError, "truth file"), (load_scenario, InputError, "scenario"),
           (load_config, ConfigError, "configuration")]


@pytest.mark.parametrize(("load", "error", "what"), LOADERS)
def test_non_utf8_bytes_are_a_one_line_error(tmp_path, load, error, what):
    """A truth file or scenario that is not UTF-8 was an internal error (UnicodeDecodeError)."""
    path = tmp_path / "bad.yaml"
    path.write_bytes(b"\xff\xfe schema: 1\n")
    with pytest.raises(error, match=f"{what} is not UTF-8 text") as info:
        load(path)
    assert str(path) in str(info.value) and "\n" not in str(info.value)


@pytest.mark.parametrize(("load", "error", "what"), LOADERS)
def test_a_fifo_or_folder_is_refused_unopened(tmp_path, load, error, what):
    """``--truth`` naming a FIFO hung ``epec-simulate execute`` (read_text never returned)."""
    fifo = tmp_path / "pipe.yaml"
    os.mkfifo(fifo)
    for path in (fifo, tmp_path):
        with pytest.raises(error, match=f"{what} is not a regular file"):
            load(path)


def test_yaml_syntax_errors_give_the_line(tmp_path):
    path = tmp_path / "c.yaml"
    path.write_text("checks:\n  max_ray_gap_m: [1\n")
    with pytest.raises(ConfigError, match=r"configuration is not valid YAML at line 3: "):
        load_config(path)


def test_a_key_given_twice_is_refused_naming_both_lines(tmp_path):
    """``checks:`` twice ran silently under the second (PyYAML keeps the last); a merge's
    keys may still be overridden, as YAML allows."""
    path = tmp_path / "c.yaml"
    path.write_text("checks:\n  max_ray_gap_m: 0.003\nreport: {}\nchecks:\n"
                    "  max_correction_m: 0.02\n")
    with pytest.raises(ConfigError, match=r"configuration is not valid YAML at line 4: "
                       r"found duplicate key 'checks' \(first at line 1\)"):
        load_config(path)
    path.write_text("checks: {max_correction_m: 0.02, max_correction_m: 0.5}\n")
    with pytest.raises(ConfigError, match="duplicate key 'max_correction_m'"):
        load_config(path)
    from epec_ground.base.yamlio import load_yaml

    assert load_yaml("a: &a {x: 1, y: 2}\nb:\n  <<: *a\n  x: 5\n")["b"] == {"x": 5, "y": 2}
    # a mapping that merges and overrides, itself merged later: flattened in place first
    nested = "a:\n  inner: &mid\n    <<: {x: 1}\n    x: 2\nb:\n  <<: *mid\n"
    assert load_yaml(nested) == {"a": {"inner": {"x": 2}}, "b": {"x": 2}}


def test_size_limit_and_missing_file(tmp_path):
    path = tmp_path / "big.yaml"
    path.write_text("a: 1\n" * 100)
    with pytest.raises(InputError, match="500 bytes, more than 100"):
        read_yaml_file(path, what="targets file", max_bytes=100)
    with pytest.raises(InputError, match="cannot read targets file: No such file"):
        read_yaml_file(tmp_path / "absent.yaml", what="targets file")


@pytest.mark.parametrize(("text", "expected"), [
    ("checks:\n  max_ray_gap: 0.025\n",
     "invalid configuration at checks.max_ray_gap: unknown key (did you mean 'max_ray_gap_m'?)"),
    ("check:\n  max_ray_gap_m: 0.025\n",
     "invalid configuration at check: unknown key (did you mean 'checks'?)"),
    ("checks:\n  zzz: 1\n", "invalid configuration at checks.zzz: unknown key"),
])
def test_a_misspelt_config_key_names_the_nearest_real_one(tmp_path, text, expected):
    """A typo read "Extra inputs are not permitted", pydantic's words, with no hint."""
    path = tmp_path / "c.yaml"
    path.write_text(text)
    with pytest.raises(ConfigError) as info:
        load_config(path)
    assert str(info.value).endswith(expected)


def test_a_misspelt_target_key_is_named_before_the_missing_one(tmp_path):
    """``position:`` for ``position_m:`` said "position_m: Field required" only."""
    from epec_ground.downlink.targets import load_targets

    path = tmp_path / "targets.yaml"
    path.write_text("schema: epec-targets/1\nvehicle: MER1\ntargets:\n"
                    "  - id: T1\n    position: [0.9, 0.0, 0.1]\n")
    with pytest.raises(InputError, match=r"at targets\.0\.position: unknown key "
                                         r"\(did you mean 'position_m'\?\)"):
        load_targets(path)
