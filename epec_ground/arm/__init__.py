"""The arm model: DH chain, forward and inverse kinematics, gravity sag, vehicles.

``load_arm("MER1")`` is Opportunity's flight IDD calibration, ``"MER2"`` Spirit's, a path a
YAML arm (schema ``epec-arm/1``). See ``docs/internals.md`` for the contract.
"""

from epec_ground.arm.dh import (
    MARS_GRAVITY_MPS2,
    Arm,
    Pose,
    Tool,
    approach_azimuth_elevation,
    approach_from_azimuth_elevation,
)
from epec_ground.arm.vehicles import MER_VEHICLES, load_arm, mer_arm

__all__ = [
    "MARS_GRAVITY_MPS2",
    "MER_VEHICLES",
    "Arm",
    "Pose",
    "Tool",
    "approach_azimuth_elevation",
    "approach_from_azimuth_elevation",
    "load_arm",
    "mer_arm",
]
