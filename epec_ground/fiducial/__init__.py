"""Sub-pixel detection of the Mössbauer contact ring (paper §3.2, eq. 1-3).

``ring_template`` projects the ring's edges through the camera model (eq. 1-2),
``detect_ring`` searches the shift maximizing the edge score (eq. 3) coarse-to-fine and
rejects false matches with the metrics of ``metrics``; ``tune`` finds their thresholds.
"""

from pathlib import Path as _Path

from camera_models.numba_cache import clear_stale_caches
from epec_ground.fiducial.detect import Detection, detect_ring, pose_through_pixel
from epec_ground.fiducial.template import RingTemplate, predicted_center_px, ring_template

# numba loads a compiled function's cache at its first call: this runs before any is
# loaded (``numba_cache``: a change in another file of the package leaves stale code)
clear_stale_caches(_Path(__file__).parent)



def warm_up() -> None:
    """Compile every compiled function of the detector (or load it from numba's cache) with
    the types a detection passes, each module's beside its functions: ``make`` runs this
    once after installing, so that the first ``epec-correct`` does not spend its first
    half-minute compiling."""
    from camera_models import cahvore
    from epec_ground.fiducial import detect, edges, kernels, search, template

    for module in (kernels, edges, template, search, detect, cahvore):
        module.warm_up()


__all__ = ["Detection", "RingTemplate", "detect_ring", "pose_through_pixel",
           "predicted_center_px", "ring_template", "warm_up"]
