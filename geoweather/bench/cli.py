"""`geoweather bench`: print a table of time against error, write it as JSON lines as rows arrive,
and (`--report DIR`) render it as a page of plots.

Every group runs on its own: a group that raises is reported as one row `GROUP/error` (the
exception and the tail of its traceback) and the others' rows are kept. With `--json PATH`, the
file is rewritten atomically after every group: one JSON object per row, then (when the run ends)
one `{"summary": ...}` object with the machine, load average, versions and commit. An interrupted
run leaves every row measured before the interruption.
"""
from __future__ import annotations

import argparse
import importlib
import json
import math
import time
import traceback
from pathlib import Path
from typing import Callable, Iterator

from .registry import ENTRIES, BenchContext, BenchResult, entry_modules


def load_entries() -> None:
    """Import every module of entries (`registry.entry_modules`: a weather room's are found by
    its name), which registers them in ENTRIES."""
    for mod in entry_modules():
        importlib.import_module(mod)


def error_row(group: str, fn_name: str, exc: BaseException, elapsed_s: float) -> BenchResult:
    """The row a failing entry leaves: its group, the exception in one line, the traceback's tail."""
    tb = traceback.format_exception(type(exc), exc, exc.__traceback__)
    return BenchResult(f"{group}/error", elapsed_s, None, "", "", {
        "failed": f"{type(exc).__name__}: {exc}", "entry": fn_name, "traceback": "".join(tb[-3:])[-2000:]})


def iter_bench(*, only: list[str] | None = None, quick: bool = False, repeats: int = 5,
               entries: list[tuple[str, Callable]] | None = None) -> Iterator[tuple[str, list[BenchResult]]]:
    """Run each entry in turn; -> (group, its rows) as each finishes. An entry that raises
    yields its `error_row` instead (KeyboardInterrupt and SystemExit still stop the run)."""
    if entries is None:
        load_entries()
        entries = ENTRIES
    ctx = BenchContext.smoke(repeats) if quick else BenchContext(repeats=repeats)
    for group, fn in entries:
        if only and group not in only:
            continue
        t0 = time.perf_counter()
        try:
            rows = list(fn(ctx))
        except Exception as exc:  # noqa: BLE001 - one group's failure is its row, not the run's end
            rows = [error_row(group, getattr(fn, "__name__", "?"), exc, time.perf_counter() - t0)]
        for r in rows:
            r.extra.setdefault("group", group)
        yield group, rows


def run_bench(*, only: list[str] | None = None, quick: bool = False, repeats: int = 5) -> list[BenchResult]:
    return [r for _, rows in iter_bench(only=only, quick=quick, repeats=repeats) for r in rows]


def format_table(results: list[BenchResult]) -> str:
    rows = [("entry", "time", "error", "against", "notes")]
    for r in results:
        err = "-" if r.error is None else f"{r.error:.3g} ({r.error_metric})"
        notes = ", ".join(f"{k}={_fmt(v)}" for k, v in r.extra.items() if not isinstance(v, dict) and k not in ("traceback", "group"))
        rows.append((r.name, f"{r.time_s * 1e3:.1f} ms", err, r.reference or "-", notes))
        for k, v in r.extra.items():
            if isinstance(v, dict):
                rows.append(("", "", "", f"  {k}", ", ".join(f"{a}={_fmt(b)}" for a, b in v.items())))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4] for r in rows)


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


