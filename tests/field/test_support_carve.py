"""`reconstruct --support-box` through `train()` (final read X4 of session 16): setup carves the
occupancy cells wholly under a tilted table, the checkpoint keeps them carved, and nothing over
the table is carved."""
import re
from dataclasses import replace

import numpy as np

from geoweather.field.train import PRESETS, load_run, train

from tests.field.test_sparse import _book_dataset, _book_on_table_points


def _tilted(deg: float):
    """The book-on-table capture tilted `deg` about x: the axis-aligned box then keeps a wedge under
    the table that only the carving removes. -> (dataset, the table's unit normal)."""
    pts, c2w = _book_on_table_points()
    t = np.radians(deg)
    R = np.array([[1, 0, 0], [0, np.cos(t), -np.sin(t)], [0, np.sin(t), np.cos(t)]])
    c2w = c2w.copy()
    c2w[:, :3, :3] = R @ c2w[:, :3, :3]
    c2w[:, :3, 3] = c2w[:, :3, 3] @ R.T
    ds, _ = _book_dataset(pts @ R.T, c2w)
    return ds, R @ np.array([0.0, 0.0, 1.0])


def _cell_corners(aabb: np.ndarray, res) -> np.ndarray:
    """The 8 corners of every cell of a grid over `aabb` -> (nx, ny, nz, 8, 3)."""
    lo, hi = aabb
    edges = [np.linspace(lo[a], hi[a], res[a] + 1) for a in range(3)]
    corners = []
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                x, y, z = np.meshgrid(edges[0][dx:res[0] + dx], edges[1][dy:res[1] + dy], edges[2][dz:res[2] + dz],
                                      indexing="ij")
                corners.append(np.stack([x, y, z], -1))
    return np.stack(corners, -2)


def test_support_box_training_carves_the_wedge_under_a_tilted_table_and_keeps_it(tmp_path):
    ds, normal = _tilted(10.0)
    said = []
    train(ds, tmp_path, replace(PRESETS["tiny"], support_box=True), steps=2, progress=False, log=said.append)
    line = next(line for line in said if "under the support carved" in line)
    carved, distance = (float(x) for x in re.match(r"setup: (\d+) occupancy cells more than ([\d.e-]+) under", line).groups())
    bundle, _, _ = load_run(tmp_path, device="cpu")
    occ = bundle.occupancy
    visible = occ.visible.cpu().numpy()
    height = _cell_corners(occ.aabb.cpu().numpy(), occ.resolution) @ normal  # the table's plane passes through 0
    under = (height < -distance).all(-1)
    over = (height > 0.0).all(-1)
    assert carved > 0 and under.sum() >= carved  # the wedge was there and was carved
    assert not visible[under].any()  # kept carved in the checkpoint
    assert visible[over].any()  # the carving stops at the table
