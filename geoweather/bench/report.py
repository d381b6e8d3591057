"""`geoweather bench --report DIR`: a page a user reads (report.md) with PNG plots (matplotlib, Agg).

- For each approximation family, time against error on log axes, the default marked and the
  converged reference's own cost drawn as a line, with a sentence on where the default sits on
  its curve (`knee_verdict`).
- The frame time of each weather, stage by stage, beside the Embree floor of its rays.
- The field's held-out PSNR against training time (from a run's metrics.jsonl when given).
- Where it was measured: machine, load average, versions, commit.

It reads only rows (`BenchResult`) and the run summary, so a recorded JSON re-renders it
(`geoweather bench --report DIR --from bench.json`) without measuring anything.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from ..config import ConfigError
from .registry import BenchResult


@dataclass(frozen=True)
class Family:
    """Rows `prefix*` (minus `exclude`) are one curve; `default` the row the code uses by
    default; `reference` the row (or a key of the rows' extra, in seconds) giving the converged
    reference's cost."""

    key: str
    title: str
    prefix: str
    default: str | None
    reference_row: str | None = None
    reference_key: str | None = None
    exclude: tuple[str, ...] = ()
    why: str = ""


def current_defaults() -> dict[str, str]:
    """The row name of each family's default, read from the code's own defaults."""
    out = {}
    try:
        from ..weather import Flood

        fl = Flood()
        rule = "climatenerf_5pts" if fl.lobe_rule == "climatenerf" else f"stratified_{fl.lobe_points}pts"
        b = fl.lobe_block  # the bench's 640 x 360 demo view keeps the configured block (`flood.lobe_block_for`)
        out["reflection"] = f"flood/reflection/{rule}" + (f"_interleaved_{b}x{b}" if fl.sigma_interleave and b > 1 else "")
        out["aa"] = f"flood/aa/adaptive_budget{fl.aa_budget:g}_k{fl.aa_samples}"
        out["interface-scale"] = ("flood/interface_scale/full_rate" if fl.interface_scale == 1 else
                                  f"flood/interface_scale/scale{fl.interface_scale}_tol{fl.interface_tolerance:.4g}")
    except Exception:  # noqa: BLE001 - a report still renders without the defaults it cannot read
        pass
    try:
        from ..weather import Snow

        out["snow-visibility"] = f"snow/visibility_k{Snow().visibility_rays}"
    except Exception:  # noqa: BLE001
        pass
    try:
        from ..scene.field_scene import BandConfig

        out["field-band"] = f"field-band/band_{BandConfig().n_samples}"
    except Exception:  # noqa: BLE001
        pass
    try:
        from ..raster.gaussians import RasterSettings

        out["raster"] = f"k{RasterSettings().sigma_cutoff:g}"
    except Exception:  # noqa: BLE001
        pass
    try:
        from ..physics.splashes import RippleField

        n = RippleField().profile_samples
        out["ripple-water"] = f"flood/ripple_profile/water/samples{n}"
        out["ripple-unfiltered"] = f"flood/ripple_profile/unfiltered/samples{n}"
    except Exception:  # noqa: BLE001
        pass
    out["fog"] = "fog/analytic"
    out["snow-cover"] = "snow/cover_marching_cubes"
    return out


KNEE_REVIEW = {
    "reflection": (
        "Knee review (issue 16; loaded 2-core figures, demo view, 2000 water pixels against 4096 rays): relative "
        "RMSE by reflection rays a water pixel, interleaved: 2 rays (5 stratified points) 9.4 %, 3 (9) 6.1 %, "
        "4 (13) 5.1 %, 5 (17) 4.3 %, 7 (25) 3.5 %; ClimateNeRF's 5 sigma points 11.2 % at 2 rays, 11.2 % at "
        "5. The old default (the 5 sigma points, interleaved) was off its curve: the stratified 5-point rule "
        "costs the same and is more accurate. Shared over 4 x 4 pixel windows: 2 rays (17 points) 4.7 %, 3 rays "
        "(33) 3.7 % (fixed 4 x 4 blocks: 5.1 % and 4.3 %): the default, 17 points over 4 x 4 windows, meets "
        "issue 16's 5 % target at 2 rays, where 2 x 2 needed 5 (4.3 %); 33 points buy 1 point of error for "
        "one more ray. "
        "Monte Carlo rows are timed on the 2000-pixel subset and scaled to all water pixels."),
    "aa": (
        "Knee review: the default budget 0.005 (k = 4) is before the knee by the elasticity rule (0.02 and the "
        "uniform 2 x 2 frame buy error at better than Monte Carlo's rate in the loaded run), but those steps are "
        "within the timing noise of a loaded machine (budget 0.005 timed faster than no anti-aliasing at all) "
        "and uniform 2 x 2 costs 4x the frame's rays: the default stays; re-judge on the lead's quiet run."),
    "interface-scale": (
        "Knee review (loaded, load 5-6, numba on one core, ONE view: bench camera 1): with the mirror-face "
        "guard (a pixel is filled only where its own mirror ray hits its grid neighbours' face: without it a "
        "thin reflected line between grid pixels broke into dashes, 74 codes off) scale 2 at the 2/255 "
        "tolerance casts 1.028x the full rate's rays (855k against 832k: the probe only for the pixels it may "
        "fill, the grid's faces from its own shading pass; 0.893x before the guard; labels instead of faces "
        "gave 0.978x but let the thin line through), at relative "
        "RMSE 4.99 % against 5.06 % off every lobe point at every pixel (within noise), and no time (0.37 s "
        "both, one repeat; before the guard process CPU 0.96-1.01x in three runs of 16 interleaved frames, "
        "1.08x in the all-four frame). Below about 2/255 the refined pixels' sparse windows (4.3 rays a pixel, "
        "not 3) cost more rays than scale 1 even without the guard. The interface's work outside Embree is per "
        "water pixel (crossings, gathers, screen lookups), not per ray, so fewer rays would not have shown "
        "either. The default stays 1, the full rate: scale 2 is not faster, and the timings that rank the "
        "tolerances are within noise."),
    "snow-visibility": (
        "Knee review: the error falls as Monte Carlo's (elasticity ~0.5 at every step: 1/sqrt(k) for k x the "
        "rays), so the curve has no knee; k = 8 stays, set by the snow prepare budget (issue 16: <= 3 s) with a "
        "mean |V_8 - V_512| of 0.005 (visibility in [0, 1])."),
    "snow-cover": ("Knee review: the marching-cubes cover is the knee: ~100x faster than sphere tracing for an "
                   "error of 0.5 % of the pixels."),
    "field-band": "Knee review: not re-judged in this session (the field groups were not run).",
    "raster": (
        "Knee review: k = 3 sigma is on the curve but before the knee by the elasticity rule (k = 4 takes ~27 % "
        "more raster time for ~30x less error), and it stays: its max error (0.004 of linear premultiplied colour at "
        "40k streaks) is about one 8-bit step in the mid-tones, and the rain frame (>= 5 fps target, not met) "
        "would pay for the wider footprint."),
    "ripple": (
        "Knee review: the table's error is bounded by h^2/8 |f''| (<= 1.4e-4 degrees with 4 overlapping slots "
        "unfiltered at 4096 samples, tested), far below a visible normal change, and its cost is the reads, not "
        "the table's size (session 9, loaded: exact 64.0 ms, 4096 samples 23.6 ms at 6.3e-5 degrees on the "
        "demo frame's water); the verdict below is the elasticity rule's on this run's rows. 4096 stays for its "
        "stated bound."),
    "fog": "Knee review: the closed form is the fastest row and exact up to the reference's own quadrature error.",
}
"""Each family's default judged against its measured curve (issue 16): why it sits where it does."""


def families(defaults: dict[str, str]) -> list[Family]:
    return [
        Family("reflection", "Glossy water reflection (SG lobe)", "flood/reflection/", defaults.get("reflection"),
               reference_row="flood/reflection/reference_mc_", exclude=("flood/reflection/reference_mc_",),
               why="Quadrature of the SG lobe against a converged Monte Carlo of the same lobe; relative RMSE "
                   "of reflected radiance. ClimateNeRF's 5 sigma points, and the stratified rule (equal-mass "
                   "strata of the lobe on a spiral) at 5-33 points; interleaving shares the side points over 2x2 "
                   "or 4x4 pixels (1 + (points - 1) / B^2 rays a pixel). " + KNEE_REVIEW["reflection"]),
        Family("aa", "Anti-aliasing of the water", "flood/aa/", defaults.get("aa"), reference_row="flood/aa/reference_8x8",
               exclude=("flood/aa/reference_8x8",),
               why="Adaptive supersampling of water pixels (budget, k sub-rays) and uniform s x s against an 8x8 frame. " + KNEE_REVIEW["aa"]),
        Family("interface-scale", "Water's secondary rays on a coarser grid", "flood/interface_scale/",
               defaults.get("interface-scale"), reference_key="reference_s",
               why="The reflected and refracted rays of every 2nd pixel row and column, filled in between where "
                   "the grid pixels agree within the tolerance (display sRGB), against every lobe point at every "
                   "pixel; relative RMSE of the frame on water. " + KNEE_REVIEW["interface-scale"]),
        Family("snow-visibility", "Snow: fall visibility from k rays", "snow/visibility_k", defaults.get("snow-visibility"),
               reference_key="reference_s", why="Jittered occlusion rays per surface point against 512 rays. " + KNEE_REVIEW["snow-visibility"]),
        Family("snow-cover", "Snow cover surface", "snow/cover_", defaults.get("snow-cover"),
               reference_row="snow/cover_dense_reference", exclude=("snow/cover_dense_reference",),
               why="Marching-cubes cover (Embree) and sphere tracing against dense marching of the same density. " + KNEE_REVIEW["snow-cover"]),
        Family("field-band", "Field: narrow band around the mesh hit", "field-band/band_", defaults.get("field-band"),
               reference_row="field-band/full-volume",
               why="Samples in the band (two extraction voxels wide) against full volume rendering, fine steps. " + KNEE_REVIEW["field-band"]),
        Family("raster", "Particles: Gaussian cut-off", "particles/rasterize/", defaults.get("raster"),
               why="Rasterizer footprint cut-off (k sigma) and streak count against the exact per-pixel sum. " + KNEE_REVIEW["raster"]),
        Family("ripple-water", "Rain ripples on the flood's water: tabulated ring profile", "flood/ripple_profile/water/",
               defaults.get("ripple-water"), reference_row="flood/ripple_profile/water/exact",
               exclude=("flood/ripple_profile/water/exact",),
               why="The ring profile read from a table of n samples against the exact per-ring sum, on the demo "
                   "frame's water through its pixels' footprints; max normal angle, degrees. " + KNEE_REVIEW["ripple"]),
        Family("ripple-unfiltered", "Rain ripples, unfiltered (a puddle's worst case)", "flood/ripple_profile/unfiltered/",
               defaults.get("ripple-unfiltered"), reference_row="flood/ripple_profile/unfiltered/exact",
               exclude=("flood/ripple_profile/unfiltered/exact",),
               why="As above on dense points with no footprint filter and 4 slots. " + KNEE_REVIEW["ripple"]),
        Family("fog", "Fog optical depth", "fog/", defaults.get("fog"),
               why="Closed-form optical depth against midpoint quadrature of the same medium. " + KNEE_REVIEW["fog"]),
    ]


def _family_rows(rows: list[BenchResult], fam: Family) -> list[BenchResult]:
    return [r for r in rows if r.name.startswith(fam.prefix) and not any(r.name.startswith(e) for e in fam.exclude)
            and r.error is not None and r.time_s > 0 and not r.name.endswith("/error")]


def _is_default(r: BenchResult, fam: Family) -> bool:
    if fam.default is None:
        return False
    if fam.key == "raster":  # the default cut-off at every streak count
        return r.name.endswith("/" + fam.default)
    return r.name == fam.default


def _short(name: str, fam: Family) -> str:
    """The name past the family's folder: snow/visibility_k8 -> visibility_k8."""
    head = fam.prefix.rsplit("/", 1)[0] + "/"
    return name[len(head):] if name.startswith(head) else name


def _reference_time(rows: list[BenchResult], fam: Family, members: list[BenchResult]) -> float | None:
    if fam.reference_row:
        for r in rows:
            if r.name.startswith(fam.reference_row) and r.time_s > 0:
                return r.time_s
    if fam.reference_key:
        ts = [m.extra.get(fam.reference_key) for m in members if isinstance(m.extra.get(fam.reference_key), (int, float))]
        if ts:
            return float(max(ts))
    return None


def _err(r: BenchResult) -> float:
    """The error a family is plotted with: the relative RMSE where a row reports one."""
    v = r.extra.get("rel_rmse")
    return float(v) if isinstance(v, (int, float)) else float(r.error)


KNEE_ELASTICITY = 0.5
"""Past the knee, a doubling of the cost buys less than Monte Carlo's 1/sqrt(2) of the error."""


def knee_verdict(points: list[tuple[str, float, float]], default: str | None) -> str:
    """Where the default sits on its time-error curve. points: (name, time_s, error).

    The Pareto front (no other point both faster and more accurate) is walked in time order; at
    each step the elasticity e = -dlog(error) / dlog(time) says what more cost buys: e = 0.5 is
    Monte Carlo's rate (4x the time for half the error). The knee is the last point reached by a
    step with e >= KNEE_ELASTICITY: past it, error falls more slowly than by plain averaging."""
    pts = [(n, t, max(e, 1e-12)) for n, t, e in points if t > 0]
    if default is None or not any(n == default for n, _, _ in pts):
        return "the default has no row in this run."
    front = sorted((p for p in pts if not any(q[1] <= p[1] and q[2] < p[2] or q[1] < p[1] and q[2] <= p[2] for q in pts)),
                   key=lambda p: p[1])
    d = next(p for p in pts if p[0] == default)
    if d not in front:
        better = [p for p in pts if p[1] <= d[1] and p[2] <= d[2] and p != d]
        b = min(better, key=lambda p: p[2])
        return (f"off its curve: {b[0]} is both at least as fast ({b[1] * 1e3:.3g} ms vs {d[1] * 1e3:.3g} ms) and "
                f"at least as accurate ({b[2]:.3g} vs {d[2]:.3g}).")
    knee = front[0]
    steps = []
    for a, b in zip(front, front[1:]):
        dt = math.log(b[1] / a[1])
        e = -math.log(b[2] / a[2]) / dt if dt > 0 else math.inf
        steps.append((a, b, e))
        if e >= KNEE_ELASTICITY:
            knee = b
    i = front.index(d)
    parts = []
    if i > 0:
        a, _, e = steps[i - 1]
        parts.append(f"from {a[0]} it costs x{d[1] / a[1]:.2g} the time for x{a[2] / d[2]:.2g} less error (elasticity {e:.2g})")
    if i < len(front) - 1:
        _, b, e = steps[i]
        parts.append(f"going on to {b[0]} would cost x{b[1] / d[1]:.2g} the time for x{d[2] / b[2]:.2g} less error (elasticity {e:.2g})")
    where = "at the knee" if knee[0] == d[0] else (f"past the knee (the knee is {knee[0]})" if front.index(knee) < i
                                                   else f"before the knee (the knee is {knee[0]})")
    return f"{where}: " + "; ".join(parts) + "." if parts else f"{where}."


def _plot_family(rows, fam: Family, path: Path) -> tuple[str, list[BenchResult], float | None] | None:
    members = _family_rows(rows, fam)
    if not members:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t_ref = _reference_time(rows, fam, members)
    fig, ax = plt.subplots(figsize=(7.5, 4.8), dpi=110)
    positive = [_err(r) for r in members if _err(r) > 0]
    floor = min(positive) / 3 if positive else 1e-9
    for r in members:
        e = _err(r)
        y = e if e > 0 else floor
        dflt = _is_default(r, fam)
        ax.scatter(r.time_s * 1e3, y, s=110 if dflt else 34, marker="*" if dflt else ("v" if e <= 0 else "o"),
                   color="crimson" if dflt else "tab:blue", zorder=3, edgecolor="k" if dflt else "none")
        ax.annotate(_short(r.name, fam) + (" (default)" if dflt else ""), (r.time_s * 1e3, y), textcoords="offset points",
                    xytext=(5, 4), fontsize=7.5, color="crimson" if dflt else "0.2")
    if t_ref:
        ax.axvline(t_ref * 1e3, color="0.35", ls="--", lw=1)
        ax.annotate(f"reference: {t_ref * 1e3:.3g} ms", (t_ref * 1e3, ax.get_ylim()[1]), textcoords="offset points",
                    xytext=(-4, -12), ha="right", fontsize=8, color="0.3")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("time (ms, median)")
    metric = "relative RMSE" if any("rel_rmse" in r.extra for r in members) else members[0].error_metric
    ax.set_ylabel(metric if len(metric) < 45 else metric[:42] + "...")
    ax.set_title(fam.title, fontsize=11)
    ax.grid(True, which="both", alpha=0.25)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return metric, members, t_ref


FRAME_PREFIXES = ("frame/", "flood/frame/", "rain/street_", "snow/frame_")


def _plot_frames(rows: list[BenchResult], path: Path) -> list[BenchResult]:
    """Stacked stage times per weather's frame, with the Embree floor of its rays as a tick."""
    frames = [r for r in rows if r.name.startswith(FRAME_PREFIXES) and isinstance(r.extra.get("stages_ms"), dict)]
    if not frames:
        return []
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    stages = []
    for r in frames:
        for k in r.extra["stages_ms"]:
            if k not in stages:
                stages.append(k)
    cmap = plt.get_cmap("tab20")
    fig, ax = plt.subplots(figsize=(9, 0.55 * len(frames) + 1.8), dpi=110)
    for i, r in enumerate(frames):
        left = 0.0
        for j, k in enumerate(stages):
            v = float(r.extra["stages_ms"].get(k, 0.0) or 0.0)
            if v > 0:
                ax.barh(i, v, left=left, color=cmap(j % 20), label=k if i == next(
                    ii for ii, rr in enumerate(frames) if rr.extra["stages_ms"].get(k)) else None)
                left += v
        fl = r.extra.get("embree_floor_ms")
        if isinstance(fl, (int, float)):
            ax.plot([fl, fl], [i - 0.42, i + 0.42], color="k", lw=2.5)
            ax.annotate(f"floor {fl:.0f} ms", (fl, i + 0.3), fontsize=7, xytext=(3, 0), textcoords="offset points")
        ax.annotate(f"frame {r.time_s * 1e3:.0f} ms", (left, i), fontsize=7.5, xytext=(3, -3), textcoords="offset points")
    ax.set_xlim(0, ax.get_xlim()[1] * 1.12)  # room for the labels
    ax.set_yticks(range(len(frames)))
    ax.set_yticklabels([r.name for r in frames], fontsize=8)
    ax.invert_yaxis()
    ax.set_xlabel("ms per frame (stages, medians); black tick: Embree floor of the frame's rays")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0))  # beside the bars, not over them
    ax.grid(True, axis="x", alpha=0.25)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return frames


