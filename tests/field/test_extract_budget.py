"""The extraction's time budget (`extract.fuse_in_budget`) on a model machine: a fake clock that
the fake depth render advances by pixels / rate and the fake fusion by a fixed time a view, so
the plan's choices are exact and do not depend on this machine's load."""
import numpy as np
import pytest

from geoweather.cameras import Camera
from geoweather.config import ConfigError
from geoweather.field.extract import ExtractConfig, fuse_in_budget, shrunk_to


class Machine:
    """Renders `px_per_s` pixels a second and fuses a view in `fuse_s` seconds, on its own clock."""

    def __init__(self, px_per_s: float, fuse_s: float):
        self.px_per_s, self.fuse_s, self.t, self.rendered = px_per_s, fuse_s, 0.0, []

    def clock(self) -> float:
        return self.t

    def render(self, bundle, cam) -> np.ndarray:
        self.t += cam.width * cam.height / self.px_per_s
        self.rendered.append((cam.width, cam.height))
        return np.ones((cam.height, cam.width), np.float32)

    def integrate(self, grid, cam, depth) -> None:
        assert depth.shape == (cam.height, cam.width)
        self.t += self.fuse_s


def cameras(n: int, width: int = 540, height: int = 960) -> list[Camera]:
    return [Camera.look_at((np.cos(a), np.sin(a), 0.3), (0, 0, 0), width=width, height=height)
            for a in np.linspace(0, 2 * np.pi, n, endpoint=False)]


def run(machine, cams, max_seconds, **kw):
    return fuse_in_budget(None, cams, None, max_seconds, render=machine.render, integrate=machine.integrate,
                          clock=machine.clock, **kw)


def test_min_views_are_fused_past_a_time_limit_too_short_for_one():
    """A limit shorter than one view still fuses min_views views (a fusion of one view is no
    mesh), says how far past the limit it went, and counts the views forced."""
    m = Machine(px_per_s=1e4, fuse_s=0.5)
    f = run(m, cameras(20), 1e-6, min_views=6, shrink=True, min_side_px=96)
    assert len(f.cameras) == 6 and f.planned == 20
    assert f.forced == 6  # the rate probe alone passed the limit: all six only for min_views
    assert f.over_s == pytest.approx(f.depth_s + f.fuse_s - 1e-6)
    assert f.depth_s + f.fuse_s == pytest.approx(m.t)


def test_view_shrink_stops_at_min_side():
    """Under a hopeless limit the shrink stops at min_side_px on the shorter side (aspect kept),
    not at a few pixels."""
    m = Machine(px_per_s=1e3, fuse_s=0.0)
    run(m, cameras(10), 0.01, min_views=4, shrink=True, min_side_px=96)
    for w, h in m.rendered:
        assert min(w, h) == 96 and h == round(960 * 96 / 540)


def test_a_view_smaller_than_min_side_keeps_its_size():
    cam = cameras(1, 40, 30)[0]
    assert shrunk_to(cam, 1.0, 96) is cam
    big = cameras(1)[0]
    assert shrunk_to(big, 1e9, 96) is big  # never larger than planned
    small = shrunk_to(big, 200 * 356, 96)
    assert small.width * small.height <= 200 * 356 and (small.width, small.height) == (200, 355)  # rounded down


def test_views_past_min_views_stop_at_the_limit():
    """With time for more than min_views, views are added while the measured rates say they fit,
    and the renders and fusion end within the limit (no view was forced)."""
    m = Machine(px_per_s=1e5, fuse_s=0.2)
    cams = cameras(30, 200, 356)  # 71,200 px: 0.712 s + 0.2 s a view
    f = run(m, cams, 10.0, min_views=4, shrink=True, min_side_px=96)
    assert f.forced == 0 and f.over_s == 0.0
    assert f.depth_s + f.fuse_s <= 10.0
    per_view = 200 * 356 / 1e5 + 0.2
    assert len(f.cameras) >= int((10.0 - 96 * 171 / 1e5 - 0.2) / per_view)  # the first, at the floor size, was cheaper
    assert len(f.cameras) < 30


def test_shrink_lets_min_views_fit_the_time():
    """The views after the first are rendered smaller so that min_views fit: all min_views fused,
    within the limit, larger than the floor."""
    m = Machine(px_per_s=1e5, fuse_s=0.1)
    f = run(m, cameras(16), 8.0, min_views=8, shrink=True, min_side_px=64)
    assert len(f.cameras) >= 8 and f.forced == 0
    assert f.depth_s + f.fuse_s <= 8.0 + 1e-9
    sizes = [min(w, h) for w, h in m.rendered]
    assert sizes[0] == 64 and max(sizes[1:]) > 64 and max(sizes) < 540


def test_no_time_limit_fuses_every_view_as_planned():
    m = Machine(px_per_s=1.0, fuse_s=100.0)
    cams = cameras(5, 32, 24)
    f = run(m, cams, None, min_views=2, shrink=True, min_side_px=96)
    assert len(f.cameras) == 5 and f.over_s == 0.0 and m.rendered == [(32, 24)] * 5


def test_fewer_views_than_min_views_fuses_them_all():
    m = Machine(px_per_s=1e3, fuse_s=1.0)
    f = run(m, cameras(3, 100, 100), 1e-3, min_views=16, shrink=True, min_side_px=96)
    assert len(f.cameras) == 3


def test_empty_camera_list_fuses_nothing():
    m = Machine(px_per_s=1e3, fuse_s=1.0)
    f = run(m, [], 1.0, min_views=4, shrink=True)
    assert f.cameras == [] and f.over_s == 0.0


@pytest.mark.parametrize("field, value", [("min_views", 0), ("min_side_px", 0)])
def test_bad_extract_budget_knobs_are_refused(field, value):
    with pytest.raises(ConfigError, match=f"extract.{field}"):
        ExtractConfig(**{field: value})


def test_the_rate_probe_is_not_fused_and_a_budget_that_fits_every_view_fuses_them_full_size():
    """The first view's floor-size render only measures the render rate: with time for every view
    at its planned size, all of them are fused at it (it was fused at 96 px, averaged in with the
    sharp views), the probe counted in the time spent."""
    m = Machine(px_per_s=1e7, fuse_s=0.01)
    f = run(m, cameras(20), 1e6, min_views=16, shrink=True, min_side_px=96)
    assert [(c.width, c.height) for c in f.cameras] == [(540, 960)] * 20
    assert m.rendered[0] == (96, round(960 * 96 / 540)) and len(m.rendered) == 21
    assert f.depth_s + f.fuse_s == pytest.approx(m.t)
