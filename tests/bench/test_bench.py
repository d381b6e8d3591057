from geoweather.bench.cli import format_table, run_bench


def test_fog_entry_reports_analytic_against_quadrature():
    res = {r.name: r for r in run_bench(only=["fog"], quick=True, repeats=1)}
    # Midpoint quadrature converges to the closed form: more steps, smaller error.
    assert res["fog/quadrature_8"].error > res["fog/quadrature_64"].error > res["fog/quadrature_1024"].error
    # ... at midpoint's second order (16x the steps, ~256x smaller), so the limit is the closed form.
    assert res["fog/quadrature_64"].error / res["fog/quadrature_1024"].error > 100
    assert res["fog/analytic"].error < 1e-4
    assert "fog/analytic" in format_table(list(res.values()))


def test_flood_entry_reports_the_interface_against_its_embree_floor():
    from geoweather.bench.flood import bench_flooded_frame
    from geoweather.bench.registry import BenchContext

    rows = {r.name: r for r in bench_flooded_frame(BenchContext(quick=True, repeats=1, width=96, height=54))}
    row = rows["flood/interface/default_96x54"]
    # measured, not asserted: the interface's time, the floor of its own rays, their ratio
    assert row.time_s > 0 and row.extra["embree_floor_ms"] > 0 and row.extra["rays"] > 0
    assert row.extra["over_floor"] == row.time_s * 1e3 / row.extra["embree_floor_ms"]
    assert "over_floor" in format_table(list(rows.values()))
