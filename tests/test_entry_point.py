"""The `cellctl` entry point: a user's mistake is answered in one line, never a traceback."""

from __future__ import annotations

from cellctl.cli import main


def test_a_missing_sample_store_is_one_line_and_creates_nothing(tmp_path, capsys):
    db = tmp_path / "nothing_here.sqlite"
    assert main(["bench", "train", "--db", str(db), "--samples", "50"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == f"cellctl bench: sample store {db} does not exist"
    assert not db.exists()


def test_a_store_without_the_samples_asked_for_is_one_line(tmp_path, capsys):
    from cellctl.data.store import SampleStore

    db = tmp_path / "empty.sqlite"
    SampleStore(db).close()
    assert main(["bench", "train", "--db", str(db), "--food", "rice", "--samples", "50"]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert "asked for 50 rice samples, the store has 0 usable" in err


def test_a_file_that_is_not_a_store_is_one_line(tmp_path, capsys):
    db = tmp_path / "notes.sqlite"
    db.write_text("shopping list\n")
    assert main(["train", "--db", str(db), "--food", "coffee", "--out", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1
    assert f"{db} is not a usable sample store" in err
    assert db.read_text() == "shopping list\n"
