"""A reconstruction run's scene options through the public API and the command line (review M4):
`gw.load_scene(run, background=, background_samples=, shell_mesh=)`, `simulate --background`,
`--background-samples`, `--shell-mesh`, what the manifest says was used; and the label of a pixel
that shows the run's outer shell ("background", review L13)."""
import json

import numpy as np
import pytest
import torch

import geoweather as gw
from geoweather.cli import main
from geoweather.config import ConfigError
from geoweather.conventions import FIELD_CLASSES, LABEL_COLORS, LABELS
from geoweather.render.compositor import render_frame
from geoweather.render.prepare import prepare
from geoweather.field.outer import OuterConfig, crossing_distance
from geoweather.scene.field_scene import BACKGROUND_DEPTH_LEVEL
from tests.field.test_extract_outer import AABB, WALL_X
from tests.field.test_field_background import AWAY, CAM, WALL_RGB, _ColouredWall, _primary, _scene
from tests.field.test_field_scene import _with_shell_sheet


def test_load_scene_passes_a_run_s_background_and_samples_through(box_run):
    default = gw.load_scene(str(box_run[0]))
    has_shell = default.appearance.describe()["has_shell"]
    assert default.appearance.background == ("shell" if has_shell else "sky")
    sky = gw.load_scene(str(box_run[0]), background="sky", background_samples=7)
    assert sky.appearance.background == "sky" and sky.appearance.background_samples == 7
    assert sky.appearance.describe() == {"kind": "field", "background": "sky", "background_samples": 7,
                                         "background_depth_level": BACKGROUND_DEPTH_LEVEL, "shell_mesh": False,
                                         "has_shell": has_shell}
    assert gw.load_scene(str(box_run[0]), background_depth_level=0.5).appearance.background_depth_level == 0.5


def test_load_scene_passes_shell_mesh_through(box_run, tmp_path):
    run, n_box = _with_shell_sheet(box_run, tmp_path)
    assert gw.load_scene(str(run)).n_faces == n_box
    kept = gw.load_scene(str(run), shell_mesh=True)
    assert kept.n_faces == n_box + 2 and kept.appearance.describe()["shell_mesh"] is True
    # a run without shell faces has nothing to keep: stated as False
    assert gw.load_scene(str(box_run[0]), shell_mesh=True).appearance.describe()["shell_mesh"] is False


def test_ground_from_points_false_never_asks_for_the_captures_support(box_run, monkeypatch):
    """`load_scene(run, ground_from_points=False)` reaches the run's loader: the support of the
    capture's own points is asked for by default and never with the option off (review table-11:
    the box run has no points, so comparing its two frames could not fail)."""
    from geoweather.scene import field_scene

    asked = []
    real = field_scene.run_seen_support
    monkeypatch.setattr(field_scene, "run_seen_support", lambda *a, **k: asked.append(1) or real(*a, **k))
    default = gw.load_scene(str(box_run[0]))
    assert len(asked) == 1
    mesh_only = gw.load_scene(str(box_run[0]), ground_from_points=False)
    assert len(asked) == 1 and mesh_only.frame.seen_support is None
    # no points: the same frame, bit for bit (final read A3 of session 17: 6e-5 units apart while the
    # scene frame's RANSAC was Open3D's threaded segment_plane; it is seeded now)
    assert np.array_equal(mesh_only.frame.matrix, default.frame.matrix)


@pytest.mark.parametrize("kw, names", [
    ({"background": "fog"}, "background: one of shell, sky"),
    ({"background_samples": 0}, "background_samples: an integer >= 1"),
    ({"background_samples": 2.5}, "background_samples: an integer >= 1"),
    ({"background_samples": True}, "background_samples: an integer >= 1"),
    ({"shell_mesh": "yes"}, "shell_mesh: true or false"),
    ({"ground_from_points": "no"}, "ground_from_points: true or false"),
])
def test_a_bad_run_option_is_a_one_line_error_before_anything_is_read(kw, names, tmp_path):
    with pytest.raises(ConfigError) as e:
        gw.load_scene(str(tmp_path / "nothing_here"), **kw)
    assert str(e.value).startswith(names) and "\n" not in str(e.value)


