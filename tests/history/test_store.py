"""Mission history (SQLite and PostgreSQL, issue 25): idempotency, vicinity queries,
migrations, error reporting."""

from __future__ import annotations

import dataclasses
import sqlite3

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from epec_ground.base.errors import HistoryError
from epec_ground.history import (
    LATEST_VERSION,
    MIGRATIONS,
    History,
    ObservationRecord,
    UplinkRecord,
    VerificationRecord,
)
from tests.historydb import (
    admin_uri,
    backend_of,
    drop_postgres_history,
    new_postgres_history,
    raw_connection,
)

LOW_M, HIGH_M = np.array([0.5, -0.5, 0.0]), np.array([1.1, 0.5, 0.6])


def make_observation(vehicle, sol, index, kinematic_m, correction_m, status="accepted",
                     target_id=None):
    kinematic_m = tuple(float(c) for c in kinematic_m)
    correction = None if correction_m is None else tuple(float(c) for c in correction_m)
    vision = None if correction is None else tuple(np.subtract(kinematic_m, correction))
    return ObservationRecord(
        vehicle=vehicle, sol=sol, sclk_s=1.5e8 + index, left_product_id=f"L{sol:04d}_{index}",
        right_product_id=f"R{sol:04d}_{index}", target_id=target_id, status=status,
        reasons=() if status == "accepted" else ("ray_gap 0.01 (limit 0.003)",),
        joints_rad=(0.1, -0.2, 0.3, -0.4, 0.5), kinematic_position_m=kinematic_m,
        vision_position_m=vision, correction_m=correction, ray_gap_m=2e-4,
        left_px=(512.25, 300.5), right_px=(498.0, 301.75), score_left=0.91,
        score_right=0.88, contrast_left=120.0, contrast_right=-95.5, source_dir="/down/sol")


def make_uplink(sol, target_id="T1", digest_char="a", correction_m=(0.002, 0.0, 0.001)):
    return UplinkRecord(vehicle="MER1", sol=sol, target_id=target_id,
                        path=f"/out/MER1_sol{sol:04d}_{target_id}.yaml",
                        digest="sha256:" + digest_char * 64, tool="MB",
                        joints_rad=(0.1, -0.2, 0.3, -0.4, 0.5), position_m=(0.9, 0.0, 0.2),
                        approach=(0.0, 0.0, 1.0), designated_position_m=(0.898, 0.0, 0.199),
                        correction_m=correction_m, source="fresh")


def fill(history, rng, vehicles=("MER1", "MER2"), sols=8, per_sol=25):
    for vehicle in vehicles:
        for sol in range(sols):
            kin = rng.uniform(LOW_M, HIGH_M, size=(per_sol, 3))
            corr = rng.normal(0.0, 0.004, size=(per_sol, 3))
            status = rng.choice(["accepted", "accepted", "accepted", "rejected"], size=per_sol)
            history.record_sol(vehicle, sol, [
                make_observation(vehicle, sol, i, kin[i], corr[i], str(status[i]))
                for i in range(per_sol)])


@pytest.fixture(scope="module")
def filled_histories(tmp_path_factory):
    """``get(kind)``: an SQLite history with the R*Tree ("rtree") or the grid index ("grid"),
    or a PostgreSQL one ("postgresql"), each with the same seeded content (made once)."""
    out, databases = {}, []

    def get(kind):
        if kind not in out:
            if kind == "postgresql":
                location = new_postgres_history("filled")
                databases.append(location)
                history = History.open(location)
            else:
                location = tmp_path_factory.mktemp(kind) / "history.sqlite"
                history = History.open(location, spatial_index=kind)
            fill(history, np.random.default_rng(7))
            out[kind] = history
        return out[kind]

    yield get
    for history in out.values():
        history.close()
    for location in databases:
        drop_postgres_history(location)


@pytest.fixture(scope="module", params=["rtree", "grid", "postgresql"])
def filled(request, filled_histories):
    if request.param == "postgresql":
        admin_uri()          # skipped, saying why, without a server
    return filled_histories(request.param)


