"""Review's ``placement_uncertainty`` check, re-derived from the observation's products.

The ring is detected again in the observation's own products (found through the history,
their sha256 as in the file) and propagated with this configuration's priors
(``epec_ground.uncertainty.command_uncertainty``); the radius must match the file and be
within ``checks.max_placement_p95_m``. A command from the calibration alone is re-derived
from the calibration file it names; one with nothing to re-derive from here is checked
against the file's own covariance.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from epec_ground.base.errors import EpecError, InputError
from epec_ground.checks import Check
from epec_ground.config import EpecConfig
from epec_ground.history import History
from epec_ground.review.history import recorded_observation
from epec_ground.uplink import UplinkDocument


def observation_products(doc: UplinkDocument, history: History | None):
    """The uplink's observation re-read from its products (the history's ``source_dir``,
    the file names and sha256 of ``provenance.inputs``): a ``StereoPair``, or a reason."""
    from epec_ground.archive import active
    from epec_ground.downlink.pairing import StereoPair
    from epec_ground.downlink.scan import read_product
    from epec_ground.review.history import is_product_input, missing_reason, provenance_files

    if history is None:
        return None, "no history given to find the observation's products"
    record = recorded_observation(doc, history)
    if record is None:
        return None, "the history does not hold the uplink's observation"
    products = []
    for path, sha256 in provenance_files(doc, record, is_product_input):
        if active().sha256(path) != sha256:        # hashed once per review run
            return None, missing_reason("product", doc, record, path, sha256)
        try:
            product = read_product(path)
        except EpecError as exc:
            return None, f"product {path} unreadable ({exc.reason})"
        if product.sha256 != sha256:
            return None, f"product {path} is not the one the uplink was made from (sha256)"
        products.append(product)
    if len(products) != 2:
        return None, "the uplink names no stereo pair among its inputs"
    left, right = sorted(products, key=lambda p: p.eye != "LEFT")
    return StereoPair(left, right), ""


def _from_file_covariance(doc: UplinkDocument, arm: Any, config: EpecConfig,
                          history: History | None, judged: str) -> Check:
    """Nothing to re-derive from here: the file's covariance must agree with its radius."""
    from epec_ground.checks import check_placement_uncertainty, placement_limit_m
    from epec_ground.uncertainty import radial_quantile

    stated = float(doc.uncertainty.placement_p95_m)
    limit = placement_limit_m(config.checks, arm)
    why = ("no history given to re-derive it" if history is None else
           f"a {doc.correction.source} command has no observation of its own")
    radius = radial_quantile(doc.uncertainty.placement_cov_m2)
    agrees = math.isclose(radius, stated, rel_tol=1e-6, abs_tol=1e-9)
    check = check_placement_uncertainty(radius, config.checks, arm=arm)
    return Check(check.name, check.passed and agrees, radius, limit,
                 f"{judged}; from the file's covariance ({why})" if agrees
                 else f"the file states {stated * 1e3:.4g} mm, its covariance gives "
                      f"{radius * 1e3:.4g} mm")


def _rederived(doc: UplinkDocument, arm: Any, config: EpecConfig, pair: Any, alone: bool):
    """The command's ``PlacementUncertainty`` computed again: from ``pair`` (measured
    again, through the calibration the file names when it names one), or from that
    calibration alone. Raises ``EpecError``/``CameraModelError`` when it cannot be."""
    from types import SimpleNamespace

    from epec_ground.epec import measure
    from epec_ground.uncertainty import command_uncertainty

    command = SimpleNamespace(
        target_id=doc.target_id, tool=doc.tool, source=doc.correction.source,
        joints_rad=np.asarray(doc.command.joints_rad, dtype=float),
        designated_position_m=np.asarray(doc.designated_position_m, dtype=float),
        gravity=None if doc.command.gravity is None else np.asarray(doc.command.gravity))
    calibrated, measurement = None, None
    if doc.calibration is not None:     # the file it names, as epec-correct used it
        from epec_ground.calibration.correction import calibrated_models, measure_calibrated
        from epec_ground.calibration.file_format import read_calibration

        cal_file = read_calibration(doc.calibration.path, doc.vehicle)
        if cal_file.sha256 != doc.calibration.sha256:
            raise InputError("the calibration file is not the one the uplink names",
                             path=doc.calibration.path)
        cameras = (cal_file.nominal_cameras() if alone
                   else (pair.left.camera_model, pair.right.camera_model))
        calibrated = calibrated_models(cal_file, arm, *cameras)
        if not alone:
            measurement = measure_calibrated(cal_file, pair, arm, config)
    if alone:
        return command_uncertainty(command, arm=arm, left_model=None, right_model=None,
                                   priors=config.calibration, calibrated=calibrated)
    return command_uncertainty(command, arm=arm, left_model=pair.left.camera_model,
                               right_model=pair.right.camera_model,
                               measurement=measurement or measure(pair, arm, config),
                               priors=config.calibration, calibrated=calibrated)


def rederive_uncertainty(doc: UplinkDocument, arm: Any, config: EpecConfig,
                         history: History | None) -> Check:
    """The ``placement_uncertainty`` check re-derived from the observation's products
    (``epec_ground.uncertainty.command_uncertainty``, with this configuration's priors):
    fails when it cannot be re-derived, differs from what the file states, or exceeds
    ``checks.max_placement_p95_m`` (default: the vehicle's placement requirement); the
    detail shows the stated radius beside the limit and where that limit comes from. Only
    fresh commands carry an observation of their own;
    a command from the calibration alone is re-derived from the calibration file it names
    (its fitted covariance through its own nominal cameras); for the others (and without a
    history) the radius is checked against the file's own covariance."""
    from camera_models import CameraModelError
    from epec_ground.checks import (
        check_placement_uncertainty,
        placement_limit_m,
        placement_limit_source,
    )

    stated = float(doc.uncertainty.placement_p95_m)
    limit = placement_limit_m(config.checks, arm)
    judged = (f"stated {stated * 1e3:.4g} mm against "
              f"{'no limit' if limit is None else f'{limit * 1e3:.4g} mm'}, the "
              f"{placement_limit_source(config.checks, arm)}")
    alone = doc.correction.source == "calibration" and doc.calibration is not None
    if not alone and (history is None or doc.correction.source != "fresh"):
        return _from_file_covariance(doc, arm, config, history, judged)
    pair = None
    if not alone:
        pair, reason = observation_products(doc, history)
        if pair is None:
            return Check("placement_uncertainty", False, stated, limit,
                         f"not re-derived: {reason}")
    try:
        u = _rederived(doc, arm, config, pair, alone)
    except (EpecError, CameraModelError) as exc:
        return Check("placement_uncertainty", False, stated, limit, f"not re-derived: {exc}")
    check = check_placement_uncertainty(u.p95_m, config.checks, u.largest_term, arm=arm)
    if not math.isclose(u.p95_m, stated, rel_tol=1e-6, abs_tol=1e-9):
        return Check(check.name, False, u.p95_m, limit,
                     f"re-derived {u.p95_m * 1e3:.4g} mm, the file states {stated * 1e3:.4g} mm")
    detail = f"{judged}; largest term: {u.largest_term}" + (
        ", from the calibration alone" if alone else "")
    return Check(check.name, check.passed, check.value, check.limit, detail)


__all__ = ["observation_products", "rederive_uncertainty"]
