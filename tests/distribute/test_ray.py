"""Frames on a local Ray (ray.init(num_cpus=2)): the serial run's, bit for bit, whether the
workers write them into the run folder or send them back to the driver."""
import json
import os
import sys
from pathlib import Path

import pytest

from geoweather.cli import main
from tests.distribute.conftest import assert_same_run, run

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def local_ray():
    ray = pytest.importorskip("ray")
    # the workers import this checkout's geoweather, as the driver does
    env = {"PYTHONPATH": str(ROOT) + (os.pathsep + os.environ["PYTHONPATH"] if os.environ.get("PYTHONPATH") else "")}
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", runtime_env={"env_vars": env})
    yield ray
    ray.shutdown()


def test_a_local_ray_renders_the_serial_run_bit_for_bit(local_ray, serial_run, tmp_path):
    """Frames sent back to the driver (a cluster without a shared file system) and written there."""
    run(tmp_path / "ray", ray="local", ray_output="driver")
    assert_same_run(serial_run[0], tmp_path / "ray")
    dist = json.loads((tmp_path / "ray" / "manifest.json").read_text())["rendered"]["distribution"]
    assert dist["engine"] == "ray" and dist["output"] == "driver" and dist["workers_started"] == 2
    assert local_ray.is_initialized()  # simulate does not shut down a Ray it did not start


def test_ray_workers_that_see_the_run_folder_write_into_it_run_after_run(local_ray, serial_run, tmp_path):
    """auto chooses shared where every worker sees the run folder; one engine (its actors, their
    imports) serves several runs, as a sweep's cells."""
    from geoweather.distribute.ray_backend import RayBackend

    backend = RayBackend("local")
    try:
        run(tmp_path / "first", pool=backend, n_frames=2)  # (another preparation: the weather is prepared over 2 cameras)
        run(tmp_path / "ray", pool=backend)
    finally:
        backend.close()
    assert_same_run(serial_run[0], tmp_path / "ray")
    dist = json.loads((tmp_path / "ray" / "manifest.json").read_text())["rendered"]["distribution"]
    assert dist["output"] == "shared" and all(w["sees_out"] for w in dist["workers"])


def test_ray_that_is_not_installed_is_one_line_saying_how(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    rc = main(["simulate", "--scene", "synthetic:plane", "--frames", "1", "--out", str(tmp_path / "r"), "--ray"])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "pip install 'geoweather[ray]'" in err
