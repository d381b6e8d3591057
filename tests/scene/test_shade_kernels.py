import numpy as np

from geoweather.render.tracer import Tracer
from geoweather.scene import MeshAppearance


def test_fused_mesh_shading_matches_numpy_lambert(street):
    cam = street.default_cameras(3, width=64, height=36)[1]
    o, d = cam.rays()
    d = d.reshape(-1, 3)
    tr = Tracer(street)
    hits = tr.intersect(o, d)
    ob = np.broadcast_to(o, d.shape)
    fused = MeshAppearance(street.appearance.face_albedo, fused=True).shade(tr, ob, d, hits)
    plain = MeshAppearance(street.appearance.face_albedo, fused=False).shade(tr, ob, d, hits)
    h = hits.hit
    close = np.isclose(fused[h], plain[h], rtol=1e-5, atol=1e-6).all(axis=1)
    # Float32 rounding may flip a shadow ray exactly at a shadow edge: at most a handful.
    assert close.mean() > 0.999, close.mean()
    assert np.isfinite(fused).all()