# --- JSON lines ------------------------------------------------------------------------------------
def _jsonable(v):
    """numpy scalars and arrays, paths and non-finite floats as JSON can hold them."""
    import numpy as np

    if isinstance(v, dict):
        return {str(k): _jsonable(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_jsonable(x) for x in v]
    if isinstance(v, np.ndarray):
        return _jsonable(v.tolist())
    if isinstance(v, np.generic):
        return _jsonable(v.item())
    if isinstance(v, float) and not math.isfinite(v):
        return None
    if isinstance(v, (str, int, float, bool)) or v is None:
        return v
    return str(v)


def row_to_dict(r: BenchResult) -> dict:
    return _jsonable({"name": r.name, "time_s": r.time_s, "error": r.error, "error_metric": r.error_metric,
                      "reference": r.reference, "extra": r.extra})


def row_from_dict(d: dict) -> BenchResult:
    return BenchResult(d["name"], float(d.get("time_s") or 0.0), d.get("error"), d.get("error_metric", ""),
                       d.get("reference", ""), dict(d.get("extra") or {}))


class JsonLinesWriter:
    """Keeps the rows so far and rewrites `path` atomically (temp file, rename) after each batch,
    so the file on disk is always whole: rows, then the summary once `close` is called."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.lines: list[str] = []

    def add(self, rows: list[BenchResult]) -> None:
        from ..io.atomic import atomic_write_text

        self.lines += [json.dumps(row_to_dict(r)) for r in rows]
        atomic_write_text(self.path, "".join(line + "\n" for line in self.lines))

    def close(self, summary: dict) -> None:
        from ..io.atomic import atomic_write_text

        self.lines.append(json.dumps({"summary": _jsonable(summary)}))
        atomic_write_text(self.path, "".join(line + "\n" for line in self.lines))


def read_results(path: Path) -> tuple[list[BenchResult], dict]:
    """Rows and summary of a bench JSON: JSON lines (this version) or the older single document
    {"machine": ..., "entries": [...]}. A run cut short has no summary: {} then."""
    from ..config import ConfigError

    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: cannot read ({exc})") from None
    rows, summary = [], {}
    try:
        doc = json.loads(text)
        if isinstance(doc, dict) and "entries" in doc:
            return [row_from_dict(d) for d in doc["entries"]], {"machine": doc.get("machine", {})}
        objs = [doc]
    except json.JSONDecodeError:
        objs = []
        for i, line in enumerate(text.splitlines()):
            if line.strip():
                try:
                    objs.append(json.loads(line))
                except json.JSONDecodeError as exc:
                    raise ConfigError(f"{path}:{i + 1}: not a JSON line ({exc.msg})") from None
    for i, o in enumerate(objs):
        if not isinstance(o, dict) or not ("summary" in o or "name" in o):
            raise ConfigError(f"{path}: object {i + 1} is not a bench row (no 'name')")
        if "summary" in o:
            summary = o["summary"]
        else:
            rows.append(row_from_dict(o))
    return rows, summary


def check_results_target(path: Path) -> None:
    """Before any group runs: `--json PATH` can be written, and replaces only a bench's own results
    (a file of the user's that is not bench JSON lines is never overwritten)."""
    from ..config import ConfigError
    from ..io.outputs import check_writable_location

    if path.is_dir():
        raise ConfigError(f"--json {path}: is a folder; give a file path")
    check_writable_location(path.parent)
    if path.exists():
        try:
            read_results(path)
        except ConfigError:
            raise ConfigError(f"--json {path}: exists and is not a bench result file; refusing to replace it") from None


def run_summary(groups: dict[str, str], took_s: float, *, quick: bool) -> dict:
    """Where and when the figures were measured: machine, load, versions, commit."""
    import os
    import platform
    import subprocess
    import sys

    def version(mod):
        try:
            return importlib.import_module(mod).__version__
        except Exception:  # noqa: BLE001 - a missing optional package is reported, not fatal
            return None

    commit = None
    try:
        root = Path(__file__).resolve().parents[2]
        commit = subprocess.run(["git", "-C", str(root), "describe", "--always", "--dirty"], capture_output=True,
                                text=True, timeout=5).stdout.strip() or None
    except (OSError, subprocess.SubprocessError):
        pass
    try:
        load = list(os.getloadavg())
    except (AttributeError, OSError):
        load = None
    return {"machine": {"platform": platform.platform(), "processor": platform.machine(), "cpu_count": os.cpu_count(),
                        "load_avg_1_5_15": load},
            "versions": {"python": sys.version.split()[0], **{m: version(m) for m in
                         ("geoweather", "numpy", "torch", "open3d", "embreex", "numba", "matplotlib")}},
            "commit": commit, "date_utc": time.strftime("%Y-%m-%d %H:%M:%S", time.gmtime()),
            "quick": quick, "took_s": took_s, "groups": groups}


def cmd_bench(args: argparse.Namespace) -> int:
    from ..config import ConfigError

    if args.from_json:
        if not args.report:
            raise ConfigError("--from: needs --report DIR (it re-renders a recorded bench)")
        rows, summary = read_results(Path(args.from_json))
    else:
        if not args.repeats >= 1:
            raise ConfigError(f"--repeats: must be >= 1 (timings are medians of the repeats), got {args.repeats}")
        if args.json:
            check_results_target(Path(args.json))
        t0 = time.perf_counter()
        writer = JsonLinesWriter(Path(args.json)) if args.json else None
        rows, groups = [], {}
        for group, new in iter_bench(only=args.only, quick=args.quick, repeats=args.repeats):
            rows += new
            failed = [r for r in new if r.name.endswith("/error")]
            groups[group] = "error" if failed else groups.get(group, "ok")
            for r in failed:
                print(f"bench: group {group} failed: {r.extra['failed']}", flush=True)
            if writer:
                writer.add(new)
        summary = run_summary(groups, time.perf_counter() - t0, quick=args.quick)
        if writer:
            writer.close(summary)
        print(format_table(rows))
        m = summary["machine"]
        print(f"(bench took {summary['took_s']:.1f} s on {m['processor']}, {m['cpu_count']} cores, load {m['load_avg_1_5_15']})")
    if args.report:
        from .report import write_report

        page = write_report(rows, summary, Path(args.report), run_log=args.run_log)
        print(f"wrote {page}")
    failed = [g for g, s in summary.get("groups", {}).items() if s == "error"]
    return 1 if failed and not args.from_json else 0


def add_parser(sub) -> None:
    load_entries()
    groups = sorted({g for g, _ in ENTRIES})
    p = sub.add_parser("bench", help="time against error for every approximation")
    p.add_argument("--json", help="write the results as JSON lines to this path (rewritten after every group)")
    p.add_argument("--only", nargs="+", choices=groups, help="run only these groups")
    p.add_argument("--quick", action="store_true", help="tiny sizes (a smoke run, about a minute)")
    p.add_argument("--repeats", type=int, default=5, help="repeats per timing (medians)")
    p.add_argument("--report", metavar="DIR", help="also write DIR/report.md and its PNG plots")
    p.add_argument("--from", dest="from_json", metavar="BENCH_JSON", help="with --report: re-render a recorded bench, measure nothing")
    p.add_argument("--run-log", metavar="RUN", help="a reconstruct run whose metrics.jsonl gives the PSNR-against-time plot")
    p.set_defaults(func=cmd_bench)
