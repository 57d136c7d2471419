"""services.store.crud on real databases: SQLite files and PostgreSQL (when reachable).

The schema comes from the Alembic migrations (``db.upgrade``), the sessions are plain
``sqlalchemy.orm.Session`` objects as the app uses them, and corruption is made with SQL
on the ``version_arrays`` rows, as a damaged disk or a careless hand would make it.
"""

from __future__ import annotations

import hashlib
import threading
from collections.abc import Iterator

import numpy as np
import pytest
from sqlalchemy import Engine, delete, event, func, select, update
from sqlalchemy.exc import IntegrityError
from sqlalchemy.orm import Session

from services.store import crud
from services.store.db import create_db_engine, upgrade
from services.store.models import Manifold, ManifoldVersion, VersionArray
from tests.services.store.helpers import synthetic_data


@pytest.fixture(scope="module")
def engine(backend_url: str) -> Iterator[Engine]:
    engine = create_db_engine(backend_url)
    upgrade(engine)
    yield engine
    engine.dispose()


@pytest.fixture
def db(engine: Engine) -> Engine:
    """The module's database, emptied before each test."""
    with engine.begin() as conn:
        for table in (VersionArray, ManifoldVersion, Manifold):
            conn.execute(delete(table))
    return engine


@pytest.fixture
def session(db: Engine) -> Iterator[Session]:
    with Session(db, expire_on_commit=False) as s:  # as the app's sessionmaker
        yield s


def new_version(*, task: str = "cap-turning", seed: int = 0, steps: int = 6) -> crud.NewVersion:
    """A version of 5 radii x ``steps`` samples; postures hold awkward float64 values."""
    X, Y, seq = synthetic_data(steps=steps, seed=seed)
    rng = np.random.default_rng(seed)
    Y = Y + rng.standard_normal(Y.shape) * 1e-3  # full 53-bit mantissas
    Y[0, :7] = [-0.0, 5e-324, np.nextafter(1.0, 2.0), 1.7976931348623157e308, -1e-300, 0.1, 1 / 3]
    return crud.NewVersion(
        task=task,
        method="paper",
        hyperparams={"max_iter": 0, "periodic": {"0": 1.0}, "kernel": "gaussian"},
        model_meta={"format": "mm-ukr", "n_components": 2, "manifold": {"method": "paper"}},
        metrics={"reconstruction_error": 0.01 * (seed + 1)},
        sequence_ids=[int(s) for s in seq],
        latent=X,
        postures=Y,
    )


def create(session: Session, name: str, **kw) -> ManifoldVersion:
    return crud.create_version(session, name=name, new=new_version(**kw))


def last_version(engine: Engine, name: str) -> int | None:
    with engine.connect() as conn:
        return conn.scalar(select(Manifold.last_version).where(Manifold.name == name))


def versions_of(engine: Engine, name: str) -> list[int]:
    with engine.connect() as conn:
        stmt = (
            select(ManifoldVersion.version)
            .join(Manifold)
            .where(Manifold.name == name)
            .order_by(ManifoldVersion.version)
        )
        return list(conn.scalars(stmt))


def count_rows(engine: Engine, table) -> int:
    with engine.connect() as conn:
        return int(conn.scalar(select(func.count()).select_from(table)))


def array_rows(engine: Engine, version_id: int) -> list[str]:
    with engine.connect() as conn:
        stmt = select(VersionArray.role).where(VersionArray.version_id == version_id)
        return sorted(conn.scalars(stmt))


def bits(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, dtype="<f8").view("<u8")


# --- create_version: numbering --------------------------------------------------------------
def test_versions_of_one_name_are_numbered_1_2_3(db, session) -> None:
    rows = [create(session, "cap", seed=i) for i in range(3)]
    assert [r.version for r in rows] == [1, 2, 3]
    assert len({r.id for r in rows}) == 3
    assert versions_of(db, "cap") == [1, 2, 3]
    assert last_version(db, "cap") == 3


def test_numbering_is_independent_per_name(db, session) -> None:
    assert create(session, "a").version == 1
    assert create(session, "a").version == 2
    assert create(session, "b").version == 1
    assert create(session, "a").version == 3
    assert create(session, "b").version == 2
    assert versions_of(db, "a") == [1, 2, 3] and versions_of(db, "b") == [1, 2]
    assert count_rows(db, Manifold) == 2


