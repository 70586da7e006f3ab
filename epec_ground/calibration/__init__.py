"""In-situ calibration of the arm and the stereo cameras from the mission history (SPEC §8;
paper §6 future work): the error model (:mod:`~epec_ground.calibration.model`), the shared
camera-change maths (:mod:`~epec_ground.calibration.camera`)."""
