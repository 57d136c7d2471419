"""services.store.compute without FastAPI or a database: documents, operations, the cache.

The manifolds are real: both constructions of the shared ``small_dataset`` (``built``),
and plain UKRs of the store's synthetic data with 1, 2 and 3 latent dims.
"""

from __future__ import annotations

import copy
import json
import threading
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from services.store import compute
from shared.manifold import Manifold
from shared.messages.trainer import METHODS
from shared.ukr import UKR
from tests.services.store.helpers import make_model, synthetic_data


# --- models ---------------------------------------------------------------------------------
def fit(q: int, *, periodic: bool = False, sequence_ids: bool = True) -> UKR:
    """A plain UKR of the synthetic data with ``q`` latent dims (positions kept at their init)."""
    X, Y, seq = synthetic_data(steps=8)
    X0 = np.column_stack([X, np.cos(2 * np.pi * X[:, 0]) + 0.1 * X[:, 1]])[:, :q]
    ukr = UKR(n_components=q, init="given", max_iter=0, periodic={0: 1.0} if periodic else None)
    return ukr.fit(Y, X0=X0, sequence_ids=seq if sequence_ids else None)


@pytest.fixture(scope="module")
def ukrs() -> dict[str, UKR]:
    return {
        "1d": fit(1),
        "1d-periodic": fit(1, periodic=True),
        "2d-plain": fit(2, sequence_ids=False),
        "3d": fit(3),
    }


@pytest.fixture(scope="module")
def manifolds(built) -> dict[str, Manifold]:
    return {method: built[method].manifold for method in METHODS}


@pytest.fixture(scope="module")
def loaded(manifolds, ukrs) -> dict[str, compute.Loaded]:
    docs = {name: m.to_dict() for name, m in manifolds.items()}
    docs |= {name: u.to_dict() for name, u in ukrs.items()}
    return {name: compute.load_document(doc) for name, doc in docs.items()}


def invalid(exc: pytest.ExceptionInfo[compute.InvalidRequest]) -> tuple[str, tuple]:
    return str(exc.value), exc.value.loc


# --- load_document --------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_a_2d_document_loads_as_its_manifold(manifolds, method) -> None:
    built = manifolds[method]
    doc = built.to_dict()
    before = copy.deepcopy(doc)
    got = compute.load_document(doc)
    assert doc == before  # the document is not changed on the way
    assert isinstance(got.manifold, Manifold) and got.ukr is got.manifold.ukr
    assert got.manifold.conventions() == built.conventions() == doc["manifold"]
    assert got.manifold.method == method
    assert got.manifold.is_periodic is (method == "structured")
    np.testing.assert_array_equal(got.manifold.radius_knots_cm, built.radius_knots_cm)
    np.testing.assert_array_equal(got.manifold.radius_knots_latent, built.radius_knots_latent)
    np.testing.assert_array_equal(got.ukr.X_, built.ukr.X_)
    np.testing.assert_array_equal(got.ukr.Y_, built.ukr.Y_)
    assert compute.radius_range(got) == built.radius_range == (1.5, 3.0)


@pytest.mark.parametrize(("periodic", "method"), [(False, "paper"), (True, "structured")])
def test_a_plain_2d_document_gets_the_default_conventions(periodic, method) -> None:
    ukr = make_model(periodic=periodic)
    got = compute.load_document(ukr.to_dict())
    assert got.manifold is not None and got.manifold.method == method
    assert got.manifold.is_periodic is periodic
    assert got.manifold.radius_to_latent(2.25) == 2.25  # latent = cm
    assert compute.radius_range(got) == (1.5, 3.5)


@pytest.mark.parametrize("name", ["1d", "1d-periodic", "3d"])
def test_a_document_of_another_dimension_is_a_plain_ukr(ukrs, name) -> None:
    got = compute.load_document(ukrs[name].to_dict())
    assert got.manifold is None and isinstance(got.ukr, UKR)
    assert compute.latent_dim(got.ukr) == ukrs[name].n_components_
    assert compute.posture_dim(got.ukr) == 24
    assert compute.radius_range(got) is None
    np.testing.assert_array_equal(got.ukr.X_, ukrs[name].X_)


