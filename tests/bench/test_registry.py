"""The bench finds a weather room's entries by the room's name (`registry.entry_modules`)."""
import importlib
import pkgutil

import geoweather.weather as weather
from geoweather.bench import registry


def test_every_room_with_a_bench_module_is_found_and_no_other():
    rooms = {m.name for m in pkgutil.iter_modules(weather.__path__) if m.ispkg}
    found = registry.room_modules()
    assert "geoweather.bench.flood" in found and "geoweather.bench.snow" in found
    for name in found:
        assert name.rsplit(".", 1)[1] in rooms
    # a room with no bench module of its own (media: fog's rows are core's) is skipped, not an error
    assert "geoweather.bench.media" not in found


def test_a_new_room_with_a_bench_module_is_found_without_a_list(monkeypatch, tmp_path):
    # a room folder hail/ under geoweather.weather and geoweather/bench/hail.py: found by name
    room = tmp_path / "weather" / "hail"
    room.mkdir(parents=True)
    (room / "__init__.py").write_text("")
    bench = tmp_path / "bench"
    bench.mkdir()
    (bench / "hail.py").write_text("")
    monkeypatch.setattr(weather, "__path__", [*weather.__path__, str(tmp_path / "weather")])
    import geoweather.bench as bench_pkg

    monkeypatch.setattr(bench_pkg, "__path__", [*bench_pkg.__path__, str(bench)])
    importlib.invalidate_caches()
    assert "geoweather.bench.hail" in registry.room_modules()


def test_entry_modules_load_every_group():
    for mod in registry.entry_modules():
        importlib.import_module(mod)
    groups = {g for g, _ in registry.ENTRIES}
    assert {"flood", "snow", "fog", "rain", "frame", "rays"} <= groups


def test_the_all_in_one_rows_take_their_weathers_from_one_list():
    """The splat bench's `all` row is compared (PSNR) with the mesh bench's all-four frame: both
    take `registry.all_weathers` (flood + snow + fog at 80 m + rain, fresh each call)."""
    from geoweather.bench import core, registry, splats
    from geoweather.weather import Flood, Fog, Rain, Snow

    a, b = registry.all_weathers(), registry.all_weathers()
    assert [type(w) for w in a] == [Flood, Snow, Fog, Rain] and a[2].visibility_m == 80
    assert all(x is not y for x, y in zip(a, b))
    for module in (core, splats):
        assert module.all_weathers is registry.all_weathers
