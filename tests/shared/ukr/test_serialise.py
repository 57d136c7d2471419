"""Serialisation: identical predictions after every round trip; clear errors on bad input."""

from __future__ import annotations

import io
import json
import os

import numpy as np
import pytest

from shared.ukr import FORMAT_NAME, FORMAT_VERSION, UKR, NotFittedError, UKRFormatError, load
from shared.ukr._synthetic import toy_sequences


@pytest.fixture(scope="module", params=["sequences", "periodic"])
def model(request) -> UKR:
    if request.param == "sequences":
        data = toy_sequences(4, 20, 6, radii=(0.0, 1.0), noise=0.02, seed=1)
        X0 = np.column_stack([8 * data.tau, 3 * data.r])
        est = UKR(init="given", leave_out=2, lambda_constancy=0.01, fixed_dims=(1,), max_iter=20)
        return est.fit(data.Y, X0=X0, sequence_ids=data.sequence_ids)
    data = toy_sequences(3, 20, 5, periodic=True, noise=0.02, seed=2)
    est = UKR(init="given", kernel="quartic", periodic={0: 1.0}, max_iter=20)
    return est.fit(data.Y, X0=data.tau[:, None])


def _assert_same_model(a: UKR, b: UKR) -> None:
    assert a.get_params() == b.get_params()
    for name in ("X_", "Y_", "latent_min_", "latent_max_", "objective_history_"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    if a.sequence_ids_ is None:
        assert b.sequence_ids_ is None
    else:
        np.testing.assert_array_equal(a.sequence_ids_, b.sequence_ids_)
    for name in ("n_features_in_", "n_components_", "n_iter_", "objective_", "cv_error_"):
        assert getattr(a, name) == getattr(b, name)
    assert a.periodic_width_ == b.periodic_width_
    rng = np.random.default_rng(0)
    lo, hi = a.latent_min_, a.latent_max_
    Xq = lo + (hi - lo) * rng.random((25, a.n_components_))
    np.testing.assert_array_equal(a.inverse_transform(Xq), b.inverse_transform(Xq))
    Yq = a.Y_[::3] + 0.02 * rng.normal(size=a.Y_[::3].shape)
    xa, ra = a.transform(Yq, return_residuals=True)
    xb, rb = b.transform(Yq, return_residuals=True)
    np.testing.assert_array_equal(xa, xb)
    np.testing.assert_array_equal(ra, rb)
    np.testing.assert_array_equal(a.transform(Yq[:1]), b.transform(Yq[:1]))  # scalar path


def _is_plain(value) -> bool:
    if isinstance(value, dict):
        return all(isinstance(k, str) and _is_plain(v) for k, v in value.items())
    if isinstance(value, list):
        return all(_is_plain(v) for v in value)
    return value is None or type(value) in (str, int, float, bool)


def test_dict_round_trip_through_json(model):
    d = model.to_dict()
    assert _is_plain(d)
    assert d["format"] == FORMAT_NAME == "mm-ukr" and d["format_version"] == FORMAT_VERSION == 1
    for key in ("params", "X", "Y", "sequence_ids", "latent_min", "latent_max"):
        assert key in d
    restored = UKR.from_dict(json.loads(json.dumps(d, allow_nan=False)))
    _assert_same_model(model, restored)


def test_file_round_trip(model, tmp_path):
    path = tmp_path / "model.npz"
    model.save(path)
    _assert_same_model(model, UKR.load(path))
    _assert_same_model(model, load(str(path)))
    assert os.listdir(tmp_path) == ["model.npz"]  # no temp file left behind


def test_bytes_round_trip_is_the_file_format(model, tmp_path):
    blob = model.to_bytes()
    _assert_same_model(model, UKR.from_bytes(blob))
    path = tmp_path / "m.npz"
    path.write_bytes(blob)
    _assert_same_model(model, load(path))
    with np.load(io.BytesIO(blob), allow_pickle=False) as archive:  # plain numpy can read it
        assert {"header", "X", "Y", "objective_history"} <= set(archive.files)
        header = json.loads(archive["header"].tobytes().decode("utf-8"))
    assert header["format"] == "mm-ukr" and header["format_version"] == 1


def test_save_overwrites_atomically(model, tmp_path):
    path = tmp_path / "model.npz"
    path.write_bytes(b"old contents")
    model.save(path)
    assert UKR.load(path).n_iter_ == model.n_iter_
    assert sorted(os.listdir(tmp_path)) == ["model.npz"]


def test_unfitted_model_cannot_be_saved(tmp_path):
    with pytest.raises(NotFittedError):
        UKR().save(tmp_path / "x.npz")
    assert os.listdir(tmp_path) == []
    with pytest.raises(NotFittedError):
        UKR().to_bytes()


def _corrupt_dict(model, change):
    d = json.loads(json.dumps(model.to_dict()))
    change(d)
    return d


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda d: d.update(format="other"), "not a mm-ukr model"),
        (lambda d: d.update(format_version=2), "unsupported format_version 2"),
        (lambda d: d.pop("Y"), "missing entries"),
        (lambda d: d["params"].pop("kernel"), "params: missing"),
        (lambda d: d["params"].update(bandwidth=1.0), "unknown"),
        (lambda d: d["params"].update(kernel="cubic"), "invalid params"),
        (lambda d: d.update(X=d["X"][:-1]), "do not match"),
        (lambda d: d.update(X=[[None] * len(d["X"][0])] * len(d["X"])), "numeric|NaN"),
        (lambda d: d.update(Y="abc"), "Y must be"),
        (lambda d: d.update(n_components=5), "do not match"),
        (lambda d: d.update(sequence_ids=[1.5] * len(d["X"])), "sequence_ids"),
        (lambda d: d.update(latent_min=[-1e9] * len(d["latent_min"])), "latent_min"),
        (lambda d: d.update(n_iter="7"), "n_iter"),
        (lambda d: d.update(objective=float("nan")), "objective"),
        (lambda d: d.update(periodic_width={"9": 0.1}), "periodic_width"),
    ],
)
def test_malformed_dicts_are_rejected(model, change, message):
    with pytest.raises(UKRFormatError, match=message):
        UKR.from_dict(_corrupt_dict(model, change))


