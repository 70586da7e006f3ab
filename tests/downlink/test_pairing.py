"""Stereo pairing (SPEC §3): pairs what belongs together, reports everything else."""

from __future__ import annotations

import numpy as np

from epec_ground.config import PairingConfig
from epec_ground.downlink.pairing import StereoPair, pair_products
from epec_ground.downlink.product import Product

CFG = PairingConfig()


def make_product(pid, eye, sclk_s, *, vehicle="MER1", sol=698, camera="FRONT_HAZCAM",
                 counter=(1, 2, 3, 4, 0), joints=(0.1, -0.5, 1.2, 0.3, 0.0)):
    return Product(
        path=f"/downlink/{pid}.IMG", sha256="0" * 64, product_id=pid, vehicle=vehicle,
        instrument=f"{camera}_{eye}", camera=camera, eye=eye, sol=sol, sclk_s=sclk_s,
        motion_counter=tuple(counter), camera_model=None,
        joints_rad=None if joints is None else np.array(joints), gravity=None,
        image_dn=np.zeros((4, 4), np.uint16))


def test_left_and_right_of_one_camera_pair_and_expose_the_pair_fields():
    left, right = make_product("L1", "LEFT", 100.0), make_product("R1", "RIGHT", 100.4)
    pairs, problems = pair_products([right, left], CFG)
    assert problems == []
    assert len(pairs) == 1 and isinstance(pairs[0], StereoPair)
    pair = pairs[0]
    assert pair.product_ids == ("L1", "R1")
    assert (pair.vehicle, pair.sol, pair.camera) == ("MER1", 698, "FRONT_HAZCAM")
    np.testing.assert_allclose(pair.joints_rad, [0.1, -0.5, 1.2, 0.3, 0.0])


def test_clock_difference_beyond_the_limit_leaves_both_unpaired():
    pairs, problems = pair_products(
        [make_product("L1", "LEFT", 100.0), make_product("R1", "RIGHT", 101.5)], CFG)
    assert pairs == []
    assert [p.path for p in problems] == ["/downlink/L1.IMG", "/downlink/R1.IMG"]
    assert all("unpaired" in p.reason and "within 1 s" in p.reason for p in problems)
    wide = pair_products([make_product("L1", "LEFT", 100.0),
                          make_product("R1", "RIGHT", 101.5)],
                         PairingConfig(max_clock_difference_s=2.0))[0]
    assert len(wide) == 1


def test_motion_counter_mismatch_means_the_arm_moved():
    pairs, problems = pair_products(
        [make_product("L1", "LEFT", 100.0, counter=(1, 2, 3, 4, 0)),
         make_product("R1", "RIGHT", 100.2, counter=(1, 2, 4, 4, 0))], CFG)
    assert pairs == [] and len(problems) == 2
    assert "motion counter" in problems[0].reason and "R1.IMG" in problems[0].reason


def test_different_vehicles_sols_and_cameras_never_pair():
    products = [make_product("L1", "LEFT", 100.0),
                make_product("R1", "RIGHT", 100.0, vehicle="MER2"),
                make_product("R2", "RIGHT", 100.0, sol=699),
                make_product("R3", "RIGHT", 100.0, camera="NAVCAM")]
    pairs, problems = pair_products(products, CFG)
    assert pairs == [] and len(problems) == 4


def test_ambiguous_partners_are_reported_not_guessed():
    products = [make_product("L1", "LEFT", 100.0), make_product("R1", "RIGHT", 100.3),
                make_product("R2", "RIGHT", 100.6)]
    pairs, problems = pair_products(products, CFG)
    assert pairs == []
    by_path = {p.path: p.reason for p in problems}
    assert "ambiguous" in by_path["/downlink/L1.IMG"]
    assert "R1.IMG" in by_path["/downlink/L1.IMG"] and "R2.IMG" in by_path["/downlink/L1.IMG"]
    assert len(problems) == 3


def test_a_duplicate_eye_at_the_same_clock_is_reported_and_the_first_file_kept():
    products = [make_product("L1", "LEFT", 100.0), make_product("L1b", "LEFT", 100.0),
                make_product("R1", "RIGHT", 100.1)]
    pairs, problems = pair_products(products, CFG)
    assert [p.product_ids for p in pairs] == [("L1", "R1")]
    assert len(problems) == 1 and problems[0].path == "/downlink/L1b.IMG"
    assert "duplicate" in problems[0].reason and "L1.IMG" in problems[0].reason


def test_several_pairs_in_one_sol_are_ordered_by_clock():
    products = [make_product(f"{e[0]}{k}", e, 100.0 + 30 * k + (0.2 if e == "RIGHT" else 0))
                for k in (2, 0, 1) for e in ("LEFT", "RIGHT")]
    pairs, problems = pair_products(products, CFG)
    assert problems == []
    assert [p.product_ids for p in pairs] == [("L0", "R0"), ("L1", "R1"), ("L2", "R2")]
