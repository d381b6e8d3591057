"""The ray bank holds 8-bit codes and rebuilds rays per batch: the same rays and colours as
`camera_rays` and the dataset's linear images (the plain reference path)."""
import numpy as np
import pytest
import torch

from geoweather.cameras import Camera
from geoweather.io.dataset import PosedImages
from geoweather.field.pipeline import camera_rays
from geoweather.field.train import ray_bank


def _dataset(masks: bool, depth: bool):
    rng = np.random.default_rng(3)
    cams = (Camera.look_at([3, -4, 2], [0, 0, 0.5], width=9, height=7, fov_y_deg=50),
            Camera(11.0, 12.5, 5.2, 3.9, 10, 6, np.eye(4)))
    codes = tuple(rng.integers(0, 256, (c.height, c.width, 3), dtype=np.uint8) for c in cams)
    m = tuple(rng.random((c.height, c.width)) > 0.3 for c in cams) if masks else None
    d = tuple(rng.uniform(1, 5, (c.height, c.width)).astype(np.float32) for c in cams) if depth else None
    return PosedImages(cams, codes, (None, None), depths=d, masks=m)


@pytest.mark.parametrize("masks", [False, True], ids=["all-pixels", "masked"])
def test_bank_rays_and_colours_match_the_reference(masks):
    ds = _dataset(masks, depth=True)
    bank = ray_bank(ds, [0, 1], "cpu")
    o_ref, d_ref, rgb_ref, img_ref, t_ref = [], [], [], [], []
    for j, cam in enumerate(ds.cameras):
        o, d, cos = camera_rays(cam)
        keep = torch.ones(len(d), dtype=torch.bool) if ds.masks is None else torch.from_numpy(ds.masks[j].reshape(-1))
        o_ref.append(o[keep]), d_ref.append(d[keep])
        rgb_ref.append(torch.from_numpy(ds.images[j].reshape(-1, 3))[keep])
        img_ref.append(torch.full((int(keep.sum()),), j))
        t_ref.append((torch.from_numpy(ds.depths[j].reshape(-1)) / cos)[keep])
    assert len(bank) == sum(len(x) for x in o_ref)
    idx = torch.randperm(len(bank), generator=torch.Generator().manual_seed(0))
    b = bank.batch(idx)
    torch.testing.assert_close(b.origins, torch.cat(o_ref)[idx])
    torch.testing.assert_close(b.dirs, torch.cat(d_ref)[idx], atol=1e-6, rtol=0)
    torch.testing.assert_close(b.rgb, torch.cat(rgb_ref)[idx], atol=0, rtol=0)
    assert torch.equal(b.image, torch.cat(img_ref)[idx])
    torch.testing.assert_close(b.depth, torch.cat(t_ref)[idx], atol=1e-5, rtol=1e-6)
    torch.testing.assert_close(bank.origins, torch.cat(o_ref))  # what occupancy seeding reads


def test_bank_holds_three_bytes_a_pixel():
    ds = _dataset(masks=False, depth=False)
    bank = ray_bank(ds, [0, 1], "cpu")
    assert bank.codes.dtype == torch.uint8 and bank.codes.numel() * bank.codes.element_size() == 3 * len(bank)


def test_linear_float_images_are_held_as_16_bit_codes():
    """PosedImages built from linear float images (synthetic data) keeps them to 16-bit sRGB
    precision, and the bank reads the same values."""
    rng = np.random.default_rng(5)
    cam = Camera(11.0, 12.5, 5.2, 3.9, 10, 6, np.eye(4))
    lin = rng.random((6, 10, 3)).astype(np.float32)
    ds = PosedImages((cam,), (lin,), (None,))
    assert ds.images.codes[0].dtype == np.uint16
    np.testing.assert_allclose(ds.images[0], lin, atol=1e-4)
    b = ray_bank(ds, [0], "cpu").batch(torch.arange(60))
    torch.testing.assert_close(b.rgb, torch.from_numpy(ds.images[0].reshape(-1, 3)), atol=0, rtol=0)
