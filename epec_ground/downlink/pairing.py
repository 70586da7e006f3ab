"""Stereo pairs from a sol's products (SPEC §3): left and right eyes of one camera, taken
together, with the arm in one configuration.

Two products pair when they come from the same vehicle, sol and camera, are a LEFT and a
RIGHT eye, their spacecraft clocks differ by at most ``pairing.max_clock_difference_s`` and
their IDD motion counters agree (the arm did not move between them). Nothing is guessed:
a product that could pair with two others, a second copy of one eye at the same clock, or a
product with no partner is reported as a :class:`~epec_ground.downlink.product.Problem`
naming the file and the reason.
"""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from epec_ground.config import PairingConfig
from epec_ground.downlink.product import Problem, Product


@dataclass(frozen=True, eq=False)
class StereoPair:
    """The left and right eye of one camera, imaging the arm in one configuration."""

    left: Product
    right: Product

    @property
    def vehicle(self) -> str:
        return self.left.vehicle

    @property
    def sol(self) -> int:
        return int(self.left.sol)

    @property
    def camera(self) -> str:
        return self.left.camera

    @property
    def sclk_s(self) -> float:
        """The left eye's spacecraft clock (s)."""
        return float(self.left.sclk_s)

    @property
    def product_ids(self) -> tuple[str, str]:
        """(left product id, right product id)."""
        return (self.left.product_id, self.right.product_id)

    @property
    def joints_rad(self) -> np.ndarray | None:
        """IDD encoder angles (5,) of the imaged configuration: the left label's, else the
        right's; None when neither label has IDD state."""
        return self.left.joints_rad if self.left.joints_rad is not None else self.right.joints_rad

    @property
    def gravity(self) -> np.ndarray | None:
        """Unit gravity vector in the rover frame from the labels (None when absent)."""
        return self.left.gravity if self.left.gravity is not None else self.right.gravity

    @property
    def paths(self) -> tuple[str, str]:
        return (self.left.path, self.right.path)

    def __repr__(self) -> str:
        return f"StereoPair({self.left.product_id}, {self.right.product_id})"


def _name(product: Product) -> str:
    return Path(product.path).name


def pair_products(products: Iterable[Product],
                  config: PairingConfig) -> tuple[list[StereoPair], list[Problem]]:
    """Pair left and right eyes (SPEC §3); everything that does not pair is reported.

    Parameters
    ----------
    products : the products of one downlink (any order).
    config : ``EpecConfig.pairing`` (``max_clock_difference_s``).

    Returns
    -------
    pairs : stereo pairs ordered by clock, then camera.
    problems : one ``Problem(path, reason)`` per product that is a duplicate or has no
        unambiguous partner.

    A left and a right pair only when each is the other's only candidate within the clock
    window among products of the same vehicle, sol, camera and IDD motion counter.
    """
    max_dt_s = float(config.max_clock_difference_s)
    problems: list[Problem] = []

    # 1. The same eye twice at the same clock is a duplicate: keep the first by file name.
    unique: list[Product] = []
    first_of: dict[tuple, Product] = {}
    for p in sorted(products, key=lambda p: (str(p.path), p.product_id)):
        key = (p.vehicle, int(p.sol), p.camera, p.eye, round(float(p.sclk_s), 3))
        if key in first_of:
            problems.append(Problem(
                str(p.path), f"duplicate {p.camera} {p.eye} image at sclk {p.sclk_s:.3f} s "
                f"(same as {_name(first_of[key])}); not used"))
            continue
        first_of[key] = p
        unique.append(p)

    # 2. Candidates: same vehicle, sol, camera; opposite eyes; clocks close enough.
    groups: dict[tuple, dict[str, list[Product]]] = defaultdict(lambda: {"LEFT": [], "RIGHT": []})
    for p in unique:
        groups[(p.vehicle, int(p.sol), p.camera)][p.eye].append(p)

    pairs: list[StereoPair] = []
    for key in sorted(groups):
        lefts, rights = groups[key]["LEFT"], groups[key]["RIGHT"]
        in_window = {
            id(l): [r for r in rights if abs(float(l.sclk_s) - float(r.sclk_s)) <= max_dt_s]
            for l in lefts
        }
        in_window_r = {
            id(r): [l for l in lefts if abs(float(l.sclk_s) - float(r.sclk_s)) <= max_dt_s]
            for r in rights
        }
        paired: set[int] = set()
        for l in lefts:
            cands = in_window[id(l)]
            if len(cands) != 1 or len(in_window_r[id(cands[0])]) != 1:
                continue
            r = cands[0]
            if l.idd_motion_counter != r.idd_motion_counter:
                continue
            pairs.append(StereoPair(l, r))
            paired.update((id(l), id(r)))
        for p in lefts + rights:
            if id(p) in paired:
                continue
            problems.append(Problem(str(p.path), _unpaired_reason(
                p, in_window[id(p)] if p.eye == "LEFT" else in_window_r[id(p)], max_dt_s)))
    pairs.sort(key=lambda s: (s.sclk_s, s.camera, s.product_ids))
    problems.sort(key=lambda q: q.path)
    return pairs, problems


def _unpaired_reason(p: Product, candidates: list[Product], max_dt_s: float) -> str:
    other = "RIGHT" if p.eye == "LEFT" else "LEFT"
    if not candidates:
        return (f"unpaired: no {p.camera} {other} image of {p.vehicle} sol {p.sol} within "
                f"{max_dt_s:g} s of sclk {p.sclk_s:.3f} s")
    if len(candidates) > 1:
        names = ", ".join(sorted(_name(c) for c in candidates))
        return f"unpaired: ambiguous, several {other} images within {max_dt_s:g} s ({names})"
    c = candidates[0]
    if c.idd_motion_counter != p.idd_motion_counter:
        return (f"unpaired: IDD motion counter {list(p.idd_motion_counter)} differs from "
                f"{list(c.idd_motion_counter)} in {_name(c)} (the arm moved between the eyes)")
    return f"unpaired: {_name(c)} could pair with another {p.eye} image too (ambiguous)"
