"""`reconstruct --overwrite` of a run folder: only the run's own files go (a user's file stays)."""
from geoweather.field.cli import RUN_FILES, _remove_run_files
from geoweather.field.train import RUN_MARKER


def test_overwrite_of_a_reconstruct_run_keeps_the_users_files(tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    for name in (*RUN_FILES, RUN_MARKER, ".checkpoint.pt.ab12.partial"):
        (run / name).write_bytes(b"run's")
    (run / "my-notes.txt").write_text("keep me")  # the whole folder was rmtree'd with it
    (run / "photos").mkdir()
    (run / "photos" / "a.jpg").write_bytes(b"jpg")
    _remove_run_files(run)
    assert sorted(p.name for p in run.iterdir()) == ["my-notes.txt", "photos"]
    assert (run / "photos" / "a.jpg").read_bytes() == b"jpg"


def test_a_seed_numpy_cannot_take_is_one_line_before_any_work(tmp_path, capsys):
    from geoweather.cli import main

    (tmp_path / "ds").mkdir()
    for seed in ("-1", "99999999999999999999"):  # ValueError tracebacks from numpy / torch before
        assert main(["reconstruct", str(tmp_path / "ds"), "--out", str(tmp_path / "r"), f"--seed={seed}", "--quiet"]) == 2
        err = capsys.readouterr().err.strip()
        assert "--seed: must be in 0..4294967295" in err and "\n" not in err
