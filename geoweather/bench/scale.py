"""Bench entries of scale-out (`distribute/`): a long fog + rain run's resident memory, serial
and on two workers; the throughput of `--workers 2` against the serial run; which stages of a
frame use a second thread; what a worker costs to start, shipping the prepared weather against
preparing it in every worker; and a projection for N machines from the measured times.

Throughput on a machine others share says little (the scheduler's share of the cores, not the
code, sets it): each row records the load average it ran under.
"""
from __future__ import annotations

import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from .registry import BenchContext, BenchResult, entry, load_avg_1min

LONG_RUN_FRAMES = 1000
LONG_RUN_SIZE = (320, 180)
QUICK_FRAMES = 40
MEMORY_MARK = "after_50"
QUICK_MEMORY_MARK = "after_10"
MEMORY_TOLERANCE = 0.10
"""The issue's target: resident memory at the end within 10 % of memory after frame 50."""
PROJECTED_MACHINES = (1, 2, 4, 8, 16, 64)


def _load() -> float | None:
    load = load_avg_1min()
    return None if load is None else round(load, 2)


def _fog_rain():
    from ..weather import Fog, Rain

    return [Fog(visibility_m=80.0), Rain()]


def _run(ctx: BenchContext, out: Path, *, frames: int, size, weather, workers=None, pool=None) -> tuple[dict, float]:
    """One run into `out` -> (its manifest, wall seconds of the whole call)."""
    from ..api import simulate

    t0 = time.perf_counter()
    simulate(ctx.scene_source, weather, resolution=size, n_frames=frames, out=out, overwrite=True, video=False,
             progress=False, keep_frames=False, workers=workers, pool=pool)
    wall = time.perf_counter() - t0
    return json.loads((out / "manifest.json").read_text()), wall


def _scratch(name: str) -> Path:
    return Path(tempfile.mkdtemp(prefix=f"geoweather-bench-{name}-"))


def _flatness(mem: dict, mark: str = MEMORY_MARK) -> float | None:
    """|end / after frame 50 - 1| of one process's memory trace (None without the mark)."""
    ref = mem.get(mark)
    return abs(mem["end"] / ref - 1.0) if ref else None


@entry("scale")
def bench_long_run(ctx: BenchContext) -> list[BenchResult]:
    """A 1,000-frame fog + rain run at 320x180 (--quick: 40 frames at 64x36, memory after frame 10), serial and on two
    workers: each process's resident memory after frame 50 and at the end (target: within 10 %),
    and the frames per second of each (steady: between 10 % and 90 % of the frames; target for
    two workers: >= 1.7x the serial run where frames are single-threaded-bound, measured quiet)."""
    frames = QUICK_FRAMES if ctx.quick else LONG_RUN_FRAMES
    size = (ctx.width, ctx.height) if ctx.quick else LONG_RUN_SIZE
    root = _scratch("scale")
    out = []
    try:
        load0 = _load()
        serial, wall_1 = _run(ctx, root / "serial", frames=frames, size=size, weather=_fog_rain())
        load1 = _load()
        two, wall_2 = _run(ctx, root / "workers2", frames=frames, size=size, weather=_fog_rain(), workers=2)
        load2 = _load()
    finally:
        shutil.rmtree(root, ignore_errors=True)
    label = f"{frames}f_{size[0]}x{size[1]}"
    mark = QUICK_MEMORY_MARK if ctx.quick else MEMORY_MARK
    what = f"|RSS end / {mark.replace('_', ' frame ')} - 1|"
    mem1 = serial["rendered"]["memory"]["driver_rss_mb"]
    out.append(BenchResult(f"scale/memory/{label}/serial", wall_1, _flatness(mem1, mark), what,
                           f"target <= {MEMORY_TOLERANCE:g}", {"rss_mb": mem1, "load_avg": [load0, load1]}))
    mem2 = two["rendered"]["memory"]
    out.append(BenchResult(f"scale/memory/{label}/workers2_driver", wall_2, _flatness(mem2["driver_rss_mb"], mark),
                           what, f"target <= {MEMORY_TOLERANCE:g}",
                           {"rss_mb": mem2["driver_rss_mb"], "load_avg": [load1, load2]}))
    for k, (pid, m) in enumerate(sorted(mem2["worker_rss_mb"].items())):
        out.append(BenchResult(f"scale/memory/{label}/workers2_worker{k}", wall_2, _flatness(m, mark),
                               what + " (its own frames)", f"target <= {MEMORY_TOLERANCE:g}", {"rss_mb": m}))
    fps1, fps2 = serial["timings"]["steady_fps"], two["timings"]["steady_fps"]
    ratio = fps2 / fps1 if fps1 and fps2 else None
    dist = two["rendered"]["distribution"]
    out.append(BenchResult(f"scale/throughput/{label}/serial", 1.0 / fps1 if fps1 else wall_1, None, "", "", {
        "steady_fps": fps1, "run_fps": frames / wall_1, "wall_s": wall_1,
        "frame_median_ms": serial["timings"]["per_frame_median_s"]["frame"] * 1e3, "load_avg": [load0, load1]}))
    out.append(BenchResult(f"scale/throughput/{label}/workers2", 1.0 / fps2 if fps2 else wall_2,
                           None if ratio is None else max(0.0, 1.7 - ratio), "max(0, 1.7 - speed-up)",
                           "serial steady frames/s (target: speed-up >= 1.7, quiet machine)", {
        "speedup_steady": ratio, "speedup_run": wall_1 / wall_2, "steady_fps": fps2, "run_fps": frames / wall_2,
        "wall_s": wall_2, "threads_per_worker": dist["threads_per_worker"],
        "worker_start_s": [w["start_s"] for w in dist["workers"]],
        "worker_setup_s": [w["setup_s"] for w in dist["workers"]], "load_avg": [load1, load2]}))
    out.append(_projection(serial, two, frames, label))
    return out


