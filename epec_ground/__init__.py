"""EPEC Ground: End-effector Position Error Compensation for a rover arm, run on the ground.

Algorithm: Bajracharya, Diaz-Calderon, Robinson, Powell, "Target Tracking, Approach, and
Camera Handoff for Automated Instrument Placement" / EPEC, J. Field Robotics 24(5), 2007.
"""

from importlib.metadata import PackageNotFoundError, version

try:
    __version__ = version("epec-ground")
except PackageNotFoundError:  # running from a source tree without an install
    __version__ = "0.0.0+source"