def test_observation_round_trip(history_uri):
    record = make_observation("MER1", 698, 0, (0.9, -0.1, 0.25), (0.002, -0.001, 0.0005))
    with History.open(history_uri) as history:
        history.record_sol("MER1", 698, [record])
        assert history.observations() == [record]
        assert history.version == LATEST_VERSION


def test_record_sol_is_idempotent_and_replaces(history_uri):
    rng = np.random.default_rng(3)
    kin = rng.uniform(LOW_M, HIGH_M, size=(10, 3))
    batch = [make_observation("MER1", 5, i, kin[i], (0.001, 0.0, 0.0)) for i in range(10)]
    with History.open(history_uri) as history:
        for _ in range(3):
            history.record_sol("MER1", 5, batch, uplinks=[make_uplink(5)], verifications=[
                VerificationRecord("MER1", 5, "T1", None, (0.9, 0.0, 0.2), (0.9, 0.0, 0.2005),
                                   (0.0, 0.0, -0.0005), 0.0005)])
        assert history.counts() == {"observations": 10, "uplinks": 1, "approvals": 0,
                                    "verifications": 1}
        # A rerun that now rejects pair 0 replaces it and drops it from the vicinity index.
        rejected = make_observation("MER1", 5, 0, kin[0], (0.001, 0.0, 0.0), "rejected")
        history.record_sol("MER1", 5, [rejected])
        assert history.counts()["observations"] == 10
        assert history.observations()[0].status == "rejected"
        near = history.corrections_near("MER1", kin[0], 1e-9)
        assert [n.left_product_id for n in near] == []


def test_record_sol_is_one_transaction(history_uri):
    good = make_observation("MER1", 5, 0, (0.9, 0.0, 0.2), (0.001, 0.0, 0.0))
    wrong_sol = make_observation("MER1", 6, 1, (0.9, 0.0, 0.2), (0.001, 0.0, 0.0))
    with History.open(history_uri) as history:
        with pytest.raises(HistoryError, match="not MER1 sol 5"):
            history.record_sol("MER1", 5, [good, wrong_sol])
        with pytest.raises(HistoryError):
            history.record_sol("MER1", 5, [good],
                               uplinks=[dataclasses.replace(make_uplink(5), joints_rad=(1.0,))])
        assert history.counts()["observations"] == 0 and history.counts()["uplinks"] == 0


def brute_force(history, vehicle, point, radius, before_sol, exclude):
    out = []
    for o in history.observations(vehicle=vehicle):
        if o.status != "accepted" or o.correction_m is None:
            continue
        if before_sol is not None and o.sol >= before_sol:
            continue
        if o.left_product_id in exclude or o.right_product_id in exclude:
            continue
        d = float(np.linalg.norm(np.subtract(o.kinematic_position_m, point)))
        if d <= radius:
            out.append((d, o.left_product_id, o.correction_m))
    return sorted(out)


@settings(max_examples=60, deadline=None)
@given(point=st.tuples(st.floats(0.4, 1.2), st.floats(-0.6, 0.6), st.floats(-0.1, 0.7)),
       radius=st.floats(0.0, 0.35), before_sol=st.one_of(st.none(), st.integers(0, 9)),
       vehicle=st.sampled_from(["MER1", "MER2"]), n_exclude=st.integers(0, 3))
def test_vicinity_matches_brute_force(filled, point, radius, before_sol, vehicle, n_exclude):
    exclude = {f"L{s:04d}_{i}" for s, i in zip(range(n_exclude), range(0, 9, 3))}
    expected = brute_force(filled, vehicle, point, radius, before_sol, exclude)
    for history in (filled,):
        got = history.corrections_near(vehicle, point, radius, before_sol=before_sol,
                                       exclude_product_ids=exclude)
        assert [n.left_product_id for n in got] == [e[1] for e in expected]
        assert [n.correction_m for n in got] == [e[2] for e in expected]
        np.testing.assert_allclose([n.distance_m for n in got], [e[0] for e in expected],
                                   atol=1e-12)
        limited = history.corrections_near(vehicle, point, radius, before_sol=before_sol,
                                           exclude_product_ids=exclude, limit=3)
        assert [n.left_product_id for n in limited] == [e[1] for e in expected[:3]]


