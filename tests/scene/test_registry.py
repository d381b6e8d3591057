"""scene.registry: every spec goes to the source whose sniffer claims it, by content."""
import json

import numpy as np
import pytest

import geoweather as gw
from geoweather.config import ConfigError
from geoweather.io.ply import labelled_mesh_bytes, labelled_points_bytes
from geoweather.scene import registry
from geoweather.scene.registry import SOURCES, Spec, find_source, register_source

TRI_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
TRI_F = np.array([[0, 1, 2]])


def test_the_builtin_sources_in_sniffing_order():
    assert [s.name for s in SOURCES][:7] == ["synthetic", "splat", "point_cloud", "mesh", "capture", "image_dataset",
                                             "run"]


def test_a_labelled_mesh_ply_is_a_mesh_with_its_labels(tmp_path):
    p = tmp_path / "m.ply"
    p.write_bytes(labelled_mesh_bytes(TRI_V, TRI_F, np.array([gw.LABELS["road"]], np.uint8)))
    assert find_source(p)[0].name == "mesh"
    scene = gw.load_scene(p)
    assert scene.face_labels.tolist() == [gw.LABELS["road"]] and scene.n_faces == 1


def test_a_ply_of_points_is_a_point_cloud_not_a_mesh(tmp_path):
    p = tmp_path / "points.ply"
    p.write_bytes(labelled_points_bytes(TRI_V, np.tile([0, 0, 1.0], (3, 1)), np.zeros((3, 3), np.uint8), np.zeros(3, np.uint8)))
    assert find_source(p)[0].name == "point_cloud"
    with pytest.raises(ConfigError, match="points.ply: a point cloud without faces"):
        gw.load_scene(p)


def test_a_gaussian_splat_ply_goes_to_the_splat_slot(tmp_path):
    props = "".join(f"property float {n}\n" for n in ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity",
                                                      "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"])
    p = tmp_path / "splat.ply"
    p.write_bytes(f"ply\nformat binary_little_endian 1.0\nelement vertex 1\n{props}end_header\n".encode() + bytes(14 * 4))
    assert find_source(p)[0].name == "splat"


def test_a_dataset_folder_is_a_capture_and_any_other_folder_a_run(tmp_path):
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "transforms.json").write_text(json.dumps({"frames": []}))
    assert find_source(ds)[0].name == "capture"
    other = tmp_path / "other"
    other.mkdir()
    assert find_source(other)[0].name == "run"
    with pytest.raises(ConfigError, match="not a scene run folder"):
        gw.load_scene(other)


@pytest.mark.parametrize("layout", ["colmap", "split"])
def test_a_colmap_or_split_transforms_folder_given_as_a_scene_says_to_reconstruct_it(tmp_path, layout):
    ds = tmp_path / "capture"
    if layout == "colmap":
        (ds / "sparse" / "0").mkdir(parents=True)
        for name in ("cameras.bin", "images.bin"):
            (ds / "sparse" / "0" / name).write_bytes(bytes(8))
    else:
        ds.mkdir()
        (ds / "transforms_train.json").write_text(json.dumps({"frames": []}))
    assert find_source(ds)[0].name == "image_dataset"
    with pytest.raises(ConfigError, match=r"capture: posed images without a mesh; reconstruct them first "
                                          r"\(geoweather reconstruct .*capture --out RUN\)") as e:
        gw.load_scene(ds)
    assert "\n" not in str(e.value)
    (ds / "field.json").write_text("{}")  # a run folder that happens to hold a model stays a run
    assert find_source(ds)[0].name == "run"


def test_specs_no_source_claims_keep_their_one_line_errors(tmp_path):
    with pytest.raises(ConfigError, match="no such scene"):
        gw.load_scene(tmp_path / "missing.obj")
    (tmp_path / "notes.txt").write_text("hi")
    with pytest.raises(ConfigError, match=r"notes.txt: not a mesh \(.ply"):
        gw.load_scene(tmp_path / "notes.txt")
    assert Spec("synthetic:plane").path is None and not Spec(str(tmp_path / "missing")).is_dir


def test_one_call_registers_a_source_and_a_name_replaces_in_place(monkeypatch, tmp_path):
    monkeypatch.setattr(registry, "SOURCES", list(SOURCES))
    monkeypatch.setattr("geoweather.scene.sources.SOURCES", registry.SOURCES)
    plane = gw.load_scene("synthetic:plane")
    register_source("toy", sniff=lambda spec: spec.text == "toy:", load=lambda spec, *, backend: plane, before="mesh")
    names = [s.name for s in registry.SOURCES]
    assert names.index("toy") == names.index("mesh") - 1
    assert gw.load_scene("toy:") is plane
    register_source("splat", sniff=lambda spec: False, load=lambda spec, *, backend: plane)  # fill the slot
    assert [s.name for s in registry.SOURCES] == names
    with pytest.raises(KeyError):
        register_source("x", sniff=lambda spec: False, load=lambda spec, *, backend: plane, before="nope")


def test_an_unknown_ray_backend_is_one_line_at_load_not_a_traceback_at_the_first_ray():
    import pytest

    from geoweather.config import ConfigError
    from geoweather.scene.sources import load_scene

    with pytest.raises(ConfigError, match="backend: one of auto, open3d"):
        load_scene("synthetic:plane", backend="gpu9000")


def test_a_synthetic_street_too_detailed_to_build_is_refused_with_the_estimate():
    import pytest

    from geoweather.config import ConfigError
    from geoweather.scene.sources import load_scene

    with pytest.raises(ConfigError, match=r"scene: synthetic:street at detail 1e\+09 \(~2.1e\+22 triangles\) needs ~"):
        load_scene("synthetic:street?detail=1e9")  # was a MemoryError ("out of memory") in the builder
    with pytest.raises(ConfigError, match="scene: seed must be in 0.."):
        load_scene("synthetic:street?seed=-1")
