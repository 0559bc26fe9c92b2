"""slot_repr declares what it imports, so `pip install ./packages/slot_repr` alone is enough
(issue 10, item 4: the mask pictures needed an undeclared Pillow)."""

import ast
import importlib.metadata
import re
import sys
import tomllib
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[2] / "packages" / "slot_repr"


def _requirement_name(spec: str) -> str:
    return re.split(r"[<>=!~\[; ]", spec, maxsplit=1)[0].lower().replace("_", "-")


def _imported_distributions(source: Path) -> set[str]:
    """The installed distributions whose top-level modules the file imports."""
    owners = importlib.metadata.packages_distributions()
    names = set()
    for node in ast.walk(ast.parse(source.read_text())):
        if isinstance(node, ast.Import):
            modules = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            modules = [node.module]
        else:
            continue
        for module in modules:
            top = module.split(".")[0]
            if top in sys.stdlib_module_names or top in ("__future__", "slot_repr"):
                continue
            names.update(d.lower().replace("_", "-") for d in owners.get(top, [top]))
    return names


def test_every_import_is_declared():
    project = tomllib.loads((PACKAGE / "pyproject.toml").read_text())["project"]
    required = {_requirement_name(d) for d in project["dependencies"]}
    extras = {_requirement_name(d) for deps in project.get("optional-dependencies", {}).values()
              for d in deps}
    for source in sorted((PACKAGE / "src" / "slot_repr").rglob("*.py")):
        # slot_repr.sb3 is the one module of an extra; everything else needs the core only.
        declared = required | extras if source.stem == "sb3" else required
        missing = _imported_distributions(source) - declared
        assert not missing, f"{source.name} imports undeclared {sorted(missing)}"
