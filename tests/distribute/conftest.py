"""A small run rendered serially once, the reference every distributed run must equal bit for bit."""
from pathlib import Path

import pytest

import geoweather as gw

SCENE = "synthetic:box_under_roof"
RESOLUTION = (48, 27)
FRAMES = 6


def weather():
    # Rain draws its drops from (seed, frame index), snow cover and flood are prepared once:
    # what a worker must reproduce exactly. Snow's layer holds the scene, so shipping it
    # shares the scene inside one pickle.
    return [gw.Fog(visibility_m=60), gw.Rain(count=2000), gw.Snow(depth_m=0.05)]


def run(out, **kw):
    kw.setdefault("n_frames", FRAMES)
    return gw.simulate(SCENE, weather(), resolution=RESOLUTION, seed=7, out=out, progress=False, video=False, **kw)


def run_files(root: Path) -> dict[str, bytes]:
    """Every frame file of a run folder (not its manifest, progress, marker or lock), by path."""
    skip = {"manifest.json", "progress.json", ".geoweather-run", ".geoweather-run.lock"}
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file() and p.name not in skip}


@pytest.fixture(scope="session")
def serial_run(tmp_path_factory):
    """(run folder, returned frames) of the serial run."""
    out = tmp_path_factory.mktemp("serial") / "run"
    frames = run(out)
    return out, frames


def assert_same_run(a: Path, b: Path) -> None:
    fa, fb = run_files(a), run_files(b)
    assert sorted(fa) == sorted(fb)
    differing = [k for k in fa if fa[k] != fb[k]]
    assert not differing, f"{len(differing)} files differ, e.g. {differing[:3]}"