@settings(max_examples=25, deadline=None)
@given(points=st.lists(st.tuples(st.floats(0.4, 1.2), st.floats(-0.6, 0.6),
                                 st.floats(-0.1, 0.7)), min_size=0, max_size=12),
       radius=st.floats(0.0, 0.35), before_sol=st.one_of(st.none(), st.integers(0, 9)),
       limit=st.sampled_from([None, 1, 3, 64]))
def test_batched_vicinity_is_the_same_as_one_query_per_point(filled, points, radius,
                                                             before_sol, limit):
    """Issue 25: a sol's vicinity reads in a handful of statements give what one query per
    pair gives (the same neighbours, distances, order)."""
    queries = [(p, {f"L{i % 8:04d}_{i % 25}", f"R{(i + 1) % 8:04d}_{i % 5}"})
               for i, p in enumerate(points)]
    batched = filled.corrections_near_many("MER1", queries, radius, before_sol=before_sol,
                                           limit=limit)
    assert len(batched) == len(points)
    for (point, exclude), got in zip(queries, batched):
        one = filled.corrections_near("MER1", point, radius, before_sol=before_sol,
                                      exclude_product_ids=exclude, limit=limit)
        assert got == one


def test_filters_and_arrays(filled):
    history = filled
    observations = history.observations(vehicle="MER2", from_sol=2, to_sol=4)
    assert {o.sol for o in observations} == {2, 3, 4} and {o.vehicle for o in observations} == {
        "MER2"}
    arrays = history.correction_arrays(vehicle="MER2", from_sol=2, to_sol=4)
    accepted = [o for o in observations if o.status == "accepted"]
    assert len(arrays) == len(accepted)
    np.testing.assert_array_equal(arrays.correction_m, [o.correction_m for o in accepted])
    np.testing.assert_array_equal(arrays.vision_position_m,
                                  [o.vision_position_m for o in accepted])


def test_uplinks_and_approvals(history_uri):
    with History.open(history_uri) as history:
        first, second = make_uplink(10, digest_char="a"), make_uplink(12, digest_char="b")
        history.record_sol("MER1", 10, [], uplinks=[first])
        history.record_sol("MER1", 12, [], uplinks=[second])
        assert history.uplinks_for_target("MER1", "T1") == [first, second]
        assert history.last_approved("MER1", "T1") is None
        history.record_approval(first.digest, "ops", "2026-12-12T10:00:00Z", "/a.approval.yaml")
        history.record_approval(first.digest, "ops", "2026-12-12T10:00:00Z", "/a.approval.yaml")
        assert history.last_approved("MER1", "T1") == first
        assert len(history.approvals(first.digest)) == 1
        history.record_approval(second.digest, "ops", "2026-12-12T11:00:00Z", "/b.approval.yaml")
        assert history.last_approved("MER1", "T1") == second
        assert history.last_approved("MER1", "T1", exclude_digest=second.digest) == first
        assert history.uplink(second.digest) == second


def apply_migrations(path, upto):
    """A database as an older release left it: migrations 1..upto only."""
    conn = raw_connection(path)
    History._migrate(conn, path, "grid", migrations=MIGRATIONS[:upto])
    return conn


def test_migrates_a_version_1_database(new_history):
    path = new_history("v1.sqlite")
    conn = apply_migrations(path, 1)
    assert History.schema_version(conn) == 1
    conn.execute(
        "INSERT INTO observations (vehicle, sol, left_product_id, right_product_id, status, "
        "reasons_json, joints_json, kin_x, kin_y, kin_z, vis_x, vis_y, vis_z, corr_x, corr_y, "
        "corr_z, source_dir, recorded_utc) VALUES ('MER1', 3, 'L', 'R', 'accepted', '[]', "
        "'[0,0,0,0,0]', 0.9, 0.1, 0.2, 0.898, 0.1, 0.2, 0.002, 0.0, 0.0, '/d', 'then')")
    conn.close()
    with History.open(path) as history:
        assert history.version == LATEST_VERSION == 7
        near = history.corrections_near("MER1", (0.9, 0.1, 0.21), 0.05)
        assert [(n.left_product_id, n.correction_m) for n in near] == [("L", (0.002, 0.0, 0.0))]
        old = history.observations("MER1")[0]   # a row from before migration 5
        assert (old.gravity, old.left_sigma_px, old.left_camera_sha256,
                old.right_serial_number) == (None, None, None, None)
    conn = raw_connection(path)
    versions = [r[0] for r in conn.execute("SELECT version FROM schema_version ORDER BY 1")]
    conn.close()
    assert versions == [1, 2, 3, 5, 6, 7]


