"""The package's layering (DESIGN.md): leaves and weathers never import the renderer at run time.

Weathers hand render/ what to draw through the plugin hooks (extra geometry, surface shading,
media, particle splats); importing render/ back would make a cycle of responsibilities."""
import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1] / "geoweather"
BELOW_RENDER = ("weather", "physics", "geometry", "rays", "scene")


def _runtime_imports(tree: ast.AST):
    """Imported module names, skipping `if TYPE_CHECKING:` blocks (annotations only)."""
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and getattr(node.test, "id", None) == "TYPE_CHECKING":
            node.body = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            yield "." * node.level + (node.module or "")
        elif isinstance(node, ast.Import):
            yield from (a.name for a in node.names)


def test_weathers_and_leaves_never_import_render():
    offenders = []
    for pkg in BELOW_RENDER:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for name in _runtime_imports(ast.parse(path.read_text())):
                if name.startswith("..render") or name.startswith("geoweather.render"):
                    offenders.append(f"{path.relative_to(ROOT)}: {name}")
    assert not offenders, offenders