def psnr_curve(rows: list[BenchResult], run_log: str | None) -> tuple[list[float], list[float], str] | None:
    """(train minutes, held-out PSNR dB, source) from RUN/metrics.jsonl, else from the
    field-recon row's recorded curve."""
    if run_log:
        p = Path(run_log)
        p = p / "metrics.jsonl" if p.is_dir() else p
        xs, ys = [], []
        try:
            text = p.read_text()
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{p}: cannot read the run log ({e})") from None
        for n, line in enumerate(text.splitlines(), 1):
            try:
                h = json.loads(line)
            except json.JSONDecodeError:
                raise ConfigError(f"{p}:{n}: not a JSON line") from None
            if not isinstance(h, dict):
                continue
            if "psnr_heldout" in h and "train_s" in h:
                xs.append(h["train_s"] / 60)
                ys.append(h["psnr_heldout"])
        if xs:
            return xs, ys, str(p)
    for r in rows:
        if r.name == "field-recon/psnr_heldout" and isinstance(r.extra.get("psnr_vs_minutes"), dict):
            items = sorted((float(k.rstrip("min")), float(v)) for k, v in r.extra["psnr_vs_minutes"].items())
            return [a for a, _ in items], [b for _, b in items], "field-recon row (GEOWEATHER_FIELD_RUN)"
    return None


