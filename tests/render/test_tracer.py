"""The tracer's own answers, against their plain definitions."""
import numpy as np
import pytest

from geoweather.contracts import ExtraGeometry
from geoweather.conventions import LABELS
from geoweather.render.tracer import Tracer
from geoweather.rays import Hits
from geoweather.weather.base import WeatherLayer


class _Slab(WeatherLayer):
    """A layer adding one labelled quad above the scene (extra geometry: labels past the scene's faces)."""

    name = "slab"

    def geometry(self):
        v = np.array([[-5, -5, 3.0], [5, -5, 3.0], [5, 5, 3.0], [-5, 5, 3.0]], np.float32)
        return [ExtraGeometry("slab", v, np.array([[0, 1, 2], [0, 2, 3]]), LABELS["water"],
                              shade=lambda tracer, o, d, hits: np.ones((len(hits), 3), np.float32))]


def _fan(n=3000, seed=0):
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3)).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return np.array([0.3, -0.2, 1.5], np.float32), d


def test_labels_of_is_its_reference_on_hits_and_misses(street):
    tracer = Tracer(street, [])
    o, d = _fan()
    hits = tracer.intersect(o, d)
    assert hits.hit.any() and (~hits.hit).any()  # both cases present
    got = tracer.labels_of(hits)
    np.testing.assert_array_equal(got, tracer.labels_of_reference(hits))
    assert got.dtype == np.uint8 and (got[~hits.hit] == LABELS["sky"]).all()


def test_labels_of_extra_geometry_is_its_reference(street):
    tracer = Tracer(street, [_Slab()])
    o, d = _fan(seed=1)
    hits = tracer.intersect(o, d)
    assert (hits.face >= street.n_faces).any()  # some rays end on the slab
    np.testing.assert_array_equal(tracer.labels_of(hits), tracer.labels_of_reference(hits))


def test_labels_of_no_rays_and_all_misses():
    """Zero rays: an empty uint8 array; hits that all missed (face -1): sky everywhere."""
    from geoweather.scene.sources import load_scene

    tracer = Tracer(load_scene("synthetic:plane"), [])
    none = Hits(np.zeros(0, np.float32), np.zeros(0, np.int64), np.zeros((0, 2), np.float32),
                np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
    assert tracer.labels_of(none).shape == (0,) and tracer.labels_of(none).dtype == np.uint8
    miss = Hits(np.full(5, np.inf, np.float32), np.full(5, -1, np.int64), np.zeros((5, 2), np.float32),
                np.zeros((5, 3), np.float32), np.zeros((5, 3), np.float32))
    np.testing.assert_array_equal(tracer.labels_of(miss), np.full(5, LABELS["sky"], np.uint8))


def test_labels_of_an_empty_scene_is_all_sky():
    from geoweather.scene.sources import load_scene

    tracer = Tracer(load_scene("synthetic:empty"), [])
    o, d = _fan(50)
    hits = tracer.intersect(o, d)
    np.testing.assert_array_equal(tracer.labels_of(hits), np.full(50, LABELS["sky"], np.uint8))
    np.testing.assert_array_equal(tracer.labels_of(hits), tracer.labels_of_reference(hits))


class _Recorder(WeatherLayer):
    """One extra quad whose shade records the origins it is handed and returns a colour that
    depends on them (so a wrong row would show)."""

    name = "recorder"

    def __init__(self):
        self.seen = []

    def geometry(self):
        v = np.array([[-5, -5, 3.0], [5, -5, 3.0], [5, 5, 3.0], [-5, 5, 3.0]], np.float32)
        return [ExtraGeometry("quad", v, np.array([[0, 1, 2], [0, 2, 3]]), LABELS["water"], shade=self.shade)]

    def shade(self, tracer, origins, dirs, hits):
        self.seen.append((origins.strides[0] == 0, origins.flags.writeable))
        return (np.abs(origins) * 0.1 + np.abs(dirs) * 0.5 + hits.t[:, None] * 0.01).astype(np.float32)


def test_extra_geometry_shade_gets_a_read_only_broadcast_origin_and_the_materialised_rgb(street):
    """A camera's one origin reaches an extra geometry's shade as a read-only broadcast view (not
    an (N, 3) gather per owner; `ExtraGeometry`'s contract says so), also on the `known` path (the
    rays not reused); its radiance is that of the same origin materialised per ray."""
    layer = _Recorder()
    tracer = Tracer(street, [layer])
    o, d = _fan(seed=2)
    hits = tracer.intersect(o, d)
    assert (hits.face >= street.n_faces).any()
    view = np.broadcast_to(o, d.shape)
    got = tracer.shade_hits(view, d, hits)
    assert layer.seen == [(True, False)]
    full = np.repeat(o[None], len(d), axis=0)
    np.testing.assert_array_equal(got, tracer.shade_hits(full, d, hits))
    assert layer.seen[1] == (False, True)
    known = np.arange(len(d)) % 3 == 0
    out = np.full((len(d), 3), -1.0, np.float32)
    tracer.shade_hits(view, d, hits, known=known, out=out)
    assert layer.seen[2] == (True, False)
    np.testing.assert_array_equal(out[~known], got[~known])
    assert (out[known] == -1.0).all()


def test_gather_rows_equals_numpy_indexing_with_negative_repeated_empty_and_out_of_range_ids():
    from geoweather.render.tracer import gather_rows, gather_rows_reference

    rng = np.random.default_rng(13)
    a = rng.normal(size=(1001, 3)).astype(np.float32)
    a[7] = [np.nan, np.inf, -0.0]
    for sel in (rng.integers(-1001, 1001, 5000), np.array([7, 7, 0, -1], np.int32), np.zeros(0, np.int64),
                np.flatnonzero(rng.random(1001) < 0.4)):
        got, ref = gather_rows(a, sel), gather_rows_reference(a, sel)
        assert got.dtype == np.float32 and got.shape == ref.shape
        np.testing.assert_array_equal(got.view(np.uint32), ref.view(np.uint32))
    bcast = np.broadcast_to(np.float32([1, 2, 3]), (50, 3))  # a shared direction (stride 0)
    np.testing.assert_array_equal(gather_rows(bcast, np.arange(0, 50, 3)), bcast[::3])
    np.testing.assert_array_equal(gather_rows(a.astype(np.float64), [3, 1]), a.astype(np.float64)[[3, 1]])  # numpy path
    for bad in ([1001], [-1002]):
        with pytest.raises(IndexError, match="out of range for 1001 rows"):
            gather_rows(a, np.array(bad))