@pytest.mark.parametrize("source", ["synthetic:plane", "mesh"])
def test_a_run_option_given_for_a_scene_that_is_not_a_run_is_an_error(source, tmp_path):
    if source == "mesh":
        from geoweather.io.ply import labelled_mesh_bytes

        source = str(tmp_path / "quad.ply")
        v = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0]], np.float32)
        (tmp_path / "quad.ply").write_bytes(labelled_mesh_bytes(v, np.array([[0, 1, 2]]), np.array([1], np.uint8)))
    with pytest.raises(ConfigError, match="^background: an option of a reconstruction run folder") as e:
        gw.load_scene(source, background="sky")
    assert "\n" not in str(e.value) and source in str(e.value)
    gw.load_scene(source, background=None, shell_mesh=None)  # the defaults are no option at all


def test_simulate_s_flags_reach_the_run_and_the_manifest_says_what_was_used(box_run, tmp_path):
    out = tmp_path / "sky_run"
    assert main(["simulate", "--scene", str(box_run[0]), "--background", "sky", "--background-samples", "5",
                 "--background-depth-level", "0.6", "--resolution", "16x12", "--frames", "1", "--out", str(out), "--no-video", "--quiet"]) == 0
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["rendered"]["appearance"]["background"] == "sky"
    assert manifest["rendered"]["appearance"]["background_samples"] == 5
    assert manifest["config"]["scene_options"] == {"background": "sky", "background_samples": 5,
                                                   "background_depth_level": 0.6}
    assert manifest["rendered"]["appearance"]["background_depth_level"] == 0.6


def test_a_run_resumed_with_another_background_than_it_was_started_with_is_refused(box_run, tmp_path):
    """The run's identity holds what the appearance used (defaults resolved), also when simulate is
    given a Scene object (no scene_options): resuming a "sky" run with the default shell, or with
    another depth level, would mix frames of two looks."""
    out = tmp_path / "run"
    cams = gw.load_scene(str(box_run[0])).default_cameras(1, width=16, height=12)  # the same cameras in every call
    kw = dict(cameras=cams, progress=False, video=False)
    gw.simulate(gw.load_scene(str(box_run[0]), background="sky"), weather=[], out=str(out), **kw)
    gw.simulate(gw.load_scene(str(box_run[0]), background="sky"), weather=[], out=str(out), resume=True, **kw)
    for other in ({}, {"background": "sky", "background_depth_level": 0.6}):
        with pytest.raises(ConfigError, match="another config") as e:
            gw.simulate(gw.load_scene(str(box_run[0]), **other), weather=[], out=str(out), resume=True, **kw)
        assert "\n" not in str(e.value)


def test_simulate_s_help_lists_the_run_options(capsys):
    with pytest.raises(SystemExit):
        main(["simulate", "--help"])
    text = capsys.readouterr().out
    assert all(f in text for f in ("--background", "--background-samples", "--background-depth-level", "--shell-mesh"))


