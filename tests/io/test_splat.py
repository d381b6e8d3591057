"""3DGS .ply reader/writer: round trips, header sniffing, the compressed layout, bad files."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from geoweather.config import ConfigError
from geoweather.io.splat import SH_C0, SplatData, read_splat, sniff_ply, write_splat

REAL = Path("/work/shared/realdata/gs/point_cloud.ply")


def random_splat(n=50, degree=3, seed=0) -> SplatData:
    rng = np.random.default_rng(seed)
    f = lambda *s: rng.normal(size=s).astype(np.float32)
    return SplatData(f(n, 3), f(n, (degree + 1) ** 2, 3), f(n), f(n, 3) - 3, f(n, 4), f(n, 3))


def _same(a: SplatData, b: SplatData):
    for name in ("means", "sh", "opacity_logit", "log_scales", "quats", "normals"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
def test_round_trip_float32_identical(tmp_path, degree):
    d = random_splat(degree=degree)
    write_splat(tmp_path / "s.ply", d)
    _same(read_splat(tmp_path / "s.ply"), d)


def test_round_trip_float16_identical_for_half_values(tmp_path):
    d = random_splat()
    h = SplatData(*(getattr(d, n).astype(np.float16).astype(np.float32)
                    for n in ("means", "sh", "opacity_logit", "log_scales", "quats", "normals")))
    write_splat(tmp_path / "h.ply", h, float16=True)
    assert b"property half x" in (tmp_path / "h.ply").read_bytes()[:400]
    _same(read_splat(tmp_path / "h.ply"), h)


def test_f_rest_is_channel_major_as_inria():
    """f_rest_{c K + k} is coefficient k+1 of channel c (INRIA transposes (N, 3, K))."""
    import tempfile

    d = random_splat(n=3, degree=1)
    with tempfile.TemporaryDirectory() as t:
        write_splat(Path(t) / "s.ply", d)
        from geoweather.io.splat import _read_elements, read_ply_layout

        v = _read_elements(Path(t) / "s.ply", read_ply_layout(Path(t) / "s.ply"))["vertex"]
    np.testing.assert_array_equal(v["f_rest_3"], d.sh[:, 1, 1])  # K = 3: channel 1, coefficient 1
    np.testing.assert_array_equal(v["f_rest_2"], d.sh[:, 3, 0])


def test_sniff_mesh_points_and_splat(tmp_path):
    import trimesh

    trimesh.creation.box().export(tmp_path / "mesh.ply")
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(20, 3))).export(tmp_path / "points.ply")
    write_splat(tmp_path / "gs.bin", random_splat())  # not the suffix: the header decides
    assert sniff_ply(tmp_path / "mesh.ply") == "mesh"
    assert sniff_ply(tmp_path / "points.ply") == "points"
    assert sniff_ply(tmp_path / "gs.bin") == "splat"
    with pytest.raises(ConfigError, match="mesh PLY"):
        read_splat(tmp_path / "mesh.ply")


@pytest.mark.skipif(not REAL.exists(), reason="real 3DGS capture not present")
def test_real_inria_file():
    d = read_splat(REAL)
    assert len(d) == 9080 and d.sh_degree == 3
    assert sniff_ply(REAL) == "splat"


# --- bad files ---------------------------------------------------------------------------------
def _write_raw(path, names, rows, count=None, dtype="<f4"):
    hdr = f"ply\nformat binary_little_endian 1.0\nelement vertex {len(rows) if count is None else count}\n"
    hdr += "".join(f"property float {n}\n" for n in names) + "end_header\n"
    path.write_bytes(hdr.encode() + np.asarray(rows, dtype).tobytes())


_NAMES = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
          "rot_0", "rot_1", "rot_2", "rot_3"]


def _row(**kw):
    r = dict(x=0, y=0, z=0, f_dc_0=0, f_dc_1=0, f_dc_2=0, opacity=0, scale_0=-2, scale_1=-2, scale_2=-2,
             rot_0=1, rot_1=0, rot_2=0, rot_3=0)
    r.update(kw)
    return [r[n] for n in _NAMES]


def test_minimal_degree0_file_reads(tmp_path):
    _write_raw(tmp_path / "ok.ply", _NAMES, [_row(), _row(x=1)])
    d = read_splat(tmp_path / "ok.ply")
    assert len(d) == 2 and d.sh_degree == 0 and d.normals is None
    np.testing.assert_allclose(d.opacities, 0.5)


def test_missing_property_names_field(tmp_path):
    names = [n for n in _NAMES if n != "scale_2"]
    _write_raw(tmp_path / "m.ply", names, [[0.0] * len(names)])
    with pytest.raises(ConfigError, match=r"m\.ply: vertex property 'scale_2' missing"):
        read_splat(tmp_path / "m.ply")


def test_nan_names_field_and_gaussian(tmp_path):
    _write_raw(tmp_path / "n.ply", _NAMES, [_row(), _row(opacity=np.nan)])
    with pytest.raises(ConfigError, match=r"n\.ply: opacity: non-finite value at Gaussian 1"):
        read_splat(tmp_path / "n.ply")


def test_zero_norm_quaternion(tmp_path):
    _write_raw(tmp_path / "q.ply", _NAMES, [_row(rot_0=0)])
    with pytest.raises(ConfigError, match=r"q\.ply: rot_0\.\.3: zero-norm quaternion at Gaussian 0"):
        read_splat(tmp_path / "q.ply")


def test_count_mismatch_short_and_long(tmp_path):
    _write_raw(tmp_path / "c.ply", _NAMES, [_row(), _row()], count=3)
    with pytest.raises(ConfigError, match=r"c\.ply: header says 3 vertex rows, the data holds 2"):
        read_splat(tmp_path / "c.ply")
    _write_raw(tmp_path / "d.ply", _NAMES, [_row(), _row()], count=1)
    with pytest.raises(ConfigError, match=r"d\.ply: .* bytes after the last element"):
        read_splat(tmp_path / "d.ply")


def test_f_rest_count_not_a_degree(tmp_path):
    names = _NAMES + [f"f_rest_{i}" for i in range(5)]
    _write_raw(tmp_path / "r.ply", names, [_row() + [0.0] * 5])
    with pytest.raises(ConfigError, match=r"r\.ply: 5 f_rest properties is no SH degree"):
        read_splat(tmp_path / "r.ply")


# --- the compressed layout (SuperSplat / PlayCanvas) -------------------------------------------
def _encode_compressed(path, d: SplatData):
    """A plain encoder of the compressed layout (chunk bounds, 11-10-11, smallest three, 8888)."""
    n = len(d)
    nch = -(-n // 256)
    q = d.unit_quats.astype(np.float64)
    big = np.abs(q).argmax(1)
    q = q * np.where(q[np.arange(n), big] < 0, -1, 1)[:, None]
    col = np.clip(0.5 + SH_C0 * d.sh[:, 0], 0, 1)
    op = d.opacities.astype(np.float64)
    chunks, pp, ps, pr, pc = [], np.zeros(n, np.uint32), np.zeros(n, np.uint32), np.zeros(n, np.uint32), np.zeros(n, np.uint32)
    for c in range(nch):
        s = slice(256 * c, min(256 * (c + 1), n))
        lo, hi = d.means[s].min(0), d.means[s].max(0)
        slo, shi = d.log_scales[s].min(0), d.log_scales[s].max(0)
        chunks.append(np.concatenate([lo, hi, slo, shi]))
        def pack(v, lo, hi):
            t = (v - lo) / np.where(hi > lo, hi - lo, 1)
            x = np.round(t[:, 0] * 2047).astype(np.uint32)
            y = np.round(t[:, 1] * 1023).astype(np.uint32)
            z = np.round(t[:, 2] * 2047).astype(np.uint32)
            return (x << 21) | (y << 11) | z
        pp[s] = pack(d.means[s], lo, hi)
        ps[s] = pack(d.log_scales[s], slo, shi)
    for i in range(n):
        rest = [j for j in range(4) if j != big[i]]
        v = 0
        for j in rest:
            v = (v << 10) | int(round((q[i, j] / np.sqrt(2) + 0.5) * 1023))
        pr[i] = (int(big[i]) << 30) | v
    b = np.round(np.concatenate([col, op[:, None]], 1) * 255).astype(np.uint32)
    pc[:] = (b[:, 0] << 24) | (b[:, 1] << 16) | (b[:, 2] << 8) | b[:, 3]
    cnames = [f"{m}_{a}" for m in ("min", "max") for a in "xyz"] + [f"{m}_scale_{a}" for m in ("min", "max") for a in "xyz"]
    hdr = "ply\nformat binary_little_endian 1.0\n" + f"element chunk {nch}\n"
    hdr += "".join(f"property float {p}\n" for p in cnames)
    hdr += f"element vertex {n}\n" + "".join(f"property uint {p}\n" for p in
                                              ("packed_position", "packed_rotation", "packed_scale", "packed_color"))
    hdr += "end_header\n"
    body = np.asarray(chunks, "<f4").tobytes() + np.stack([pp, pr, ps, pc], 1).astype("<u4").tobytes()
    Path(path).write_bytes(hdr.encode() + body)


def test_compressed_layout_decodes_within_quantisation(tmp_path):
    d = random_splat(n=600, degree=0, seed=3)  # three chunks, the last one partial
    _encode_compressed(tmp_path / "c.ply", d)
    assert sniff_ply(tmp_path / "c.ply") == "splat-compressed"
    r = read_splat(tmp_path / "c.ply")
    span = d.means.max(0) - d.means.min(0)
    levels = np.array([2047, 1023, 2047])  # 11-10-11 bits; the chunk's span is at most the whole one
    assert np.all(np.abs(r.means - d.means) <= span / levels * 0.5 + 1e-5 * span)
    sspan = d.log_scales.max(0) - d.log_scales.min(0)
    assert np.all(np.abs(r.log_scales - d.log_scales) <= sspan / levels * 0.5 + 1e-5 * sspan)
    dots = np.abs((r.unit_quats * d.unit_quats).sum(1))
    assert dots.min() > 1 - 2e-5  # 10-bit components: < ~0.4 degree
    col = np.clip(0.5 + SH_C0 * d.sh[:, 0], 0, 1)
    np.testing.assert_allclose(np.clip(0.5 + SH_C0 * r.sh[:, 0], 0, 1), col, atol=0.5 / 255 + 1e-6)
    np.testing.assert_allclose(r.opacities, d.opacities, atol=0.5 / 255 + 1e-5)


def test_compressed_chunk_count_mismatch(tmp_path):
    d = random_splat(n=300, degree=0)
    _encode_compressed(tmp_path / "c.ply", d)
    raw = (tmp_path / "c.ply").read_bytes().replace(b"element vertex 300", b"element vertex 200")
    (tmp_path / "bad.ply").write_bytes(raw)
    with pytest.raises(ConfigError, match="bad.ply"):
        read_splat(tmp_path / "bad.ply")
