"""The import rules of docs/architecture.md, read from the sources (every import, also those inside functions).

- ``flight/`` imports nothing of ``gcs/``, ``sim/`` or ``xwing/``: the vehicle's computer runs it alone.
- ``sim/`` imports nothing of ``gcs/`` or ``xwing/``; ``gcs/`` nothing of ``xwing/`` (the CLI is above them all).
- Pure modules (the math: everything in flight/ and sim/ but their I/O shells) reach, through every project
  module they import, none of zenoh, pymavlink, fastapi, uvicorn, viser, starlette, websockets, httpx.
- ``xwing flight`` reaches none of the ground's or the lab's libraries (fastapi, uvicorn, viser, plotly, ...):
  the flight extra installs without them (tests/system/test_packaging.py checks the real install).
"""

from __future__ import annotations

import ast
import shutil
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("flight", "sim", "gcs", "xwing")
NOT_FROM = {"flight": {"gcs", "sim", "xwing"}, "sim": {"gcs", "xwing"}, "gcs": {"xwing"}, "xwing": set()}
SHELLS = {"flight.bus", "flight.mavlink_bridge", "flight.mavlink_wire", "flight.runtime", "flight.process",
          "flight.main", "flight.onboard_log", "sim.runner", "sim.main", "sim.fc_emulator"}
"""The I/O shells of flight/ and sim/: sockets, Zenoh, MAVLink, files, signals. Every other module there is pure."""
IO_LIBS = {"zenoh", "pymavlink", "fastapi", "uvicorn", "viser", "starlette", "websockets", "httpx"}
GROUND_LIBS = {"fastapi", "uvicorn", "viser", "plotly", "starlette", "websockets", "httpx", "mcap", "numba"}
"""What the flight extra does not install."""


def modules(root: Path) -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in (root / pkg).rglob("*.py"):
            parts = path.relative_to(root).with_suffix("").parts
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def imports(path: Path, name: str) -> set[str]:
    """Every module ``path`` imports, absolute names (``from . import x`` resolved against ``name``)."""
    out = set()
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*up, base] if base else up)
            out.add(base)
            out.update(f"{base}.{a.name}" for a in node.names)  # `from flight import schemas` is a module
    return out


class Graph:
    def __init__(self, root: Path):
        self.mods = modules(root)
        self.edges = {m: imports(p, m) for m, p in self.mods.items()}

    def project(self, targets: set[str]) -> set[str]:
        return {t for t in targets if t in self.mods}

    def reach(self, start: str) -> tuple[set[str], dict[str, str]]:
        """(third-party top-level names reached from ``start``, and for each the project modules importing it:
        the first three by name)."""
        seen, stack, libs = {start}, [start], {}
        while stack:
            m = stack.pop()
            for t in self.edges[m]:
                if t in self.mods:
                    if t not in seen:
                        seen.add(t)
                        stack.append(t)
                elif t.split(".")[0] not in PACKAGES:
                    libs.setdefault(t.split(".")[0], set()).add(m)
        named = {lib: ", ".join(sorted(ms)[:3]) + (", ..." if len(ms) > 3 else "") for lib, ms in libs.items()}
        return set(libs), named


def violations(root: Path) -> list[str]:
    g = Graph(root)
    out = []
    for m, targets in sorted(g.edges.items()):
        top = m.split(".")[0]
        for t in sorted(targets):
            if t.split(".")[0] in NOT_FROM[top]:
                out.append(f"{g.mods[m].relative_to(root)}: {top}/ imports {t} ({t.split('.')[0]}/ is above it)")
    for m in sorted(g.mods):
        if m.split(".")[0] in ("flight", "sim") and m not in SHELLS:
            libs, where = g.reach(m)
            for lib in sorted(libs & IO_LIBS):
                out.append(f"{g.mods[m].relative_to(root)}: pure module reaches {lib} (imported by {where[lib]})")
    libs, where = g.reach("flight.main")
    for lib in sorted(libs & GROUND_LIBS):
        out.append(f"flight/main.py: `xwing flight` reaches {lib} (imported by {where[lib]}), which the flight "
                   "extra does not install")
    return out


def test_main_keeps_the_import_rules():
    found = violations(REPO)
    assert found == [], "\n".join(found)


def test_the_rules_catch_a_forbidden_import(tmp_path):
    """The same check on a copy of the tree with three forbidden imports added: each one is named."""
    for pkg in PACKAGES:
        shutil.copytree(REPO / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    ctrl = tmp_path / "flight" / "control" / "controller.py"
    ctrl.write_text(ctrl.read_text() + "\n\ndef _bad():\n    from gcs import server  # noqa\n")
    trim = tmp_path / "sim" / "trim.py"
    trim.write_text(trim.read_text() + "\nimport zenoh  # noqa\n")
    params = tmp_path / "flight" / "control" / "params.py"
    params.write_text(params.read_text() + "\nimport plotly  # noqa\n")
    found = violations(tmp_path)
    print("\n".join(found))
    assert any(f.startswith("flight/control/controller.py: flight/ imports gcs.server") for f in found), found
    assert any(f.startswith("sim/trim.py: pure module reaches zenoh") for f in found), found
    assert any("`xwing flight` reaches plotly (imported by flight.control.params," in f for f in found), found
    # The controller now reaches the gcs, and through it fastapi: named for the controller too.
    assert any(f.startswith("flight/control/controller.py: pure module reaches fastapi") for f in found), found