def _projection(serial: dict, two: dict, frames: int, label: str) -> BenchResult:
    """Wall time of `frames` frames on N machines of this one's cores, from what was measured:
    T(N) = load + BVH + prepare (driver) + worker start + setup + frames x (frame time on one
    thread) / (N x cores). One thread's frame time is the two workers' steady rate read back per
    worker. Ray's start and the job's transfer (job_mb over the network) come on top."""
    from ..distribute import available_cores

    t = serial["timings"]
    dist = two["rendered"]["distribution"]
    cores = available_cores()
    per_frame_1t = 2.0 / two["timings"]["steady_fps"] if two["timings"].get("steady_fps") else t["per_frame_median_s"]["frame"]
    fixed = t["load_scene_s"] + t["build_bvh_s"] + sum(v for k, v in t.items() if k.startswith("prepare:"))
    start = max((w["start_s"] or 0.0) + (w["setup_s"] or 0.0) for w in dist["workers"])
    proj = {}
    for n in PROJECTED_MACHINES:
        wall = fixed + start + frames * per_frame_1t / (n * cores)
        proj[f"{n}_machines"] = {"wall_s": round(wall, 1), "fps": round(frames / wall, 2)}
    big = frames * 100
    proj_big = {f"{n}_machines": round(big / (fixed + start + big * per_frame_1t / (n * cores)), 2) for n in PROJECTED_MACHINES}
    return BenchResult(f"scale/projection/{label}", per_frame_1t, None, "", "T(N) = fixed + start + F * f1 / (N * cores)", {
        "frame_1thread_s": per_frame_1t, "fixed_s": fixed, "worker_start_setup_s": start, "cores_per_machine": cores,
        "job_mb": dist.get("job_mb"), "frames": frames, "projected": proj, f"fps_at_{big}_frames": proj_big})