def test_creates_from_version_0(new_history):
    path = new_history("empty.sqlite")
    raw_connection(path).close()
    absent = new_history("absent.sqlite")
    with History.open(path) as history:
        assert history.version == LATEST_VERSION
    with pytest.raises(HistoryError, match="no such history|no EPEC history") as err:
        History.open(absent, create=False)
    if backend_of(absent) == "postgresql":
        assert "--new-history" in str(err.value)
        assert History.exists(absent) is False and History.exists(path) is True


def test_newer_schema_is_refused(history_uri):
    path = history_uri
    History.open(path).close()
    conn = raw_connection(path)
    conn.execute("INSERT INTO schema_version VALUES (99, 'future', 'later')")
    conn.close()
    with pytest.raises(HistoryError, match="schema version 99 is newer") as err:
        History.open(path)
    assert str(path) in str(err.value) and "\n" not in str(err.value)


def test_corrupt_and_foreign_files(tmp_path):
    """SQLite's: a file that is not a database (PostgreSQL: test_foreign_database)."""
    corrupt = tmp_path / "corrupt.sqlite"
    corrupt.write_bytes(b"this is not sqlite at all\n" * 100)
    with pytest.raises(HistoryError, match="corrupt or not an SQLite database") as err:
        History.open(corrupt)
    assert str(corrupt) in str(err.value) and "\n" not in str(err.value)
    foreign = tmp_path / "foreign.sqlite"
    conn = sqlite3.connect(str(foreign))
    conn.execute("CREATE TABLE recipes (name TEXT)")
    conn.commit()
    conn.close()
    with pytest.raises(HistoryError, match="not an EPEC history"):
        History.open(foreign)


def test_foreign_database(new_history):
    """A database that holds other tables is not a history, and --new-history will not make
    it one (on both backends)."""
    path = new_history("foreign.sqlite")
    conn = raw_connection(path)
    conn.execute("CREATE TABLE recipes (name TEXT)")
    conn.close()
    with pytest.raises(HistoryError, match="not an EPEC history") as err:
        History.open(path)
    assert "\n" not in str(err.value)


def test_locked_database_reports_after_timeout(history_uri):
    path = history_uri
    History.open(path).close()
    holder = raw_connection(path)
    holder.execute("BEGIN EXCLUSIVE" if backend_of(path) == "sqlite" else "BEGIN IMMEDIATE")
    try:
        with History.open(path, timeout_s=0.05) as history:
            with pytest.raises(HistoryError, match="locked by another"):
                history.record_sol("MER1", 1, [make_observation("MER1", 1, 0, (0.9, 0, 0.2),
                                                                (0.001, 0, 0))])
    finally:
        holder.execute("ROLLBACK")
        holder.close()


def test_a_read_only_command_names_the_way_to_migrate(new_history):
    """A history an older release left (version 6) is opened read-only by verify, log,
    trend and review: they name ``epec-history migrate``, which applies migration 7."""
    from click.testing import CliRunner

    from epec_ground.cli.history import main as history_main

    path = new_history("v6.sqlite")
    apply_migrations(path, 5).close()          # versions 1, 2, 3, 5, 6
    with pytest.raises(HistoryError, match="epec-history migrate"):
        History.open(path, create=False, read_only=True)
    result = CliRunner().invoke(history_main, ["migrate", "--history", str(path)])
    assert result.exit_code == 0, result.output
    assert f"schema version {LATEST_VERSION}, the latest" in result.output
    with History.open(path, create=False, read_only=True) as history:
        assert history.version == LATEST_VERSION == 7
