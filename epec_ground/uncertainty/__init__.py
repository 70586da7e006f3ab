"""Uncertainty of a command: how far from the target the instrument will probably land.

Pure maths on arrays and models (no files). Each source of error is a 3x3 covariance in the
rover frame (metres squared); the terms are summed into ``placement_cov_m2`` (SPEC §4), and
:func:`radial_quantile` gives its 95 % radius.

Map of the package, lowest first (each module imports only those above it):

``statement``
    :class:`UncertaintyError`, the terms (``detection``, ``locality``, ``calibration``),
    :class:`PlacementUncertainty` and :func:`combine` (the terms summed, or the second
    moment given the measured correction), the exact 95 % radius (:func:`radial_cdf`,
    :func:`radial_quantile`).
``detection`` (paper §3.2-§3.3, eq. 4)
    The detected centres' pixel covariances through the triangulation's exact Jacobian
    (``camera_models.triangulate_pixels(..., jacobian=True)``, the one home of "stereo
    pixels -> point", re-exported here: ``triangulation_jacobian``) into the vision
    position's covariance (:func:`vision_covariance`), inflated when the
    ray gap calls for it (:func:`gap_inflation`).
``locality`` (paper §4.2.3, Figure 9)
    The placement error as a function of the hardware parameters
    (:func:`placement_error_function`) and its Jacobian (:func:`locality_sensitivity`:
    exact camera columns, differences of the kinematics; ``differenced_sensitivity``:
    differences of the whole error), the parameter covariance (:func:`parameter_covariance`).
``evidence``
    What the measured correction tells: the statement given it (``given_correction``,
    :func:`condition_on_correction`) and the fused command's terms (``fused_terms``).
``sources``
    One named function per command source: ``fresh_uncertainty``, ``history_uncertainty``,
    ``calibration_alone_uncertainty``, ``fused_uncertainty``, from the records
    ``HardwareBelief`` (prior or calibration), ``CommandPose`` and ``StereoObservation``.
``command``
    :func:`command_uncertainty` (an ``epec.Command``'s source picks the statement),
    :func:`state_uncertainty` (the command with its statement and the
    ``placement_uncertainty`` check) and ``recorded_detection`` (a history record's pair).

This ``__init__`` re-exports the names other modules and the tests import.
"""

from camera_models import triangulation_jacobian
from epec_ground.uncertainty.command import command_uncertainty, state_uncertainty
from epec_ground.uncertainty.detection import (
    detection_cov_px2,
    gap_inflation,
    vision_covariance,
)
from epec_ground.uncertainty.evidence import condition_on_correction
from epec_ground.uncertainty.locality import (
    locality_sensitivity,
    parameter_covariance,
    placement_error_function,
)
from epec_ground.uncertainty.statement import (
    PlacementUncertainty,
    UncertaintyError,
    combine,
    radial_cdf,
    radial_quantile,
)

__all__ = [
    "PlacementUncertainty", "UncertaintyError", "combine", "command_uncertainty",
    "condition_on_correction", "detection_cov_px2", "gap_inflation", "locality_sensitivity",
    "parameter_covariance", "placement_error_function", "radial_cdf", "radial_quantile",
    "state_uncertainty", "triangulation_jacobian", "vision_covariance",
]