@entry("scale")
def bench_stage_threads(ctx: BenchContext) -> list[BenchResult]:
    """Which stages of a frame use a second thread: each stage's time on one thread over its time
    on all (interleaved frames of the same run, medians). ~1.0 is single-threaded-bound; the
    cores' count is the ceiling. A loaded machine shows ~1.0 everywhere: read it quiet."""
    from ..api import prepare
    from ..distribute import available_cores
    from ..jit import limit_threads
    from ..render.compositor import render_frame
    from ..weather import Flood, Fog, Snowfall

    scene = ctx.street
    n = 7 if ctx.quick else 25
    w, h = (ctx.width, ctx.height) if ctx.quick else LONG_RUN_SIZE
    cams = scene.default_cameras(n, width=w, height=h)
    cores = available_cores()
    out = []
    try:
        for name, weather in (("fog", [Fog(visibility_m=80.0)]), ("fog_rain", _fog_rain()), ("flood", [Flood()]),
                              ("snowfall", [Snowfall()])):
            tracer, _ = prepare(scene, weather, cams)
            render_frame(tracer, cams[0], t=cams[0].time_s)
            per: dict[int, dict[str, list[float]]] = {1: {}, cores: {}}
            cpu: dict[int, list[float]] = {1: [], cores: []}
            for i in range(1, n):
                for k in ((1, cores) if i % 2 else (cores, 1)):
                    limit_threads(k)
                    c0 = time.process_time()
                    f = render_frame(tracer, cams[i], t=cams[i].time_s, frame_index=i)
                    cpu[k].append(time.process_time() - c0)
                    for stage, v in f.timings.items():
                        per[k].setdefault(stage, []).append(v)
                    per[k].setdefault("frame", []).append(sum(f.timings.values()))
            speed = {s: float(np.median(per[1][s]) / max(np.median(per[cores][s]), 1e-9)) for s in per[1]}
            ms = {s: float(np.median(per[1][s])) * 1e3 for s in per[1]}
            single = sorted(s for s in speed if s != "frame" and speed[s] < 1.2 and ms[s] >= 1.0)
            out.append(BenchResult(f"scale/stage_threads/{name}_{w}x{h}", float(np.median(per[cores]["frame"])), None, "",
                                   f"one thread against {cores}", {
                "speedup": {s: round(v, 2) for s, v in speed.items()}, "ms_one_thread": {s: round(v, 1) for s, v in ms.items()},
                "single_threaded_stages": ", ".join(single) or "none",
                "cpu_ms_per_frame": {"1": float(np.median(cpu[1])) * 1e3, str(cores): float(np.median(cpu[cores])) * 1e3},
                "load_avg": _load()}))
    finally:
        limit_threads(cores)
    return out


@entry("scale")
def bench_worker_start(ctx: BenchContext) -> list[BenchResult]:
    """Two workers' start: spawn to imports done, then setup with the driver's prepared weather
    shipped in the job (unpickle + BVH) against each worker preparing its own (load of the
    weather's preparation on every worker), for fog + rain and for snow cover; time_s is the
    whole run's wall time (24 frames at 160x90, twice each; --quick: fog + rain once, 4 frames at
    64x36), which decides PREPARE_ON."""
    from ..distribute import ProcessPool
    from ..weather import Snow

    frames = 4 if ctx.quick else 24
    size = (ctx.width, ctx.height) if ctx.quick else (160, 90)
    out = []
    root = _scratch("start")
    cases = (("fog_rain", _fog_rain()),) if ctx.quick else (("fog_rain", _fog_rain()), ("snow", [Snow()]))
    order = ("driver", "workers") if ctx.quick else ("driver", "workers", "driver", "workers")  # interleaved
    try:
        for name, weather in cases:
            for prepare_on in order:
                with ProcessPool(2) as pool:
                    pool.prepare_on = prepare_on
                    load = _load()
                    m, wall = _run(ctx, root / f"{name}-{prepare_on}", frames=frames, size=size, weather=weather, pool=pool)
                dist, t = m["rendered"]["distribution"], m["timings"]
                prep = sum(v for k, v in t.items() if k.startswith("prepare:"))
                out.append(BenchResult(f"scale/start/{name}/prepare_on_{prepare_on}", wall, None, "", "", {
                    "worker_start_s": [round(w["start_s"], 2) for w in dist["workers"] if w.get("start_s") is not None],
                    "worker_import_s": [round(w["import_s"], 2) for w in dist["workers"] if w.get("import_s") is not None],
                    # a worker that got no frame before the others finished them never set up: None
                    "worker_setup_s": [round(w["setup_s"], 2) for w in dist["workers"] if w.get("setup_s") is not None],
                    "driver_prepare_s": prep, "driver_bvh_s": t["build_bvh_s"], "load_scene_s": t["load_scene_s"],
                    "pickle_job_s": t["pickle_job_s"], "job_mb": dist["job_mb"], "load_avg": load}))
    finally:
        shutil.rmtree(root, ignore_errors=True)
    return out