def _doc(kind: str) -> dict[str, Any]:
    return (make_model() if kind == "2d" else fit(1)).to_dict()


def _with(doc: dict[str, Any], path: tuple, value: Any) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    target = doc
    for key in path[:-1]:
        target = target[key]
    if value is KeyError:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return doc


BAD_DOCUMENTS = {
    "empty": ("1d", None, "not a mm-ukr model"),
    "no Y": ("1d", (("Y",), KeyError), "missing entries: ['Y']"),
    "X not 2-D": ("1d", (("X",), 5), "X must be a 2-D array"),
    "sequence ids not integers": ("1d", (("sequence_ids",), [0.5] * 40), "sequence_ids must be"),
    "params not an object": ("1d", (("params",), [1]), "params must be an object"),
    "bad kernel": ("1d", (("params", "kernel"), "bogus"), "invalid params"),
    "wrong n_components": ("2d", (("n_components",), 3), "do not match n_components=3"),
    "2-D params not an object": ("2d", (("params",), [1]), "a dict with 'params'"),
    "conventions not an object": ("2d", (("manifold",), 5), "'manifold' must be an object"),
    "conventions too new": ("2d", (("manifold", "version"), 9), "version 9 is too new"),
    "time on dim 1": ("2d", (("manifold", "time", "dim"), 1), "time must be latent dim 0"),
    "no time axis": ("2d", (("manifold", "time"), KeyError), "malformed 'manifold' entry"),
    "decreasing knots": (
        "2d",
        (("manifold", "parameters", 0, "knots"), [3.0, 1.0]),
        "strictly increasing",
    ),
}


@pytest.mark.parametrize("case", list(BAD_DOCUMENTS))
def test_a_bad_document_is_an_invalid_request_at_the_model(case) -> None:
    kind, change, expected = BAD_DOCUMENTS[case]
    if change is None:
        doc: dict[str, Any] = {}
    else:
        base = _doc(kind)
        if kind == "2d":
            base["manifold"] = Manifold.from_ukr(make_model(), method="paper").conventions()
        doc = _with(base, *change)
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.load_document(doc)
    message, loc = invalid(exc)
    assert loc == ("body", "model") and exc.value.field == "body.model"
    assert message.startswith("model: ") and expected in message


# --- parse_model_document -------------------------------------------------------------------
def test_parse_model_document_keeps_what_the_store_stores(manifolds) -> None:
    built = manifolds["structured"]
    doc = built.to_dict()
    parsed = compute.parse_model_document(doc, max_samples=len(doc["X"]))
    np.testing.assert_array_equal(parsed.latent, built.ukr.X_)
    np.testing.assert_array_equal(parsed.postures, built.ukr.Y_)
    assert parsed.latent.dtype == parsed.postures.dtype == np.float64
    assert parsed.sequence_ids == doc["sequence_ids"]
    assert all(type(s) is int for s in parsed.sequence_ids)
    assert parsed.hyperparams == doc["params"]
    assert set(parsed.meta) == set(doc) - {"X", "Y", "sequence_ids", "params"}
    assert parsed.meta["manifold"] == built.conventions()
    assert parsed.loaded.manifold.conventions() == built.conventions()


def test_parse_model_document_without_sequence_ids(ukrs) -> None:
    parsed = compute.parse_model_document(ukrs["2d-plain"].to_dict(), max_samples=1000)
    assert parsed.sequence_ids is None


def _rows(doc: dict[str, Any], key: str, index: int, row: list[float]) -> dict[str, Any]:
    doc = copy.deepcopy(doc)
    doc[key][index] = row
    return doc


@pytest.fixture(scope="module")
def paper_doc(manifolds) -> dict[str, Any]:
    return manifolds["paper"].to_dict()


def test_parse_refuses_mismatched_rows(paper_doc) -> None:
    n = len(paper_doc["X"])
    doc = dict(paper_doc, X=paper_doc["X"][:-1])
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.parse_model_document(doc, max_samples=10**6)
    assert str(exc.value) == f"model.X has {n - 1} points but model.Y has {n}: they must match"
    assert exc.value.loc[0] == "body"


