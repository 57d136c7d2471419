"""``manifolds train``: same job as the service, from the command line."""

from __future__ import annotations

import json

from services.cli import main


def test_train_json_without_upload(dataset_file, capsys, tmp_path):
    code = main(
        ["train", "--dataset", str(dataset_file), "--method", "structured", "--name", "cap",
         "--json", "--no-upload", "--figures", str(tmp_path / "figs")]
    )  # fmt: skip
    out = capsys.readouterr()
    assert code == 0, out.err
    reply = json.loads(out.out)
    assert reply["name"] == "cap" and reply["method"] == "structured"
    assert reply["uploaded"] is False and reply["version"] is None
    assert reply["n_sequences"] == 8 and reply["radii_cm"] == [1.5, 2.0, 2.5, 3.0]
    assert reply["metrics"]["monotonic_fraction"] == 1.0
    assert (tmp_path / "figs" / "cap-latent.png").exists()
    assert "[" in out.err  # the progress bar


def test_train_both_prints_one_table(dataset_file, capsys):
    code = main(
        ["train", "--dataset", str(dataset_file), "--method", "both", "--name", "cap",
         "--no-upload", "--no-eval"]
    )  # fmt: skip
    out = capsys.readouterr().out
    assert code == 0
    assert "| metric" in out and "paper" in out and "structured" in out
    assert "cap-paper (paper)" in out and "not uploaded" in out


def test_bad_dataset_and_single_radius(tmp_path, capsys):
    assert main(["train", "--dataset", str(tmp_path / "missing.npz"), "--name", "x"]) == 2
    assert "missing.npz" in capsys.readouterr().err
    from shared.synthetic import make_dataset

    path = make_dataset((2.0,), sequences_per_radius=2, seed=1).save(tmp_path / "one.npz")
    assert main(["train", "--dataset", str(path), "--name", "x", "--no-upload"]) == 2
    assert "at least 2 different radii" in capsys.readouterr().err


def test_store_unreachable_is_a_clear_error(dataset_file, capsys, monkeypatch):
    monkeypatch.setenv("MM_STORE_URL", "http://127.0.0.1:9")
    code = main(["train", "--dataset", str(dataset_file), "--name", "x", "--no-eval"])
    err = capsys.readouterr().err
    assert code == 1 and "--no-upload" in err and "MM_STORE_URL" in err