def test_rejects_non_dicts():
    for value in (None, [], "mm-ukr", 3):
        with pytest.raises(UKRFormatError):
            UKR.from_dict(value)


@pytest.mark.parametrize("cut", [0.0, 0.1, 0.5, 0.99])
def test_truncated_bytes_are_rejected(model, cut):
    blob = model.to_bytes()
    with pytest.raises(UKRFormatError):
        UKR.from_bytes(blob[: int(len(blob) * cut)])


def test_corrupted_bytes_are_rejected(model):
    blob = bytearray(model.to_bytes())
    middle = len(blob) // 2
    blob[middle : middle + 64] = bytes(64)  # zeros inside an entry: CRC mismatch
    with pytest.raises(UKRFormatError, match="corrupt|truncated|not a"):
        UKR.from_bytes(bytes(blob))


@pytest.mark.parametrize(
    ("blob", "message"),
    [
        (b"", "not an .npz"),
        (b"garbage" * 100, "not an .npz"),
        ("a string", "expected bytes"),
    ],
)
def test_garbage_is_rejected(blob, message):
    with pytest.raises(UKRFormatError, match=message):
        UKR.from_bytes(blob)


def _npz(**arrays) -> bytes:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return buf.getvalue()


def test_archives_with_bad_content_are_rejected(model):
    header = json.dumps({k: v for k, v in model.to_dict().items() if k not in ("X", "Y")})
    with pytest.raises(UKRFormatError, match="no header"):
        UKR.from_bytes(_npz(X=model.X_))
    with pytest.raises(UKRFormatError, match="UTF-8 JSON"):
        UKR.from_bytes(_npz(header=np.frombuffer(b"{not json", dtype=np.uint8)))
    with pytest.raises(UKRFormatError, match="must not contain the array"):
        UKR.from_bytes(_npz(header=np.frombuffer(header.encode(), dtype=np.uint8), X=model.X_))
    clean = {
        k: v
        for k, v in model.to_dict().items()
        if k not in ("X", "Y", "sequence_ids", "objective_history")
    }
    raw = np.frombuffer(json.dumps(clean).encode(), dtype=np.uint8)
    with pytest.raises(UKRFormatError, match="missing array 'Y'"):
        UKR.from_bytes(_npz(header=raw, X=model.X_, objective_history=model.objective_history_))
    with pytest.raises(UKRFormatError, match="X must be a 2-D"):
        UKR.from_bytes(
            _npz(
                header=raw, X=model.X_[:, 0], Y=model.Y_, objective_history=model.objective_history_
            )
        )


def test_load_names_the_file(tmp_path):
    path = tmp_path / "broken.npz"
    path.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(UKRFormatError, match="broken.npz"):
        load(path)
    with pytest.raises(FileNotFoundError):
        load(tmp_path / "missing.npz")


def test_parameters_are_stored_as_fitted(model):
    """set_params after fit does not change what a saved model predicts."""
    refit = UKR.from_dict(model.to_dict())
    refit.set_params(kernel="quartic" if model.kernel == "gaussian" else "gaussian")
    restored = UKR.from_bytes(refit.to_bytes())
    assert restored.kernel == model.kernel
    np.testing.assert_array_equal(
        restored.inverse_transform(model.X_), model.inverse_transform(model.X_)
    )


def test_auto_width_entries_survive_the_round_trip():
    data = toy_sequences(2, 20, 4, periodic=True, noise=0.02, seed=3)
    est = UKR(init="given", periodic={0: 1.0}, periodic_width={0: None}, max_iter=0)
    model = est.fit(data.Y, X0=data.tau[:, None])
    d = json.loads(json.dumps(model.to_dict()))
    assert d["params"]["periodic_width"] == {"0": None}
    restored = UKR.from_dict(d)
    assert restored.periodic_width == {0: None}
    assert restored.periodic_width_ == model.periodic_width_


def test_params_round_trip_with_init_given(model):
    d = json.loads(json.dumps(model.to_dict()))
    assert d["params"]["init"] == "given"
    assert set(d["params"]) == set(UKR().get_params())  # every __init__ argument
    assert UKR.from_dict(d).get_params() == model.get_params()


def test_documents_written_before_init_given_still_load(model):
    """Version-1 files fitted from X0 before init="given" existed say init="pca"."""
    d = json.loads(json.dumps(model.to_dict()))
    d["params"]["init"] = "pca"  # even with fixed_dims: the rule is checked by fit only
    old = UKR.from_dict(d)
    assert old.init == "pca"
    np.testing.assert_array_equal(
        old.inverse_transform(model.X_), model.inverse_transform(model.X_)
    )