@pytest.mark.parametrize(
    ("key", "row", "expected"),
    [
        ("X", [0.5], "model.X: every latent point must have the same dimension"),
        ("X", [0.5, 2.0, 1.0], "model.X: every latent point must have the same dimension"),
        ("Y", [0.1] * 23, "model.Y: every posture must have the same dimension"),
    ],
)
def test_parse_refuses_ragged_rows(paper_doc, key, row, expected) -> None:
    with pytest.raises(compute.InvalidRequest, match=expected):
        compute.parse_model_document(_rows(paper_doc, key, 7, row), max_samples=10**6)


def test_parse_refuses_too_many_samples(paper_doc) -> None:
    n = len(paper_doc["X"])
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.parse_model_document(paper_doc, max_samples=n - 1)
    assert str(exc.value) == f"model has {n} samples; this store accepts {n - 1}"
    assert compute.parse_model_document(paper_doc, max_samples=n).latent.shape == (n, 2)


@pytest.mark.parametrize("delta", [-1, 1])
def test_parse_refuses_sequence_ids_of_another_length(paper_doc, delta) -> None:
    n = len(paper_doc["X"])
    ids = (paper_doc["sequence_ids"] + [0])[: n + delta]
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.parse_model_document(dict(paper_doc, sequence_ids=ids), max_samples=10**6)
    assert str(exc.value) == (
        f"model.sequence_ids has {n + delta} entries but there are {n} samples"
    )


@pytest.mark.parametrize(
    ("key", "value"), [("X", float("nan")), ("Y", float("inf")), ("Y", float("-inf"))]
)
def test_parse_refuses_non_finite_values(paper_doc, key, value) -> None:
    row = list(paper_doc[key][3])
    row[1] = value
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.parse_model_document(_rows(paper_doc, key, 3, row), max_samples=10**6)
    assert f"{key} contains NaN or infinite values" in str(exc.value)
    assert exc.value.loc == ("body", "model")


# --- document / rebuild ---------------------------------------------------------------------
def stored(doc: dict[str, Any]) -> dict[str, Any]:
    """What the store keeps of an upload, arrays read-only as crud.load_arrays gives them."""
    parsed = compute.parse_model_document(doc, max_samples=10**6)
    latent, postures = parsed.latent.copy(), parsed.postures.copy()
    latent.setflags(write=False)
    postures.setflags(write=False)
    return {
        "meta": json.loads(json.dumps(parsed.meta)),  # through the JSON columns
        "hyperparams": json.loads(json.dumps(parsed.hyperparams)),
        "latent": latent,
        "postures": postures,
        "sequence_ids": parsed.sequence_ids,
    }


@pytest.fixture(scope="module")
def documents(manifolds, ukrs) -> dict[str, dict[str, Any]]:
    return {n: m.to_dict() for n, m in manifolds.items()} | {
        n: u.to_dict() for n, u in ukrs.items()
    }


@pytest.mark.parametrize("name", [*METHODS, "1d", "1d-periodic", "2d-plain", "3d"])
def test_document_gives_back_the_upload_exactly(documents, name) -> None:
    doc = documents[name]
    again = compute.document(**stored(doc))
    assert again == doc
    assert json.loads(json.dumps(again, allow_nan=False)) == doc


def test_no_sequence_ids_are_null_in_the_document(documents) -> None:
    kept = stored(documents["2d-plain"])
    assert compute.document(**kept)["sequence_ids"] is None
    assert compute.document(**(kept | {"sequence_ids": []}))["sequence_ids"] is None  # as stored


@pytest.mark.parametrize("name", [*METHODS, "1d", "1d-periodic", "3d"])
def test_rebuild_gives_the_same_model(documents, loaded, name) -> None:
    original = loaded[name]
    again = compute.rebuild(**stored(documents[name]))
    q = compute.latent_dim(original.ukr)
    lo, hi = compute.latent_extent(original.ukr)
    grid = np.random.default_rng(2).uniform(lo - 0.1, hi + 0.1, size=(50, q))
    np.testing.assert_array_equal(
        again.ukr.inverse_transform(grid), original.ukr.inverse_transform(grid)
    )
    assert (again.manifold is None) is (original.manifold is None)
    if original.manifold is not None:
        assert again.manifold.conventions() == original.manifold.conventions()
        phase, radius = np.meshgrid(np.linspace(0, 1, 7), np.linspace(1.2, 3.3, 5))
        np.testing.assert_array_equal(
            again.manifold.evaluate(phase, radius), original.manifold.evaluate(phase, radius)
        )


