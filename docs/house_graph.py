"""Run from the repository root: `PYTHONPATH=. python3 docs/house_graph.py` (prints the table of docs/house.md).

The house drawn from the code: geoweather's package graph as its modules import each other
(grimp, import-linter's own graph builder: every import, function-level and TYPE_CHECKING ones
included), collapsed to the floors DESIGN.md names, printed beside DESIGN.md's edges."""
import sys
from collections import defaultdict

import grimp

g = grimp.build_graph("geoweather", "viewers", "data_gen", include_external_packages=False)
def floor(mod: str) -> str:
    parts = mod.split(".")
    if parts[0] != "geoweather":
        return parts[0]
    return parts[1] if len(parts) > 1 else "geoweather(__init__)"
edges = defaultdict(int)
for m in g.modules:
    for dep in g.find_modules_directly_imported_by(m):
        a, b = floor(m), floor(dep)
        if a != b:
            edges[(a, b)] += 1
DESIGN = {  # DESIGN.md's arrows, read literally (A -> B: A may import B)
    "viewers": {"cli", "bench"}, "cli": {"api"}, "bench": {"api"}, "api": {"render"},
    "render": {"weather", "scene"}, "weather": {"contracts", "physics", "rays", "raster", "geometry"},
    "scene": {"field", "geometry", "rays", "raster", "io"},
    "io": {"cameras", "config", "conventions"},
}
out = sys.stdout
by_src = defaultdict(list)
for (a, b), n in sorted(edges.items()):
    by_src[a].append((b, n))
print("| package | imports (number of module-level edges) | DESIGN.md draws |")
print("|---|---|---|")
for a in sorted(by_src):
    deps = ", ".join(f"{b} ({n})" for b, n in by_src[a])
    print(f"| {a} | {deps} | {', '.join(sorted(DESIGN.get(a, []))) or '-'} |")
