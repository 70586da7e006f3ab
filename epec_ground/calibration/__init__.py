"""In-situ calibration of the arm and the stereo cameras from the mission history (SPEC §8;
paper §6 future work). A map of the package, in the order a calibration is made and used:

Making one (``epec-calibrate``)
    :mod:`~epec_ground.calibration.observations`  the fit's input: every accepted ring
        detection of the history, as arrays, and the nominal cameras they were measured with
    :mod:`~epec_ground.calibration.error_model`  the parameters of paper Table II's error
        families (arm, cameras, sag) as one vector, with their priors
    :mod:`~epec_ground.calibration.camera_change`  small changes of a CAHV-family camera (also
        the simulator's perturbed cameras)
    :mod:`~epec_ground.calibration.fit`  the bundle adjustment, identifiability, leave-one-sol-
        out validation and the model inadequacy
    :mod:`~epec_ground.calibration.file_format`  the digest-protected ``epec-calibration/1``
        file: what a calibration is
    :mod:`~epec_ground.calibration.nominal_digests`  digests of the nominal models a
        calibration belongs to
    :mod:`~epec_ground.calibration.run`  one calibration end to end (its page is drawn by
        :mod:`epec_ground.report.calibration`)

Using one (``epec-correct --calibration``, ``epec-review``, ``epec-trend --calibration``)
    :mod:`~epec_ground.calibration.selection`  which calibration applies to a sol: verified,
        recorded in the history, older than the sol; its age and provenance warnings
    :mod:`~epec_ground.calibration.calibrated`  the calibrated arm and cameras: the target
        carried into them, the calibrated prediction and its fusion with a fresh correction
    :mod:`~epec_ground.calibration.correction`  a calibrated command's correction, its checks
        (consistency, vicinity against the calibration's residuals), as correct and review
        both compute it
    :mod:`~epec_ground.calibration.drift`  the fresh detections' residual against the
        calibration per sol (its picture: :mod:`epec_ground.report.plots`)
"""