# --- evaluate / project ---------------------------------------------------------------------
@pytest.mark.parametrize("name", [*METHODS, "1d", "3d"])
def test_evaluate_is_the_ukrs_mapping(loaded, name) -> None:
    model = loaded[name]
    lo, hi = compute.latent_extent(model.ukr)
    points = np.random.default_rng(4).uniform(lo, hi, size=(9, len(lo)))
    postures = compute.evaluate(model, points.tolist())
    assert postures.shape == (9, 24) and np.all(np.isfinite(postures))
    np.testing.assert_array_equal(postures, model.ukr.inverse_transform(points))


@pytest.mark.parametrize("name", [*METHODS, "1d", "3d"])
def test_project_is_the_ukrs_projection(loaded, name) -> None:
    model = loaded[name]
    Y = np.asarray(model.ukr.Y_)[::40] + 0.01
    latent, residuals = compute.project(model, Y.tolist())
    q = compute.latent_dim(model.ukr)
    assert latent.shape == (len(Y), q) and residuals.shape == (len(Y),)
    assert np.all(np.isfinite(latent)) and np.all(np.isfinite(residuals))
    X, r = model.ukr.transform(Y, return_residuals=True)
    np.testing.assert_array_equal(latent, X)
    np.testing.assert_array_equal(residuals, r)
    # the residual is the distance to the posture at the projected point
    back = compute.evaluate(model, latent.tolist())
    np.testing.assert_allclose(np.linalg.norm(back - Y, axis=1), residuals, rtol=1e-9)


def test_project_one_posture(loaded) -> None:
    model = loaded["paper"]
    latent, residuals = compute.project(model, [model.ukr.Y_[5].tolist()])
    assert latent.shape == (1, 2) and residuals.shape == (1,)


@pytest.mark.parametrize(
    ("name", "rows", "index", "message"),
    [
        ("paper", [[0.1, 2.0], [0.2, 2.0], [0.3, 2.0, 1.0]], 2, "latent[2] has 3 values"),
        ("paper", [[0.1, 2.0], [0.2], [0.3]], 1, "latent[1] has 1 values"),
        ("1d", [[0.1], [0.2, 0.3]], 1, "latent[1] has 2 values"),
        ("3d", [[0.1, 2.0]], 0, "latent[0] has 2 values"),
    ],
)
def test_evaluate_names_the_row_that_does_not_fit(loaded, name, rows, index, message) -> None:
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.evaluate(loaded[name], rows)
    q = compute.latent_dim(loaded[name].ukr)
    assert str(exc.value) == f"{message}; this manifold's latent dimension is {q}"
    assert exc.value.loc == ("body", "latent", index)
    assert exc.value.field == f"body.latent.{index}"


@pytest.mark.parametrize(("index", "width"), [(0, 23), (3, 25), (1, 1)])
def test_project_names_the_row_that_does_not_fit(loaded, index, width) -> None:
    rows = [[0.1] * 24 for _ in range(4)]
    rows[index] = [0.1] * width
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.project(loaded["structured"], rows)
    assert str(exc.value) == (
        f"postures[{index}] has {width} values; this manifold's posture dimension is 24"
    )
    assert exc.value.loc == ("body", "postures", index)


# --- trajectory -----------------------------------------------------------------------------
@pytest.mark.parametrize("method", METHODS)
def test_a_2d_trajectory_needs_a_radius(loaded, method) -> None:
    with pytest.raises(compute.InvalidRequest, match="radius is required") as exc:
        compute.trajectory(loaded[method], radius=None, steps=10)
    assert exc.value.loc == ("query", "radius")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("radius", [1.5 - 1e-3, 3.0 + 1e-3, -2.0, 30.0])
def test_a_2d_trajectory_radius_must_be_within_the_training_radii(loaded, method, radius) -> None:
    with pytest.raises(compute.InvalidRequest) as exc:
        compute.trajectory(loaded[method], radius=radius, steps=10)
    assert str(exc.value) == (f"radius {radius} cm is outside the manifold's radii [1.5, 3] cm")
    assert exc.value.loc == ("query", "radius")