def test_a_deleted_number_is_never_reused(db, session) -> None:
    for _ in range(3):
        create(session, "cap")
    assert crud.delete_version(session, name="cap", version=3)  # the latest
    assert create(session, "cap").version == 4
    assert crud.delete_version(session, name="cap", version=2)  # one in the middle
    assert create(session, "cap").version == 5
    for v in (1, 4, 5):  # every version: the name stays, with its counter
        assert crud.delete_version(session, name="cap", version=v)
    assert versions_of(db, "cap") == [] and last_version(db, "cap") == 5
    assert create(session, "cap").version == 6


def test_create_version_stores_what_it_was_given(db, session) -> None:
    new = new_version(seed=4)
    row = crud.create_version(session, name="cap", new=new)
    with Session(db) as fresh:  # read back from the database, not the identity map
        got = crud.get_version(fresh, name="cap")
        assert got is not None and got.id == row.id
        assert (got.task, got.method) == (new.task, new.method)
        assert got.hyperparams == new.hyperparams
        assert got.model_meta == new.model_meta
        assert got.metrics == new.metrics
        assert got.sequence_ids == new.sequence_ids
        assert (got.n_samples, got.latent_dim, got.posture_dim) == (30, 2, 24)
        assert got.created_at is not None
        assert got.manifold.name == "cap"


def test_no_sequence_ids_are_stored_as_an_empty_list(session) -> None:
    new = new_version()
    new = crud.NewVersion(**{**new.__dict__, "sequence_ids": None})
    row = crud.create_version(session, name="cap", new=new)
    session.expire_all()
    assert crud.get_version(session, name="cap", version=row.version).sequence_ids == []


