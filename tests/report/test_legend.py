"""The report's overlay legend names red only when a rejected detection is drawn."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from epec_ground.report.overlays import shows_rejected_detection


def _measurement(found_left, found_right, best_match_px=(10.0, 12.0)):
    def det(found):
        return SimpleNamespace(found=found, center_px=np.array(best_match_px))

    return SimpleNamespace(
        detection_left=det(found_left), detection_right=det(found_right),
        left_px=np.array(best_match_px) if found_left else None,
        right_px=np.array(best_match_px) if found_right else None)


def test_red_is_in_the_legend_only_when_drawn():
    """Every pair card said "rejected detection" in red, also where nothing was red."""
    assert not shows_rejected_detection(_measurement(True, True))
    assert shows_rejected_detection(_measurement(True, False))
    assert not shows_rejected_detection(_measurement(True, False, (np.nan, 1.0)))
    none_found = SimpleNamespace(detection_left=None, detection_right=None, left_px=None,
                                 right_px=None)
    assert not shows_rejected_detection(none_found)