@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("radius", [1.5, 1.5 - 5e-10, 2.2, 3.0, 3.0 + 5e-10])
def test_a_2d_trajectory_at_a_radius(loaded, method, radius) -> None:
    model = loaded[method]
    manifold = model.manifold
    steps = 12
    sweep = compute.trajectory(model, radius=radius, steps=steps)
    if manifold.is_periodic:  # one period: the next step is phase 0 again
        expected_phase = np.arange(steps) / steps
    else:  # 0 % .. 100 % inclusive
        expected_phase = np.linspace(0.0, 1.0, steps)
    np.testing.assert_array_equal(sweep.phase, expected_phase)
    np.testing.assert_array_equal(sweep.latent, manifold.to_latent(expected_phase, radius))
    np.testing.assert_array_equal(sweep.latent[:, 1], manifold.radius_to_latent(radius))
    np.testing.assert_allclose(
        sweep.latent[:, 0], manifold.phase_origin + manifold.phase_span * expected_phase
    )
    assert sweep.postures.shape == (steps, 24) and np.all(np.isfinite(sweep.postures))
    np.testing.assert_array_equal(sweep.postures, model.ukr.inverse_transform(sweep.latent))
    np.testing.assert_array_equal(sweep.postures, manifold.evaluate(expected_phase, radius))


def test_periodic_and_bounded_trajectories_end_differently(loaded) -> None:
    periodic = loaded["structured"].manifold
    sweep = compute.trajectory(loaded["structured"], radius=2.0, steps=8)
    assert sweep.phase[-1] == 7 / 8  # 100 % is 0 % again: not repeated
    np.testing.assert_allclose(periodic.evaluate(1.0, 2.0), sweep.postures[0], atol=1e-12)
    bounded = compute.trajectory(loaded["paper"], radius=2.0, steps=8)
    assert bounded.phase[-1] == 1.0
    manifold = loaded["paper"].manifold
    assert bounded.latent[-1, 0] == pytest.approx(manifold.phase_origin + manifold.phase_span)


@pytest.mark.parametrize("name", ["1d", "1d-periodic"])
def test_a_1d_trajectory_refuses_a_radius(loaded, name) -> None:
    with pytest.raises(compute.InvalidRequest, match="1-D latent space.*omit radius") as exc:
        compute.trajectory(loaded[name], radius=2.0, steps=10)
    assert exc.value.loc == ("query", "radius")


def test_a_bounded_1d_trajectory_covers_the_latent_extent(loaded) -> None:
    model = loaded["1d"]
    lo, hi = compute.latent_extent(model.ukr)
    sweep = compute.trajectory(model, radius=None, steps=9)
    np.testing.assert_array_equal(sweep.phase, np.linspace(0.0, 1.0, 9))
    assert sweep.latent.shape == (9, 1)
    assert sweep.latent[0, 0] == lo[0] and sweep.latent[-1, 0] == pytest.approx(hi[0])
    np.testing.assert_array_equal(sweep.postures, model.ukr.inverse_transform(sweep.latent))


def test_a_periodic_1d_trajectory_covers_one_period(loaded) -> None:
    model = loaded["1d-periodic"]
    assert compute.time_period(model.ukr) == 1.0
    sweep = compute.trajectory(model, radius=None, steps=10)
    np.testing.assert_array_equal(sweep.phase, np.arange(10) / 10)
    np.testing.assert_array_equal(sweep.latent[:, 0], sweep.phase * 1.0)
    np.testing.assert_array_equal(sweep.postures, model.ukr.inverse_transform(sweep.latent))
    assert np.all(np.isfinite(sweep.postures))


@pytest.mark.parametrize("radius", [None, 2.0])
def test_a_3d_trajectory_is_unsupported(loaded, radius) -> None:
    with pytest.raises(compute.Unsupported, match="this one has 3 dims"):
        compute.trajectory(loaded["3d"], radius=radius, steps=10)
    assert not issubclass(compute.Unsupported, compute.InvalidRequest)  # 409, not 422