def test_a_bad_background_flag_exits_2_with_one_line(capsys):
    assert main(["simulate", "--scene", "synthetic:plane", "--background", "fog", "--frames", "1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "background: one of shell, sky" in err[0]


def test_the_background_label_is_the_last_id_and_not_a_field_class():
    assert LABELS["background"] == len(LABELS) - 1 == FIELD_CLASSES
    assert len(LABEL_COLORS) == len(LABELS)


def _frame(scene, cam=CAM, weather=()):
    tracer, _ = prepare(scene, list(weather), [cam])
    return render_frame(tracer, cam)


def test_a_pixel_that_shows_the_shell_is_labelled_background_not_sky():
    f = _frame(_scene())
    lab, depth = f.labels.ravel(), f.depth.ravel()
    shell = lab == LABELS["background"]
    assert shell.sum() > 100 and np.isfinite(depth[shell]).all()
    assert (lab[~shell] == LABELS["building"]).all()  # the quad; nothing is sky here
    # the same view with background "sky" (and a run without a shell): the old labels
    for s in (_scene(background="sky"), _scene(outer=False)):
        g = _frame(s)
        assert not (g.labels == LABELS["background"]).any() and (g.labels[~np.isfinite(g.depth)] == LABELS["sky"]).all()


def test_a_pixel_where_the_shell_is_transparent_stays_sky():
    f = _frame(_scene(), cam=AWAY)  # looking away from the wall: the shell is empty there
    assert (f.labels == LABELS["sky"]).all() and not np.isfinite(f.depth).any()


def test_the_background_label_holds_with_supersampling_and_fog():
    f = _frame(_scene(), weather=[gw.Fog()])
    g = render_frame(prepare(_scene(), [], [CAM])[0], CAM, supersample=2)
    np.testing.assert_array_equal(f.labels, _frame(_scene()).labels)
    np.testing.assert_array_equal(g.labels, _frame(_scene()).labels)


# --- the depth a missed pixel is given: the shell's transmittance at background_depth_level ---
class _SoftWall(_ColouredWall):
    """Density SOFT a unit past x = WALL_X: the transmittance falls smoothly (a smeared shell)."""

    def forward(self, x, view):
        sigma = torch.where(x[:, 0] >= WALL_X, torch.full_like(x[:, 0], SOFT), torch.zeros_like(x[:, 0]))
        return sigma, torch.tensor(WALL_RGB, dtype=x.dtype).expand(len(x), 3)


SOFT = 0.6


def _soft_scene(**kw):
    s = _scene(**kw)
    s.appearance.bundle.outer = _SoftWall(OuterConfig(), AABB)
    return s


def _median_crossing_of_main(sigma, edges, trans_start):
    """`outer.crossing_distance` as main had it before the level knob (the 1/2 crossing written
    out, `2.0 * T0`): the reference the level 0.5 must reproduce bit for bit."""
    tau = sigma * (edges[:, 1:] - edges[:, :-1])
    T_end = trans_start[:, None] * torch.exp(-torch.cumsum(tau, 1))
    T_begin = torch.cat([trans_start[:, None], T_end[:, :-1]], 1)
    below = T_end < 0.5
    crossed = below.any(1) & (trans_start > 0.5)
    k = below.float().argmax(1)
    r = torch.arange(len(sigma))
    T0, sg, t0, t1 = T_begin[r, k], sigma[r, k], edges[r, k], edges[r, k + 1]
    t = t0 + torch.log((2.0 * T0).clamp_min(1.0)) / sg.clamp_min(1e-12)
    t = torch.where(trans_start <= 0.5, edges[:, 0], torch.minimum(t, t1))
    return torch.where(crossed | (trans_start <= 0.5), t, torch.full_like(t, float("inf")))


def test_the_depth_level_0_5_is_the_median_crossing_bit_for_bit():
    g = torch.Generator().manual_seed(0)
    sigma = torch.rand(4000, 16, generator=g) * 3
    sigma[:500] = 0.0  # rays that never cross
    sigma[500:1000, :8] = 0.0  # crossing late
    edges = torch.cumsum(torch.rand(4000, 17, generator=g), 1)
    start = torch.rand(4000, generator=g) * 0.8 + 0.2  # some start at or below 1/2
    ref = _median_crossing_of_main(sigma, edges, start)
    got = crossing_distance(sigma, edges, start, level=0.5)
    assert torch.equal(got, ref)
    assert torch.isinf(ref).any() and torch.isfinite(ref).any() and (ref == edges[:, 0]).any()
    assert not torch.equal(crossing_distance(sigma, edges, start, level=0.8), ref)  # the level is read


def test_a_later_level_reads_the_depth_where_that_share_of_light_is_gone_converging_on_the_exact_one():
    """Analytic: past the wall, T(t) = exp(-SOFT (t - t_wall)) along a unit ray, t_wall = WALL_X / d_x,
    so the level L is crossed at t_wall + ln(1 / L) / SOFT; more samples converge on it,
    and the median (0.5) lies farther than 0.8."""
    for level in (0.5, 0.8):
        errs = []
        for n in (16, 128, 1024):
            _, _, d, hits, _, depth, _ = _primary(_soft_scene(background_samples=n, background_depth_level=level))
            miss = ~hits.hit
            ok = np.isfinite(depth[miss])
            exact = WALL_X / d[miss, 0] + np.log(1.0 / level) / SOFT
            errs.append(float(np.abs(depth[miss][ok] - exact[ok]).max() / exact[ok].min()))
        assert errs[2] < errs[0] and errs[2] < 0.01, (level, errs)
    near = _primary(_soft_scene(background_samples=128, background_depth_level=0.8))
    far = _primary(_soft_scene(background_samples=128, background_depth_level=0.5))
    miss = ~near[3].hit
    ok = np.isfinite(far[5][miss])
    assert ok.sum() > 50 and (near[5][miss][ok] < far[5][miss][ok]).all()


def test_a_shell_too_thin_to_cross_one_half_stays_sky_at_any_level():
    """A pixel whose shell leaves more than half the light through is sky (inf, sky label) even
    where the level 0.9 is crossed: the level moves a depth, not what is opaque."""
    class _Faint(_ColouredWall):
        def forward(self, x, view):
            band = (x[:, 0] >= WALL_X) & (x[:, 0] < WALL_X + 0.05)
            return torch.where(band, torch.full_like(x[:, 0], 8.0), torch.zeros_like(x[:, 0])), \
                torch.tensor(WALL_RGB, dtype=x.dtype).expand(len(x), 3)  # T = exp(-0.4 / d_x) ~ 0.67 > 1/2

    s = _scene(background_depth_level=0.9, background_samples=256)
    s.appearance.bundle.outer = _Faint(OuterConfig(), AABB)
    f = _frame(s)
    miss = f.labels != LABELS["building"]
    assert miss.sum() > 100 and (f.labels[miss] == LABELS["sky"]).all() and np.isinf(f.depth[miss]).all()


@pytest.mark.parametrize("level", [0.4, 1.0, float("nan"), "high", True])
def test_a_bad_depth_level_is_a_one_line_error(level, tmp_path):
    with pytest.raises(ConfigError, match="^background_depth_level: ") as e:
        gw.load_scene(str(tmp_path / "nothing_here"), background_depth_level=level)
    assert "\n" not in str(e.value)
    if not isinstance(level, str):
        with pytest.raises(ConfigError, match="^background_depth_level: "):
            _scene(background_depth_level=level)


def test_the_loader_the_appearance_and_the_shell_check_the_options_with_one_rule():
    """The background options were checked three times (the loader, FieldAppearance, shell_view),
    with two copies of the depth levels; one torch-free module holds them, so the loader still
    checks them before torch is imported."""
    import subprocess
    import sys

    from geoweather.field import background
    from geoweather.field.outer import DEPTH_LEVELS as shell_levels
    from geoweather.field.outer import shell_view
    from geoweather.scene.sources import DEPTH_LEVELS as loader_levels

    assert shell_levels is loader_levels is background.DEPTH_LEVELS
    assert 0.5 <= BACKGROUND_DEPTH_LEVEL < 1.0
    with pytest.raises(ConfigError, match=r"^depth_level: must be in \[0.5, 1.0\), got 1.0$"):
        shell_view(None, None, None, None, None, None, depth_level=1.0)
    code = ("import sys; from geoweather.scene.sources import run_options; run_options('sky', 4, None, 0.6); "
            "assert 'torch' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
