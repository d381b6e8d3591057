"""The cpu presets' (cpu, cpu-fine) march against their hash grid: no step finer than the finest cell, and what a
step's samples buy in rays (`train.CPU_FINEST`)."""
import numpy as np
import torch


FOX_BOX = np.array([[0.0, 0.0, 0.0], [1.5, 1.7, 2.9]])  # the fox's box in field units, near enough


def test_the_cpu_presets_finest_level_is_cpu_finest_and_no_march_step_is_finer():
    # A march step finer than the finest cell samples detail the field cannot hold; a level finer
    # than CPU_FINEST gets under one training ray a surface cell in a cpu budget (train.CPU_FINEST).
    from geoweather.field.render import resolve_march
    from geoweather.field.train import CPU_FINEST, PRESETS

    cfg = PRESETS["cpu"]
    assert cfg.model.cubic_cells  # every level's cells are cubes of the box's longest side / resolution
    finest = float((FOX_BOX[1] - FOX_BOX[0]).max()) / cfg.model.grid.max_resolution
    assert resolve_march(cfg.march, FOX_BOX, 695.0).step_min_m >= finest * (1 - 1e-9)
    assert cfg.model.grid.max_resolution == CPU_FINEST <= cfg.occupancy.max_resolution


def test_a_ray_across_the_box_marches_at_most_cpu_finest_steps_at_the_cpu_preset():
    # What a step's 2^17 samples buy: rays a step = samples / (steps a ray x occupied share). From 1.5
    # units away cpu-fine's ladder is in its cone part already (t / 695 past t = box / 2048 x 695
    # = 0.98 units): ~1.5x CPU_FINEST steps across the fox's box; the cpu preset's box / 512 holds to
    # 3.9 units. (Measured on the fox: 301 against 113 samples a ray, 2.7x.)
    from geoweather.field.render import march, resolve_march
    from geoweather.field.train import CPU_FINEST, PRESETS

    o = torch.tensor([[0.75, 0.85, -1.5]])
    d = torch.tensor([[0.0, 0.0, 1.0]])
    aabb = torch.tensor(FOX_BOX, dtype=torch.float32)
    n = {name: len(march(o, d, aabb, resolve_march(PRESETS[name].march, FOX_BOX, 695.0), reference=True)[0])
         for name in ("cpu", "cpu-fine")}
    assert n["cpu"] <= CPU_FINEST + 1
    assert n["cpu-fine"] > 1.4 * CPU_FINEST
