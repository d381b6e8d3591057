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