def test_concurrent_uploads_of_one_name_get_consecutive_numbers(db) -> None:
    n = 6
    barrier = threading.Barrier(n)
    numbers: list[int] = []
    errors: list[BaseException] = []
    lock = threading.Lock()

    def upload(seed: int) -> None:
        try:
            with Session(db, expire_on_commit=False) as s:
                barrier.wait(timeout=30)
                row = crud.create_version(s, name="race", new=new_version(seed=seed))
            with lock:
                numbers.append(row.version)
        except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
            errors.append(exc)

    threads = [threading.Thread(target=upload, args=(i,)) for i in range(n)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(timeout=60)
    assert not errors, errors
    assert sorted(numbers) == list(range(1, n + 1))
    assert versions_of(db, "race") == list(range(1, n + 1))
    assert count_rows(db, VersionArray) == 2 * n


# --- create_version: one transaction ----------------------------------------------------------
class Abort(BaseException):
    """Not an Exception (like a cancellation): the rollback must still happen."""


@pytest.mark.parametrize("exc_type", [RuntimeError, Abort])
@pytest.mark.parametrize("existing", [False, True], ids=["new-name", "existing-name"])
def test_a_failure_after_the_flush_leaves_nothing(db, session, exc_type, existing) -> None:
    if existing:
        create(session, "cap")
    before = {t: count_rows(db, t) for t in (Manifold, ManifoldVersion, VersionArray)}
    seen_in_transaction: list[int] = []

    def fail(s: Session) -> None:
        # The new version and its arrays are flushed: visible inside the transaction.
        stmt = select(func.count()).select_from(VersionArray)
        seen_in_transaction.append(int(s.execute(stmt).scalar()))
        raise exc_type("fails before the commit")

    event.listen(session, "before_commit", fail)
    try:
        with pytest.raises(exc_type, match="fails before the commit"):
            create(session, "cap", seed=7)
    finally:
        event.remove(session, "before_commit", fail)
    assert seen_in_transaction == [before[VersionArray] + 2]
    after = {t: count_rows(db, t) for t in (Manifold, ManifoldVersion, VersionArray)}
    assert after == before
    assert last_version(db, "cap") == (1 if existing else None)
    assert versions_of(db, "cap") == ([1] if existing else [])
    # The session is usable again and the number that failed is the next one.
    assert create(session, "cap").version == (2 if existing else 1)


def test_a_failing_flush_rolls_back_the_counter(db, session) -> None:
    create(session, "cap")
    broken = crud.NewVersion(**{**new_version().__dict__, "task": None})  # NOT NULL
    with pytest.raises(IntegrityError):
        crud.create_version(session, name="cap", new=broken)
    with pytest.raises(IntegrityError):
        crud.create_version(session, name="fresh", new=broken)
    assert last_version(db, "cap") == 1 and versions_of(db, "cap") == [1]
    assert last_version(db, "fresh") is None  # the manifold row went too
    assert count_rows(db, VersionArray) == 2
    assert create(session, "cap").version == 2


# --- reading ------------------------------------------------------------------------------
def test_get_version_latest_specific_and_missing(session) -> None:
    rows = [create(session, "cap", seed=i) for i in range(3)]
    create(session, "other")
    latest = crud.get_version(session, name="cap")
    assert latest is not None and latest.id == rows[2].id and latest.version == 3
    second = crud.get_version(session, name="cap", version=2)
    assert second is not None and second.id == rows[1].id
    assert second.metrics == {"reconstruction_error": pytest.approx(0.02)}
    assert crud.get_version(session, name="cap", version=4) is None
    assert crud.get_version(session, name="cap", version=0) is None
    assert crud.get_version(session, name="nope") is None
    assert crud.get_version(session, name="nope", version=1) is None
    assert crud.delete_version(session, name="cap", version=3)
    assert crud.get_version(session, name="cap", version=3) is None
    assert crud.get_version(session, name="cap").version == 2  # the latest that remains


def test_delete_version_takes_its_arrays(db, session) -> None:
    v1, v2 = create(session, "cap"), create(session, "cap")
    assert array_rows(db, v1.id) == array_rows(db, v2.id) == ["latent", "postures"]
    assert crud.delete_version(session, name="cap", version=1) is True
    assert array_rows(db, v1.id) == []  # the arrays went with the version
    assert array_rows(db, v2.id) == ["latent", "postures"]
    assert crud.delete_version(session, name="cap", version=1) is False
    assert crud.delete_version(session, name="cap", version=9) is False
    assert crud.delete_version(session, name="nope", version=1) is False
    assert versions_of(db, "cap") == [2]
    assert count_rows(db, VersionArray) == 2


def test_count_manifolds_counts_names_with_versions(session) -> None:
    assert crud.count_manifolds(session) == 0
    create(session, "a")
    create(session, "a")
    assert crud.count_manifolds(session) == 1
    create(session, "b")
    assert crud.count_manifolds(session) == 2
    assert crud.delete_version(session, name="a", version=1)
    assert crud.count_manifolds(session) == 2
    assert crud.delete_version(session, name="a", version=2)
    assert crud.count_manifolds(session) == 1  # a name without versions is not a manifold


@pytest.fixture
def catalogue(session) -> dict[str, list[int]]:
    """Five names; each one's latest version decides its task."""
    create(session, "alpha", task="turn")
    create(session, "alpha", task="grasp")  # latest: grasp
    create(session, "beta", task="turn")
    for _ in range(3):
        create(session, "gamma", task="turn")
    assert crud.delete_version(session, name="gamma", version=3)  # latest: v2
    create(session, "delta", task="grasp")
    create(session, "epsilon", task="turn")
    assert crud.delete_version(session, name="epsilon", version=1)  # no versions left
    for _ in range(11):  # numeric, not lexicographic, order of 1..11 (minus one)
        create(session, "zeta", task="turn")
    assert crud.delete_version(session, name="zeta", version=5)
    return {
        "alpha": [1, 2],
        "beta": [1],
        "delta": [1],
        "gamma": [1, 2],
        "zeta": [1, 2, 3, 4, 6, 7, 8, 9, 10, 11],
    }


def summarise(items: list[tuple[ManifoldVersion, list[int]]]) -> list[tuple[str, int, list[int]]]:
    return [(row.manifold.name, row.version, numbers) for row, numbers in items]


def test_list_latest_gives_each_names_latest_version(session, catalogue) -> None:
    items, total = crud.list_latest(session)
    assert total == 5
    assert summarise(items) == [(n, v[-1], v) for n, v in catalogue.items()]
    tasks = {row.manifold.name: row.task for row, _ in items}
    assert tasks == {
        "alpha": "grasp",
        "beta": "turn",
        "delta": "grasp",
        "gamma": "turn",
        "zeta": "turn",
    }


def test_list_latest_filters_on_the_latest_versions_task(session, catalogue) -> None:
    turn, total = crud.list_latest(session, task="turn")
    assert total == 3
    assert [row.manifold.name for row, _ in turn] == ["beta", "gamma", "zeta"]
    grasp, total = crud.list_latest(session, task="grasp")
    assert total == 2
    assert summarise(grasp) == [("alpha", 2, [1, 2]), ("delta", 1, [1])]
    assert crud.list_latest(session, task="nothing") == ([], 0)


def test_list_latest_pages(session, catalogue) -> None:
    everything = summarise(crud.list_latest(session)[0])
    page, total = crud.list_latest(session, offset=1, limit=2)
    assert total == 5 and summarise(page) == everything[1:3]
    one_by_one = []
    for offset in range(5):
        page, total = crud.list_latest(session, offset=offset, limit=1)
        assert total == 5 and len(page) == 1
        one_by_one += summarise(page)
    assert one_by_one == everything
    assert crud.list_latest(session, offset=5, limit=10) == ([], 5)
    page, total = crud.list_latest(session, task="turn", offset=2, limit=5)
    assert total == 3 and [row.manifold.name for row, _ in page] == ["zeta"]


def test_list_latest_of_an_empty_store(session) -> None:
    assert crud.list_latest(session) == ([], 0)
    assert crud.list_version_numbers(session, manifold_id=12345) == []


# --- arrays -------------------------------------------------------------------------------
def test_load_arrays_round_trips_bit_exact(db, session) -> None:
    new = new_version(seed=3)
    row = crud.create_version(session, name="cap", new=new)
    with Session(db) as fresh:
        stored = crud.load_arrays(fresh, row=crud.get_version(fresh, name="cap"))
    assert set(stored) == {"latent", "postures"}
    for role, sent in (("latent", new.latent), ("postures", new.postures)):
        got = stored[role]
        assert got.dtype == np.float64 and got.shape == sent.shape
        np.testing.assert_array_equal(bits(got), bits(sent))  # -0.0 and subnormals included
        assert not got.flags.writeable
    assert np.signbit(stored["postures"][0, 0])  # -0.0 stays negative
    assert stored["postures"][0, 1] == 5e-324
    assert row.n_samples == 30


def test_checksums_are_the_sha256_of_the_little_endian_bytes(session) -> None:
    new = new_version(seed=1)
    row = crud.create_version(session, name="cap", new=new)
    expected = {
        "latent": hashlib.sha256(new.latent.astype("<f8").tobytes()).hexdigest(),
        "postures": hashlib.sha256(new.postures.astype("<f8").tobytes()).hexdigest(),
    }
    assert crud.checksums(session, row=row) == expected
    other = create(session, "cap", seed=2)
    assert crud.checksums(session, row=other)["postures"] != expected["postures"]


def test_encode_decode_array() -> None:
    rng = np.random.default_rng(11)
    base = rng.standard_normal((7, 3))
    for given in (
        base,
        np.asfortranarray(base),
        base.astype(">f8"),  # big-endian in, little-endian stored
        base[::2],  # not contiguous
        base.astype(np.float32),
    ):
        row = crud.encode_array("latent", given)
        assert row.role == "latent" and row.dtype == "<f8"
        assert row.shape == list(given.shape)
        assert row.data == np.asarray(given, dtype="<f8").tobytes(order="C")
        assert row.sha256 == hashlib.sha256(row.data).hexdigest()
        got = crud.decode_array(row, where="here")
        assert got.dtype == np.float64 and not got.flags.writeable
        np.testing.assert_array_equal(bits(got), bits(given.astype(np.float64)))


def test_decode_array_refuses_altered_data_in_memory() -> None:
    row = crud.encode_array("postures", np.arange(6.0).reshape(2, 3))
    row.data = row.data[:-1] + bytes([row.data[-1] ^ 0x01])
    with pytest.raises(crud.CorruptArrayError, match=r"'postures' of here fails its SHA-256"):
        crud.decode_array(row, where="here")


def set_array(engine: Engine, version_id: int, role: str, **values) -> None:
    with engine.begin() as conn:
        result = conn.execute(
            update(VersionArray)
            .where(VersionArray.version_id == version_id, VersionArray.role == role)
            .values(**values)
        )
        assert result.rowcount == 1


def stored_bytes(engine: Engine, version_id: int, role: str) -> bytes:
    with engine.connect() as conn:
        stmt = select(VersionArray.data).where(
            VersionArray.version_id == version_id, VersionArray.role == role
        )
        return bytes(conn.scalar(stmt))


def load_fresh(engine: Engine, name: str, version: int) -> dict[str, np.ndarray]:
    with Session(engine) as fresh:
        return crud.load_arrays(fresh, row=crud.get_version(fresh, name=name, version=version))


@pytest.mark.parametrize("role", crud.ROLES)
def test_a_flipped_byte_is_detected(db, session, role) -> None:
    row = create(session, "cap")
    create(session, "cap", seed=1)
    data = bytearray(stored_bytes(db, row.id, role))
    data[len(data) // 2] ^= 0x40
    set_array(db, row.id, role, data=bytes(data))
    with pytest.raises(crud.CorruptArrayError) as info:
        load_fresh(db, "cap", 1)
    message = str(info.value)
    assert f"stored array {role!r} of manifold 'cap' version 1" in message
    assert "fails its SHA-256 checksum" in message
    np.testing.assert_array_equal(
        load_fresh(db, "cap", 2)[role], getattr(new_version(seed=1), role)
    )


def test_a_truncated_blob_is_detected(db, session) -> None:
    row = create(session, "cap")
    data = stored_bytes(db, row.id, "latent")[:-8]
    # Truncated with a matching checksum: only the size gives it away.
    set_array(db, row.id, "latent", data=data, sha256=hashlib.sha256(data).hexdigest())
    with pytest.raises(crud.CorruptArrayError, match=r"has 472 bytes, not the 480"):
        load_fresh(db, "cap", 1)


def test_a_shape_that_does_not_fit_the_blob_is_detected(db, session) -> None:
    row = create(session, "cap")
    set_array(db, row.id, "postures", shape=[31, 24])
    with pytest.raises(crud.CorruptArrayError, match=r"'postures' .* shape \(31, 24\) needs"):
        load_fresh(db, "cap", 1)


@pytest.mark.parametrize("role", crud.ROLES)
def test_a_missing_array_row_is_detected(db, session, role) -> None:
    row = create(session, "cap")
    with db.begin() as conn:
        conn.execute(
            delete(VersionArray).where(VersionArray.version_id == row.id, VersionArray.role == role)
        )
    with pytest.raises(crud.CorruptArrayError, match=rf"version 1 has no stored {role} array"):
        load_fresh(db, "cap", 1)


def test_a_shape_of_the_same_size_that_is_not_the_versions_is_detected(db, session) -> None:
    row = create(session, "cap")
    set_array(db, row.id, "latent", shape=[2, 30])  # 60 values either way
    with pytest.raises(crud.CorruptArrayError, match=r"'latent' .* shape \(2, 30\), not \(30, 2\)"):
        load_fresh(db, "cap", 1)


def test_a_dtype_other_than_little_endian_float64_is_detected(db, session) -> None:
    row = create(session, "cap")
    set_array(db, row.id, "postures", dtype=">f8")  # same size: would read byte-swapped values
    with pytest.raises(crud.CorruptArrayError, match=r"'postures' .* dtype '>f8', not '<f8'"):
        load_fresh(db, "cap", 1)


def test_decode_array_checks_the_expected_shape_in_memory() -> None:
    row = crud.encode_array("latent", np.arange(6.0).reshape(3, 2))
    assert crud.decode_array(row, where="here", expected=(3, 2)).shape == (3, 2)
    with pytest.raises(crud.CorruptArrayError, match=r"shape \(3, 2\), not \(2, 3\)"):
        crud.decode_array(row, where="here", expected=(2, 3))
