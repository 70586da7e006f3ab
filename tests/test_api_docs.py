"""The public API of SPEC §2 documents itself (issue 24 item 9): numpydoc sections
(Parameters, Returns, References to the paper) and one runnable Example each, run here as
doctests so that an example that stops being true fails ``make test``."""

from __future__ import annotations

import doctest
import re

import pytest

from camera_models import load_model, triangulate
from camera_models._base import CameraModel
from epec_ground.arm import load_arm
from epec_ground.arm.dh import Arm
from epec_ground.config import load_config
from epec_ground.fiducial import detect_ring
from epec_ground.uplink import read_uplink, write_uplink

#: SPEC §2, in its order.
API = {
    "CameraModel.project": CameraModel.project,
    "CameraModel.unproject": CameraModel.unproject,
    "load_model": load_model,
    "triangulate": triangulate,
    "load_arm": load_arm,
    "Arm.forward": Arm.forward,
    "Arm.inverse": Arm.inverse,
    "load_config": load_config,
    "detect_ring": detect_ring,
    "read_uplink": read_uplink,
    "write_uplink": write_uplink,
}
SECTIONS = ("Parameters", "Returns", "References", "Examples")


def _sections(doc: str) -> set[str]:
    """The numpydoc section titles of ``doc`` (a title line underlined by dashes)."""
    lines = [line.strip() for line in doc.splitlines()]
    return {title for title, rule in zip(lines, lines[1:])
            if title and re.fullmatch(r"-{3,}", rule) and len(rule) >= len(title)}


@pytest.mark.parametrize("name", API)
def test_each_public_function_has_the_numpydoc_sections(name):
    doc = API[name].__doc__ or ""
    missing = [s for s in SECTIONS if s not in _sections(doc)]
    assert not missing, f"{name}: no {', '.join(missing)} section"
    references = doc.split("References")[1].split("Examples")[0]
    assert "Bajracharya" in references and "§" in references, name


@pytest.mark.parametrize("name", API)
def test_each_example_runs_as_written(name):
    finder = doctest.DocTestFinder(recurse=False)
    (test,) = finder.find(API[name], name, globs={})
    assert test.examples, f"{name}: its Examples section has no example"
    runner = doctest.DocTestRunner(optionflags=doctest.NORMALIZE_WHITESPACE | doctest.ELLIPSIS)
    output: list[str] = []
    result = runner.run(test, out=output.append)
    assert result.failed == 0, "".join(output)
