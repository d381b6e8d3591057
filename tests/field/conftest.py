"""Session fixtures of the field tests: the 32x24 box dataset and one short training run on it."""
from dataclasses import replace

import pytest

from geoweather.field.train import PRESETS

# The tiny preset sized to the box: a few hundred steps of 512 rays.
BOX_CONFIG = replace(PRESETS["tiny"], rays_per_batch=512, steps=250, eval_every=250, checkpoint_every=50)


@pytest.fixture(scope="session")
def box_dir(tmp_path_factory):
    from tests.field.synthetic import write_box_dataset

    return write_box_dataset(tmp_path_factory.mktemp("box"), n_views=24)


@pytest.fixture(scope="session")
def box(box_dir):
    from geoweather.io.dataset import load_dataset

    return load_dataset(box_dir)


@pytest.fixture(scope="session")
def box_run(box_dir, tmp_path_factory):
    """(run folder, TrainResult) of BOX_CONFIG on the box, with its mesh extracted by the CLI."""
    from geoweather.cli import main
    from geoweather.field.train import train

    out = tmp_path_factory.mktemp("run") / "box"
    result = train(box_dir, out, BOX_CONFIG, progress=False)
    assert main(["reconstruct", str(box_dir), "--out", str(out), "--extract-only", "--mesh-resolution", "96", "--quiet"]) == 0
    return out, result