def _plot_psnr(curve, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xs, ys, src = curve
    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    ax.plot(xs, ys, "o-", ms=3)
    ax.set_xlabel("training time (min)")
    ax.set_ylabel("held-out PSNR (dB, sRGB)")
    ax.set_title(f"Field: held-out PSNR against training time\n{src}", fontsize=9)
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _md_table(header: list[str], body: list[list[str]]) -> str:
    header = [h.replace("|", "\\|") for h in header]
    body = [[c.replace("|", "\\|") for c in b] for b in body]
    return "\n".join(["| " + " | ".join(header) + " |", "|" + "---|" * len(header)] + ["| " + " | ".join(b) + " |" for b in body])


def write_report(rows: list[BenchResult], summary: dict, out: Path, *, run_log: str | None = None) -> Path:
    """Write out/report.md and its PNGs; -> the page's path."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    defaults = {**current_defaults(), **(summary.get("defaults") or {})}
    m = summary.get("machine", {})
    v = summary.get("versions", {})
    lines = ["# geoweather bench report", ""]
    load = m.get("load_avg_1_5_15")
    lines += [f"- measured: {summary.get('date_utc', '?')} UTC, commit `{summary.get('commit', '?')}`"
              + (" — **quick (smoke) run: sizes are tiny, figures mean nothing**" if summary.get("quick") else ""),
              f"- machine: {m.get('platform', '?')}, {m.get('cpu_count', '?')} cores; load average (1/5/15 min) at the end: {load}",
              "- versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val),
              f"- took {summary.get('took_s', 0):.0f} s" if summary.get("took_s") else "- (re-rendered from a recorded JSON)",
              ""]
    if summary.get("groups"):
        lines.append("Groups: " + ", ".join(f"{g} ({s})" for g, s in summary["groups"].items()) + ".")
        for r in rows:
            if r.name.endswith("/error"):
                lines.append(f"\n**{r.name}**: `{r.extra.get('failed', '?')}`")
    lines += ["", "## Time against error", ""]
    for fam in families(defaults):
        png = out / f"family_{fam.key}.png"
        res = _plot_family(rows, fam, png)
        if res is None:
            continue
        metric, members, t_ref = res
        pts = [(r.name, r.time_s, _err(r)) for r in members]
        if fam.key == "raster":  # one curve per count: the verdict on the count with a cut-off sweep
            counts = {}
            for r in members:
                counts.setdefault(r.name.split("/")[2], []).append(r)
            swept = max(counts.values(), key=len)
            pts = [(r.name, r.time_s, _err(r)) for r in swept]
            dname = next((r.name for r in swept if _is_default(r, fam)), None)
        else:
            dname = fam.default
        lines += [f"### {fam.title}", "", fam.why, "", f"![{fam.key}]({png.name})", ""]
        body = [[("**" if _is_default(r, fam) else "") + _short(r.name, fam) + ("** (default)" if _is_default(r, fam) else ""),
                 f"{r.time_s * 1e3:.3g}", f"{_err(r):.3g}"] for r in members]
        lines += [_md_table(["variant", "ms", metric], body), ""]
        if t_ref:
            lines.append(f"Reference cost: {t_ref * 1e3:.4g} ms.")
        lines += [f"Default: {knee_verdict(pts, dname)}", ""]
    frames = _plot_frames(rows, out / "frames.png")
    if frames:
        lines += ["## Frame time by weather, beside its Embree floor", "", "![frames](frames.png)", ""]
        body = []
        for r in frames:
            fl = r.extra.get("embree_floor_ms")
            ratio = r.extra.get("frame_over_floor")
            body.append([r.name, f"{r.time_s * 1e3:.0f}", f"{1 / r.time_s:.1f}" if r.time_s > 0 else "-",
                         f"{fl:.0f}" if isinstance(fl, (int, float)) else "-",
                         f"{ratio:.2f}" if isinstance(ratio, (int, float)) else "-"])
        lines += [_md_table(["frame", "ms", "fps", "Embree floor ms", "frame / floor"], body), ""]
    curve = psnr_curve(rows, run_log)
    lines += ["## Field: held-out PSNR against training time", ""]
    if curve:
        _plot_psnr(curve, out / "field_psnr.png")
        lines += ["![psnr](field_psnr.png)", "", f"Last: {curve[1][-1]:.2f} dB after {curve[0][-1]:.1f} min ({curve[2]}).", ""]
    else:
        lines += ["No training log: give `--run-log RUN` (a `geoweather reconstruct` run) or set GEOWEATHER_FIELD_RUN "
                  "for the field-recon group.", ""]
    lines += ["## All rows", "", "```"]
    from .cli import format_table

    lines += [format_table(rows), "```", ""]
    page = out / "report.md"
    from ..io.atomic import atomic_write_text

    atomic_write_text(page, "\n".join(lines))
    return page
