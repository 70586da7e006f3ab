"""Joint vectors of the 5-DOF arm: their count and the one check of their shape.

The bottom of ``arm/``: ``dh``, ``inverse`` and ``sag`` all take joint angles through
``as_joints``, and none of them imports another to get it (no import circle in ``arm/``).
"""

from __future__ import annotations

import numpy as np

from epec_ground.base.errors import InputError

N_JOINTS = 5


def as_joints(joints_rad) -> np.ndarray:
    """Joint angles as a float array of shape (5,) or (N, 5), finite; ``InputError`` else."""
    q = np.asarray(joints_rad, dtype=float)
    if q.ndim not in (1, 2) or q.shape[-1] != N_JOINTS:
        raise InputError(f"joint angles must have shape (5,) or (N, 5), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise InputError("joint angles contain non-finite values")
    return q
