"""antimatter15's headerless .splat (32 bytes a Gaussian, as antimatter15/splat's convert.py
writes it) and SuperSplat's extra per-vertex property: read to the file's own values."""
from __future__ import annotations

import struct

import numpy as np
import pytest

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.io.splat import (SH_C0, SplatData, read_antimatter_splat, read_splat, write_antimatter_splat,
                                 write_splat)


def _one(position, scale, rgba, rot) -> bytes:
    """One Gaussian packed by hand from the spec (convert.py's byte order), not by the writer."""
    return struct.pack("<3f3f4B4B", *position, *scale, *rgba, *rot)


def test_a_hand_packed_splat_reads_as_the_spec_says(tmp_path):
    p = tmp_path / "two.splat"
    p.write_bytes(_one((1.0, -2.0, 3.5), (0.1, 0.2, 0.4), (255, 128, 0, 191), (255, 128, 128, 128))
                  + _one((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), (0, 0, 0, 0), (128, 128, 128, 255)))
    d = read_splat(p)
    assert len(d) == 2 and d.sh_degree == 0
    np.testing.assert_array_equal(d.means[0], [1.0, -2.0, 3.5])
    np.testing.assert_allclose(d.scales[0], [0.1, 0.2, 0.4], rtol=1e-6)
    # colour = 0.5 + SH_C0 f_dc: code 255 is 1.0, 128 is 128/255, 0 is 0
    np.testing.assert_allclose(0.5 + SH_C0 * d.sh[0, 0], [1.0, 128 / 255, 0.0], atol=1e-6)
    np.testing.assert_allclose(d.opacities[0], 191 / 255, atol=1e-6)
    np.testing.assert_allclose(d.unit_quats[0], [1.0, 0.0, 0.0, 0.0], atol=1e-6)  # w x y z
    np.testing.assert_allclose(d.unit_quats[1], [0.0, 0.0, 0.0, 1.0], atol=1e-6)


def test_alpha_zero_and_full_codes_read_as_finite_opacities(tmp_path):
    """Hard case: alpha 0 and 255 are logits -inf and +inf; read within half a code of them."""
    p = tmp_path / "edge.splat"
    p.write_bytes(_one((0, 0, 0), (0.0, 0.1, 0.1), (10, 10, 10, 0), (200, 128, 128, 128))
                  + _one((1, 0, 0), (0.1, 0.1, 0.1), (10, 10, 10, 255), (200, 128, 128, 128)))
    d = read_antimatter_splat(p)
    assert np.isfinite(d.opacity_logit).all() and np.isfinite(d.log_scales).all()
    np.testing.assert_allclose(d.opacities, [0.5 / 255, 254.5 / 255], rtol=1e-5)
    assert d.scales[0, 0] == pytest.approx(0.01, rel=1e-5)  # a zero scale: a tenth of the smallest positive


def test_round_trip_through_the_writer_is_within_the_formats_quantisation(tmp_path):
    rng = np.random.default_rng(3)
    n = 200
    q = rng.normal(size=(n, 4)).astype(np.float32)
    d = SplatData(rng.normal(size=(n, 3)).astype(np.float32), rng.normal(scale=0.5, size=(n, 1, 3)).astype(np.float32),
                  rng.normal(size=n).astype(np.float32), (rng.normal(size=(n, 3)) - 3).astype(np.float32), q)
    write_antimatter_splat(tmp_path / "r.splat", d)
    back = read_splat(tmp_path / "r.splat")
    order = np.argsort(-np.exp(d.log_scales.astype(np.float64).sum(1)) / (1 + np.exp(-d.opacity_logit.astype(np.float64))),
                       kind="stable")
    np.testing.assert_array_equal(back.means, d.means[order])
    np.testing.assert_allclose(back.log_scales, d.log_scales[order], atol=1e-6)
    colour = np.clip(0.5 + SH_C0 * d.sh[order, 0], 0, 1)
    assert np.abs((0.5 + SH_C0 * back.sh[:, 0]) - colour).max() <= 1 / 255 + 1e-6
    assert np.abs(back.opacities - np.clip(d.opacities[order], 0.5 / 255, 254.5 / 255)).max() <= 1 / 255 + 1e-6
    cos = np.abs((back.unit_quats * d.unit_quats[order]).sum(1))
    assert cos.min() > 0.995  # components to 1/128


def test_an_empty_splat_file_names_the_file(tmp_path):
    p = tmp_path / "empty.splat"
    p.write_bytes(b"")
    with pytest.raises(ConfigError, match=r"empty\.splat: an empty file"):
        read_splat(p)


@pytest.mark.parametrize("size", [31, 33])
def test_a_splat_that_is_no_whole_number_of_gaussians_names_the_file(tmp_path, size):
    p = tmp_path / "cut.splat"
    p.write_bytes(b"\x01" * size)
    with pytest.raises(ConfigError, match=rf"cut\.splat: {size} bytes is no whole number of 32-byte Gaussians") as e:
        read_splat(p)
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match="32-byte Gaussians"):
        gw.load_scene(p)


def test_a_splat_with_a_negative_scale_names_the_gaussian(tmp_path):
    p = tmp_path / "neg.splat"
    p.write_bytes(_one((0, 0, 0), (0.1, 0.1, 0.1), (1, 1, 1, 1), (200, 128, 128, 128))
                  + _one((0, 0, 0), (0.1, -0.1, 0.1), (1, 1, 1, 1), (200, 128, 128, 128)))
    with pytest.raises(ConfigError, match=r"neg\.splat: scale: negative or non-finite value at Gaussian 1 \(1 Gaussians\)"):
        read_splat(p)


def test_a_ply_named_splat_is_read_as_the_ply_it_is(tmp_path):
    rng = np.random.default_rng(0)
    d = SplatData(rng.normal(size=(5, 3)).astype(np.float32), np.zeros((5, 1, 3), np.float32), np.zeros(5, np.float32),
                  np.full((5, 3), -3, np.float32), np.tile(np.float32([1, 0, 0, 0]), (5, 1)))
    write_splat(tmp_path / "x.splat", d)
    np.testing.assert_array_equal(read_splat(tmp_path / "x.splat").means, d.means)


def test_an_extra_vertex_property_after_the_standard_ones_is_ignored(tmp_path):
    """SuperSplat's demo files append `property float transform` to INRIA's layout."""
    rng = np.random.default_rng(1)
    n = 7
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
             "rot_0", "rot_1", "rot_2", "rot_3", "transform"]
    body = rng.normal(size=(n, len(names))).astype("<f4")
    header = f"ply\nformat binary_little_endian 1.0\nelement vertex {n}\n" + "".join(f"property float {p}\n" for p in names)
    (tmp_path / "t.ply").write_bytes((header + "end_header\n").encode() + body.tobytes())
    d = read_splat(tmp_path / "t.ply")
    np.testing.assert_array_equal(d.means, body[:, :3])
    np.testing.assert_array_equal(d.quats, body[:, 10:14])
