"""Every endpoint over real HTTP (uvicorn), against SQLite and PostgreSQL (when reachable)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from sqlalchemy import create_engine, text

from shared.ukr import UKR
from tests.services.store.helpers import TOKEN, LiveStore, make_document, make_model, upload_body


@pytest.fixture(scope="module")
def writer(store: LiveStore):
    with store.client(TOKEN) as c:
        yield c


@pytest.fixture(scope="module")
def reader(store: LiveStore):
    with store.client() as c:
        yield c


@pytest.fixture(scope="module")
def cap(writer) -> dict:
    """A manifold 'cap' with two versions (v2 periodic in time)."""
    r1 = writer.post("/manifolds", json=upload_body("cap", make_document(), method="paper"))
    r2 = writer.post(
        "/manifolds",
        json=upload_body("cap", make_document(periodic=True), method="structured"),
    )
    assert r1.status_code == 201, r1.text
    assert r2.status_code == 201, r2.text
    return {"v1": r1.json(), "v2": r2.json()}


def test_healthz(reader) -> None:
    r = reader.get("/healthz")
    assert r.status_code == 200
    assert r.json()["status"] == "ok"
    assert r.json()["bus"] == "disabled"


def test_upload_numbers_versions(cap) -> None:
    assert cap["v1"]["name"] == "cap" and cap["v1"]["version"] == 1
    assert cap["v2"]["version"] == 2 and cap["v2"]["method"] == "structured"
    assert cap["v1"]["created_at"].endswith(("+00:00", "Z"))


def test_list_paged_and_filtered(writer, reader, cap) -> None:
    for name, task in (("list-a", "cap-turning"), ("list-b", "other-task")):
        assert (
            writer.post(
                "/manifolds", json=upload_body(name, make_document(), task=task)
            ).status_code
            == 201
        )
    page = reader.get("/manifolds", params={"limit": 2}).json()
    assert page["total"] >= 3 and len(page["items"]) == 2 and page["limit"] == 2
    names = [i["name"] for i in page["items"]]
    assert names == sorted(names)
    rest = reader.get("/manifolds", params={"offset": 2, "limit": 500}).json()
    assert not {i["name"] for i in rest["items"]} & set(names)
    other = reader.get("/manifolds", params={"task": "other-task"}).json()
    assert [i["name"] for i in other["items"]] == ["list-b"]
    capitem = next(
        i
        for i in reader.get("/manifolds", params={"limit": 500}).json()["items"]
        if i["name"] == "cap"
    )
    assert capitem["version"] == 2 and capitem["versions"] == [1, 2]
    assert reader.get("/manifolds", params={"limit": 0}).status_code == 422


def test_get_latest_and_version(reader, cap) -> None:
    latest = reader.get("/manifolds/cap").json()
    assert latest["version"] == 2 and latest["periodic"] is True
    v1 = reader.get("/manifolds/cap", params={"version": 1}).json()
    assert v1["version"] == 1 and v1["periodic"] is False
    doc = make_document()
    np.testing.assert_array_equal(np.array(v1["latent"]), np.array(doc["X"]))
    np.testing.assert_array_equal(np.array(v1["postures"]), np.array(doc["Y"]))
    assert v1["sequence_ids"] == doc["sequence_ids"]
    assert v1["hyperparams"]["n_components"] == 2
    assert v1["radius_range_cm"] == [1.5, 3.5]
    assert set(v1["checksums"]) == {"latent", "postures"}
    assert v1["metrics"] == {"reconstruction_error": 0.01}
    slim = reader.get("/manifolds/cap", params={"arrays": "false"}).json()
    assert slim["latent"] is None and slim["postures"] is None


def test_get_model_file(reader, cap) -> None:
    r = reader.get(
        "/manifolds/cap", params={"version": 1}, headers={"Accept": "application/octet-stream"}
    )
    assert r.status_code == 200
    assert r.headers["content-type"] == "application/octet-stream"
    model = UKR.from_bytes(r.content)
    local = make_model()
    Xq = np.array([[0.2, 2.25], [0.7, 3.1]])
    np.testing.assert_allclose(model.inverse_transform(Xq), local.inverse_transform(Xq))
    # JSON stays the default for browsers and */*.
    assert (
        reader.get("/manifolds/cap", headers={"Accept": "*/*"})
        .headers["content-type"]
        .startswith("application/json")
    )


def test_unknown_names_and_versions_are_404(reader) -> None:
    for path in (
        "/manifolds/nope",
        "/manifolds/nope/trajectory?radius=2",
        "/manifolds/nope/figures/latent.png",
        "/manifolds/nope/figures/grid.png",
        "/manifolds/cap?version=99",
    ):
        r = reader.get(path)
        assert r.status_code == 404, path
        assert "detail" in r.json()
    assert reader.post("/manifolds/nope/evaluate", json={"latent": [[0.1, 2.0]]}).status_code == 404
    assert (
        reader.post("/manifolds/nope/project", json={"postures": [[0.0] * 24]}).status_code == 404
    )
    assert reader.get("/manifolds/bad%20name").status_code == 422


def test_evaluate(reader, cap) -> None:
    Xq = [[0.1, 2.0], [0.55, 3.25], [0.9, 1.5]]
    r = reader.post("/manifolds/cap/evaluate", params={"version": 1}, json={"latent": Xq})
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["version"] == 1
    np.testing.assert_allclose(body["postures"], make_model().inverse_transform(np.array(Xq)))


@pytest.mark.parametrize(
    "payload",
    [
        b'{"latent": [[NaN, 2.0]]}',
        b'{"latent": [[Infinity, 2.0]]}',
        b'{"latent": [[true, 2.0]]}',
        b'{"latent": [["0.5", 2.0]]}',
        b'{"latent": []}',
        b'{"latent": [[0.1, 2.0]], "extra": 1}',
        b'{"latent": [[0.1, 2.0, 3.0]]}',
        b'{"latent": [[0.1]]}',
        b'{"latent": [[1e300, 2.0]]}',
        b'{"latent": [[0.1, 2.0]',
        b"[]",
    ],
)
def test_evaluate_rejects_bad_input(reader, cap, payload: bytes) -> None:
    r = reader.post(
        "/manifolds/cap/evaluate", content=payload, headers={"Content-Type": "application/json"}
    )
    assert r.status_code == 422, r.text
    assert isinstance(r.json()["detail"], list)


def test_too_many_points(reader, cap) -> None:
    r = reader.post("/manifolds/cap/evaluate", json={"latent": [[0.1, 2.0]] * 10_001})
    assert r.status_code == 422


def test_project(reader, cap) -> None:
    local = make_model()
    Y = np.asarray(local.Y_)[[3, 20, 50]]
    r = reader.post("/manifolds/cap/project", params={"version": 1}, json={"postures": Y.tolist()})
    assert r.status_code == 200, r.text
    body = r.json()
    X, res = local.transform(Y, return_residuals=True)
    np.testing.assert_allclose(body["latent"], X)
    np.testing.assert_allclose(body["residuals"], res)
    assert len(body["residuals"]) == 3
    bad = reader.post("/manifolds/cap/project", json={"postures": [[0.0] * 23]})
    assert bad.status_code == 422
    assert "posture dimension is 24" in bad.json()["detail"][0]["msg"]
    nan = reader.post(
        "/manifolds/cap/project",
        content=json.dumps({"postures": [[0.0] * 24]}).replace("0.0]", "NaN]").encode(),
        headers={"Content-Type": "application/json"},
    )
    assert nan.status_code == 422


def test_trajectory(reader, cap) -> None:
    r = reader.get("/manifolds/cap/trajectory", params={"radius": 2.25, "steps": 11, "version": 1})
    assert r.status_code == 200, r.text
    body = r.json()
    assert len(body["postures"]) == 11 and len(body["postures"][0]) == 24
    assert body["phase"][0] == 0.0 and body["phase"][-1] == 1.0
    assert all(p[1] == 2.25 for p in body["latent"])
    np.testing.assert_allclose(body["time"], np.linspace(0.0, 0.9375, 11))
    periodic = reader.get("/manifolds/cap/trajectory", params={"radius": 2.25, "steps": 4}).json()
    assert periodic["periodic"] is True and periodic["phase"] == [0.0, 0.25, 0.5, 0.75]
    for params in (
        {"radius": 9.0},
        {},
        {"radius": "nan"},
        {"radius": 2.0, "steps": 1},
        {"radius": 2.0, "steps": 10**6},
    ):
        assert reader.get("/manifolds/cap/trajectory", params=params).status_code == 422, params


def test_latent_figure(reader, cap) -> None:
    r = reader.get("/manifolds/cap/figures/latent.png")
    assert r.status_code == 200
    assert r.headers["content-type"] == "image/png"
    assert r.content.startswith(b"\x89PNG")


@pytest.mark.slow
# Rendering does not touch the database: once, on SQLite (not per backend).
@pytest.mark.parametrize("backend_url", ["sqlite"], indirect=True)
def test_grid_figure(store: LiveStore, reader, cap) -> None:
    r = reader.get("/manifolds/cap/figures/grid.png", params={"version": 1}, timeout=120)
    # Headless rendering works on these machines (EGL); a 503 here is a failure.
    assert r.status_code == 200, r.text
    assert r.content.startswith(b"\x89PNG")
    import io

    from PIL import Image

    image = Image.open(io.BytesIO(r.content))
    # 11 time columns x 9 radii rows (5 trained + 4 intermediate) of 200 x 150 cells.
    assert image.size[0] >= 11 * 200 and image.size[1] >= 9 * 150


def test_index_page(reader, cap) -> None:
    r = reader.get("/")
    assert r.status_code == 200
    assert r.headers["content-type"].startswith("text/html")
    assert "cap" in r.text and "latent.png" in r.text and "reconstruction_error" in r.text


def test_openapi_and_docs(reader) -> None:
    spec = reader.get("/openapi.json").json()
    assert "/manifolds/{name}/evaluate" in spec["paths"]
    assert "bearerAuth" in json.dumps(spec) or "HTTPBearer" in json.dumps(spec)
    assert reader.get("/docs").status_code == 200


def test_writes_need_the_token(store: LiveStore, reader, cap) -> None:
    body = upload_body("auth", make_document())
    assert reader.post("/manifolds", json=body).status_code == 401
    with store.client("wrong") as bad:
        r = bad.post("/manifolds", json=body)
        assert r.status_code == 401
        assert r.headers["www-authenticate"].startswith("Bearer")
        assert bad.delete("/manifolds/cap/versions/1").status_code == 401
    assert reader.delete("/manifolds/cap/versions/1").status_code == 401
    assert reader.get("/manifolds/cap").status_code == 200  # reads are open


def test_upload_rejects_bad_models(writer) -> None:
    doc = make_document()
    cases = {
        "mismatched X/Y": {**doc, "Y": doc["Y"][:-1]},
        "ragged X": {**doc, "X": [doc["X"][0][:1], *doc["X"][1:]]},
        "wrong format": {**doc, "format": "other"},
        "unknown key": {**doc, "surprise": 1},
        "bad params": {**doc, "params": {**doc["params"], "kernel": "nope"}},
        "extent mismatch": {**doc, "latent_min": [5.0, 5.0]},
    }
    for what, bad in cases.items():
        r = writer.post("/manifolds", json=upload_body("bad", bad))
        assert r.status_code == 422, (what, r.text)
    r = writer.post(
        "/manifolds",
        content=json.dumps(upload_body("bad", doc)).replace("0.0,", "NaN,", 1).encode(),
        headers={"Content-Type": "application/json"},
    )
    assert r.status_code == 422
    assert writer.post("/manifolds", json=upload_body("bad/name", doc)).status_code == 422
    assert writer.get("/manifolds/bad").status_code == 404  # nothing half-stored


def test_delete_version(writer, reader) -> None:
    for _ in range(2):
        assert (
            writer.post("/manifolds", json=upload_body("gone", make_document())).status_code == 201
        )
    r = writer.delete("/manifolds/gone/versions/2")
    assert r.status_code == 200 and r.json() == {"name": "gone", "version": 2, "deleted": True}
    assert reader.get("/manifolds/gone", params={"version": 2}).status_code == 404
    assert reader.get("/manifolds/gone").json()["version"] == 1
    assert writer.delete("/manifolds/gone/versions/2").status_code == 404
    assert writer.delete("/manifolds/nope/versions/1").status_code == 404
    # Numbers are never reused: the next upload is v3.
    assert (
        writer.post("/manifolds", json=upload_body("gone", make_document())).json()["version"] == 3
    )
    writer.delete("/manifolds/gone/versions/1")
    writer.delete("/manifolds/gone/versions/3")
    assert reader.get("/manifolds/gone").status_code == 404


def test_corrupted_blob_is_reported_not_served(store: LiveStore, writer, reader) -> None:
    created = writer.post("/manifolds", json=upload_body("corrupt", make_document())).json()
    engine = create_engine(store.settings.database_url)
    with engine.begin() as conn:
        vid = conn.execute(
            text(
                "select v.id from manifold_versions v join manifolds m on m.id = v.manifold_id "
                "where m.name = 'corrupt' and v.version = :v"
            ),
            {"v": created["version"]},
        ).scalar_one()
        data = conn.execute(
            text("select data from version_arrays where version_id = :id and role = 'postures'"),
            {"id": vid},
        ).scalar_one()
        flipped = bytes([data[0] ^ 0xFF]) + bytes(data[1:])
        conn.execute(
            text(
                "update version_arrays set data = :d where version_id = :id and role = 'postures'"
            ),
            {"d": flipped, "id": vid},
        )
    engine.dispose()
    store.app.state.store.forget("corrupt", created["version"])
    r = reader.get("/manifolds/corrupt")
    assert r.status_code == 500
    assert "checksum" in r.json()["detail"] and "postures" in r.json()["detail"]
    assert "postures" not in r.json() or r.json().get("postures") is None
    r = reader.post("/manifolds/corrupt/evaluate", json={"latent": [[0.1, 2.0]]})
    assert r.status_code == 500 and "checksum" in r.json()["detail"]