# --- model facts ----------------------------------------------------------------------------
def test_latent_extent(loaded, ukrs) -> None:
    lo, hi = compute.latent_extent(loaded["paper"].ukr)
    X = loaded["paper"].ukr.X_
    np.testing.assert_array_equal(lo, X.min(axis=0))
    np.testing.assert_array_equal(hi, X.max(axis=0))
    lo, hi = compute.latent_extent(loaded["structured"].ukr)
    assert (lo[0], hi[0]) == (0.0, 1.0)  # a periodic dim spans its period
    X = loaded["structured"].ukr.X_
    assert (lo[1], hi[1]) == (X[:, 1].min(), X[:, 1].max())
    X3 = ukrs["3d"].X_
    assert [a.tolist() for a in compute.latent_extent(ukrs["3d"])] == [
        X3.min(axis=0).tolist(),
        X3.max(axis=0).tolist(),
    ]
    bare = SimpleNamespace(X_=np.array([[0.0, 5.0], [2.0, -1.0], [1.0, 3.0]]))
    lo, hi = compute.latent_extent(bare)  # no recorded extent: the points' own
    assert lo.tolist() == [0.0, -1.0] and hi.tolist() == [2.0, 5.0]


@pytest.mark.parametrize(
    ("periodic", "expected"),
    [(None, None), ({}, None), ({0: 1.0}, 1.0), ({"0": 2.5}, 2.5), ({0: 4}, 4.0), ({1: 3.0}, None)],
)
def test_time_period(periodic, expected) -> None:
    assert compute.time_period(SimpleNamespace(periodic=periodic)) == expected


def test_time_period_of_real_models(loaded) -> None:
    assert compute.time_period(loaded["structured"].ukr) == 1.0
    assert compute.time_period(loaded["paper"].ukr) is None
    assert compute.time_period(loaded["1d-periodic"].ukr) == 1.0


@pytest.mark.parametrize("method", METHODS)
def test_grid_radii_are_the_training_radii_and_the_ones_between(
    manifolds, small_dataset, method
) -> None:
    radii = small_dataset.radii
    assert radii == [1.5, 2.0, 2.5, 3.0]
    got = compute.grid_radii(manifolds[method])
    np.testing.assert_allclose(got, [1.5, 1.75, 2.0, 2.25, 2.5, 2.75, 3.0], rtol=0, atol=1e-6)
    assert np.all(np.diff(got) > 0)


def test_grid_radii_of_many_training_radii_are_evenly_spaced(manifolds) -> None:
    got = compute.grid_radii(manifolds["paper"], max_training_radii=3)
    np.testing.assert_allclose(got, np.linspace(1.5, 3.0, 9))
    five = Manifold.from_ukr(make_model(), method="paper")  # 1.5 .. 3.5 cm in 0.5 steps
    assert len(compute.grid_radii(five)) == 9
    np.testing.assert_allclose(compute.grid_radii(five)[::2], [1.5, 2.0, 2.5, 3.0, 3.5])
    np.testing.assert_allclose(
        compute.grid_radii(five, max_training_radii=4), np.linspace(1.5, 3.5, 9)
    )


# --- LRUCache -------------------------------------------------------------------------------
class Builds:
    """A build function per key that counts its calls."""

    def __init__(self) -> None:
        self.calls: list[Any] = []

    def __call__(self, key: Any):
        def build() -> object:
            self.calls.append(key)
            return SimpleNamespace(key=key)

        return build


def test_the_cache_holds_at_most_size_values() -> None:
    cache, builds = compute.LRUCache(3), Builds()
    values = {k: cache.get_or_build(k, builds(k)) for k in "abcde"}
    assert len(cache) == 3 and builds.calls == list("abcde")
    for k in "cde":  # the newest three are kept: the same objects, not rebuilt
        assert cache.get_or_build(k, builds(k)) is values[k]
    assert builds.calls == list("abcde")
    assert cache.get_or_build("a", builds("a")) is not values["a"]  # evicted: built again
    assert builds.calls == [*"abcde", "a"] and len(cache) == 3


