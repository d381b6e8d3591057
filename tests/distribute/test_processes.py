"""Frames on local worker processes: the serial run's, bit for bit; a killed worker, then resume."""
import os
import pickle
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

import geoweather as gw
from geoweather.distribute import FrameJob, ProcessPool, dumps_job, loads_job, threads_per_worker
from geoweather.rays import RayCaster

from tests.distribute.conftest import FRAMES, RESOLUTION, SCENE, assert_same_run, run

ROOT = Path(__file__).resolve().parents[2]


def test_two_workers_render_the_serial_run_bit_for_bit(serial_run, tmp_path):
    ref, ref_frames = serial_run
    frames = run(tmp_path / "w2", workers=2)
    assert_same_run(ref, tmp_path / "w2")
    # the frames returned (keep_frames) come back from the workers in index order, equal too
    assert [f.index for f in frames] == [f.index for f in ref_frames] == list(range(FRAMES))
    for a, b in zip(ref_frames, frames):
        assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth, b.depth) and np.array_equal(a.labels, b.labels)
        assert a.masks.keys() == b.masks.keys() and all(np.array_equal(a.masks[k], b.masks[k]) for k in a.masks)
    dist = gw_manifest(tmp_path / "w2")["rendered"]["distribution"]
    assert dist["engine"] == "processes" and dist["threads_per_worker"] >= 1
    assert sum(w["frames"] for w in dist["workers"]) == FRAMES


def test_one_pool_serves_several_runs_and_either_way_of_preparing(serial_run, tmp_path):
    """A sweep's cells reuse one pool, each run another job for the same workers. A worker
    that prepares its own weather (deterministic) renders what one sent the driver's
    preparation renders: the choice between the two (PREPARE_ON) is only speed."""
    with ProcessPool(2) as pool:
        pool.prepare_on = "workers"
        run(tmp_path / "own", pool=pool)
        pool.prepare_on = "driver"
        run(tmp_path / "shipped", pool=pool)
    assert_same_run(serial_run[0], tmp_path / "own")
    assert_same_run(serial_run[0], tmp_path / "shipped")
    workers = [w for w in gw_manifest(tmp_path / "own")["rendered"]["distribution"]["workers"] if w["frames"]]
    assert workers and all(w["prepared_here"] for w in workers)  # (a worker still starting when the frames ran out has none)


def test_kill_9_of_one_worker_then_resume_gives_every_frame_once(tmp_path):
    """A worker killed mid-run loses only its unfinished frames; --resume renders exactly the
    missing ones and the run equals the serial one, with no temporary file left."""
    n = 24
    weather = [gw.Fog(visibility_m=60), gw.Rain(count=2000)]
    common = dict(resolution=RESOLUTION, n_frames=n, seed=7, video=False, progress=False, keep_frames=False)
    gw.simulate(SCENE, weather, out=tmp_path / "serial", **common)
    out = tmp_path / "killed"
    cmd = [sys.executable, "-m", "geoweather.cli", "simulate", "--scene", SCENE, "--resolution", "%dx%d" % RESOLUTION,
           "--frames", str(n), "--seed", "7", "--fog-visibility-m", "60", "--rain-count", "2000", "--no-video", "--quiet",
           "--out", str(out), "--workers", "2"]
    driver = subprocess.Popen(cmd, env={**os.environ, "PYTHONPATH": str(ROOT)}, stderr=subprocess.PIPE, text=True)
    try:
        victim = None
        deadline = time.time() + 240
        while time.time() < deadline and driver.poll() is None and victim is None:
            workers = _children(driver.pid, "geoweather.distribute.worker")
            if len(workers) == 2 and len(list((out / "frames").glob("*.png"))) >= 2:
                victim = workers[0]
                os.kill(victim, signal.SIGKILL)
            time.sleep(0.01)
        err = driver.communicate(timeout=120)[1]
    finally:
        if driver.poll() is None:
            driver.kill()
    assert victim is not None, "the run ended before a worker could be killed"
    assert driver.returncode == 1, err
    assert f"(pid {victim}) died (killed by SIGKILL)" in err and "--resume" in err
    written = len(list((out / "frames").glob("*.png")))
    assert 2 <= written < n and not (out / "manifest.json").exists()
    # the resume of a run the workers began (here in this process: a run's config does not
    # name its workers, so any engine continues it)
    gw.simulate(SCENE, weather, out=out, resume=True, **common)
    assert gw_manifest(out)["rendered"]["distribution"]["frames_rendered"] == n - written  # exactly the missing ones
    assert_same_run(tmp_path / "serial", out)
    assert not [p for p in out.rglob("*") if ".partial" in p.name]


def test_threads_are_split_between_workers():
    assert threads_per_worker(2, cores=2) == 1
    assert threads_per_worker(2, cores=16) == 8
    assert threads_per_worker(32, cores=16) == 1


def test_a_job_pickles_its_scene_without_the_camera_path_and_rebuilds_casters():
    scene = gw.load_scene("synthetic:plane")
    cams = scene.overview_cameras(2, width=8, height=6)
    scene.camera_path = lambda n, w, h: cams  # a closure: not picklable, and not needed by a worker
    job = FrameJob(scene=scene, weather=(), cameras=cams, times=[0.0, 0.1], velocities=[(0.0, 0.0, 0.0)] * 2)
    back = loads_job(dumps_job(job))
    assert back.scene.camera_path is None and np.array_equal(back.scene.vertices, scene.vertices)
    caster = RayCaster(scene.vertices, scene.faces)
    copy = pickle.loads(pickle.dumps(caster))
    o, d = cams[0].rays()
    assert np.array_equal(copy.intersect(o, d.reshape(-1, 3)).t, caster.intersect(o, d.reshape(-1, 3)).t)


def test_a_worker_count_that_is_not_one_is_a_one_line_error(tmp_path, capsys):
    from geoweather.cli import main

    assert main(["simulate", "--scene", "synthetic:plane", "--frames", "1", "--workers", "many", "--out", str(tmp_path / "r")]) == 2
    assert "workers: expected a number of processes or auto, got 'many'" in capsys.readouterr().err


def gw_manifest(out: Path) -> dict:
    import json

    return json.loads((out / "manifest.json").read_text())


def _children(pid: int, needle: str) -> list[int]:
    """Pids of `pid`'s child processes whose command line holds `needle`."""
    found = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            ppid = int((p / "stat").read_text().rsplit(")", 1)[1].split()[1])
            cmdline = (p / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
        except (OSError, IndexError, ValueError):
            continue
        if ppid == pid and needle in cmdline:
            found.append(int(p.name))
    return sorted(found)


def test_a_relative_out_is_the_users_folder_not_the_workers(serial_run, tmp_path, monkeypatch):
    # workers run in the package's folder: frames of `--workers 2 --out o` went to <checkout>/o,
    # and the user's o/ held a manifest and no frame (exit 0)
    monkeypatch.chdir(tmp_path)
    run("rel", workers=2)
    assert_same_run(serial_run[0], tmp_path / "rel")
    assert not (ROOT / "rel").exists()
