"""`geoweather bench`: print a table of time against error, and write it as JSON."""
from __future__ import annotations

import argparse
import importlib
import json
import platform
import time

from .registry import ENTRIES, BenchContext, BenchResult

# One line per module of entries; later features append theirs.
ENTRY_MODULES = [
    "geoweather.bench.core",
    "geoweather.bench.particles",
    "geoweather.bench.snow",
    "geoweather.bench.flood",
    "geoweather.bench.field",
    "geoweather.bench.splats",
]


def load_entries() -> None:
    for mod in ENTRY_MODULES:
        importlib.import_module(mod)


def run_bench(*, only: list[str] | None = None, quick: bool = False, repeats: int = 5) -> list[BenchResult]:
    load_entries()
    ctx = BenchContext(quick=quick, repeats=repeats)
    results: list[BenchResult] = []
    for group, fn in ENTRIES:
        if only and group not in only:
            continue
        results.extend(fn(ctx))
    return results


def format_table(results: list[BenchResult]) -> str:
    rows = [("entry", "time", "error", "against", "notes")]
    for r in results:
        err = "-" if r.error is None else f"{r.error:.3g} ({r.error_metric})"
        notes = ", ".join(f"{k}={_fmt(v)}" for k, v in r.extra.items() if not isinstance(v, dict))
        rows.append((r.name, f"{r.time_s * 1e3:.1f} ms", err, r.reference or "-", notes))
        for k, v in r.extra.items():
            if isinstance(v, dict):
                rows.append(("", "", "", f"  {k}", ", ".join(f"{a}={_fmt(b)}" for a, b in v.items())))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    return "\n".join("  ".join(c.ljust(w) for c, w in zip(r[:4], widths)) + "  " + r[4] for r in rows)


def _fmt(v) -> str:
    return f"{v:.3g}" if isinstance(v, float) else str(v)


def cmd_bench(args: argparse.Namespace) -> int:
    t0 = time.perf_counter()
    results = run_bench(only=args.only, quick=args.quick, repeats=args.repeats)
    print(format_table(results))
    print(f"(bench took {time.perf_counter() - t0:.1f} s on {platform.machine()}, {__import__('os').cpu_count()} cores)")
    if args.json:
        from pathlib import Path

        from ..io.atomic import atomic_write_text

        doc = {"machine": {"cpu_count": __import__("os").cpu_count(), "platform": platform.platform()},
               "entries": [r.__dict__ for r in results]}
        atomic_write_text(Path(args.json), json.dumps(doc, indent=1))
    return 0


def add_parser(sub) -> None:
    load_entries()
    groups = sorted({g for g, _ in ENTRIES})
    p = sub.add_parser("bench", help="time against error for every approximation")
    p.add_argument("--json", help="also write the results as JSON to this path")
    p.add_argument("--only", nargs="+", choices=groups, help="run only these groups")
    p.add_argument("--quick", action="store_true", help="smaller sizes (a smoke run)")
    p.add_argument("--repeats", type=int, default=5, help="repeats per timing (medians)")
    p.set_defaults(func=cmd_bench)