def test_the_cache_evicts_the_least_recently_used() -> None:
    cache, builds = compute.LRUCache(3), Builds()
    for k in "abc":
        cache.get_or_build(k, builds(k))
    cache.get_or_build("a", builds("a"))  # a is now the most recent; b the least
    cache.get_or_build("d", builds("d"))  # evicts b
    assert builds.calls == list("abcd")
    for k in "acd":  # hits, in this order: a is now the least recent
        cache.get_or_build(k, builds(k))
    assert builds.calls == list("abcd")
    cache.get_or_build("b", builds("b"))  # b was evicted: built again, evicting a
    for k in "cdb":
        cache.get_or_build(k, builds(k))
    assert builds.calls == [*"abcd", "b"]
    cache.get_or_build("a", builds("a"))
    assert builds.calls == [*"abcd", "b", "a"]


def test_evict_removes_the_matching_keys_only() -> None:
    cache, builds = compute.LRUCache(10), Builds()
    keys = [("cap", 1), ("cap", 2), ("lid", 1)]
    kept = {k: cache.get_or_build(k, builds(k)) for k in keys}
    cache.evict(lambda k: k[0] == "cap")
    assert len(cache) == 1
    assert cache.get_or_build(("lid", 1), builds(("lid", 1))) is kept[("lid", 1)]
    cache.get_or_build(("cap", 2), builds(("cap", 2)))
    assert builds.calls == [*keys, ("cap", 2)]
    cache.evict(lambda k: False)
    assert len(cache) == 2


def test_a_failed_build_is_not_cached() -> None:
    cache = compute.LRUCache(2)

    def broken() -> object:
        raise RuntimeError("cannot build")

    with pytest.raises(RuntimeError, match="cannot build"):
        cache.get_or_build("k", broken)
    assert len(cache) == 0
    assert cache.get_or_build("k", lambda: "value") == "value"
    assert cache.get_or_build("k", broken) == "value"


class WatchedLock:
    """A lock that says how many threads have come to wait for it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self._cond = threading.Condition()
        self.arrived = 0

    def __enter__(self) -> WatchedLock:
        with self._cond:
            self.arrived += 1
            self._cond.notify_all()
        self._lock.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self._lock.release()

    def wait_for(self, n: int, timeout: float) -> bool:
        with self._cond:
            return self._cond.wait_for(lambda: self.arrived >= n, timeout=timeout)


def test_concurrent_callers_for_one_key_build_once() -> None:
    cache = compute.LRUCache(4)
    # The cache makes one lock per key being built; watch it to know that every
    # caller has arrived while the first build is still running.
    watched = WatchedLock()
    cache._building["k"] = watched
    started, release = threading.Event(), threading.Event()
    calls: list[int] = []
    results: list[object] = []
    errors: list[BaseException] = []

    def build() -> object:
        calls.append(1)
        started.set()
        assert release.wait(timeout=30)
        return object()

    def caller() -> None:
        try:
            results.append(cache.get_or_build("k", build))
        except BaseException as exc:  # noqa: BLE001 - checked below
            errors.append(exc)

    threads = [threading.Thread(target=caller) for _ in range(8)]
    threads[0].start()
    assert started.wait(timeout=30)  # the first caller is building
    for t in threads[1:]:
        t.start()
    assert watched.wait_for(8, timeout=30)  # the other seven wait for the same key
    assert len(calls) == 1 and not results
    release.set()
    for t in threads:
        t.join(timeout=30)
    assert not errors
    assert len(calls) == 1
    assert len(results) == 8 and all(r is results[0] for r in results)
    assert len(cache) == 1


def test_a_build_does_not_hold_up_other_keys() -> None:
    cache = compute.LRUCache(4)
    started, release = threading.Event(), threading.Event()

    def slow() -> str:
        started.set()
        assert release.wait(timeout=30)
        return "slow"

    thread = threading.Thread(target=lambda: cache.get_or_build("slow", slow))
    thread.start()
    try:
        assert started.wait(timeout=30)
        done = threading.Event()
        other = threading.Thread(target=lambda: (cache.get_or_build("fast", lambda: 1), done.set()))
        other.start()
        assert done.wait(timeout=30)  # while "slow" is still being built
        assert thread.is_alive() and cache.get_or_build("fast", lambda: 2) == 1
    finally:
        release.set()
        thread.join(timeout=30)
    assert cache.get_or_build("slow", lambda: "again") == "slow"
