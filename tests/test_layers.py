"""The mesh runtime's layers, beyond what the import-linter contracts of pyproject.toml say.

* the core imports numpy, scipy, ``airgnn_mesh.wire``, ``round_channel``, ``channel``, ``local``, ``graph`` and
  the standard library only (an allow-list: the contracts can only forbid);
* no function of the runtime (mesh/, the CLI's mesh commands, the node agent, the emulator)
  is longer than 100 lines.
"""

from __future__ import annotations

import ast
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
CORE_MAY_IMPORT = {
    "numpy",
    "scipy",
    "airgnn_mesh.wire",
    "airgnn_mesh.channel",
    "airgnn_mesh.round_channel",
    "airgnn_mesh.local",
    "airgnn_mesh.graph",
}
RUNTIME = ["airgnn_mesh/mesh", "airgnn_mesh/cli_mesh.py", "node_agent", "channel_emulator"]
MAX_FUNCTION_LINES = 100


def test_the_core_imports_only_numpy_scipy_wire_channel_local_graph():
    grimp = pytest.importorskip("grimp")
    graph = grimp.build_graph("airgnn_mesh", include_external_packages=True)
    core = sorted(m for m in graph.modules if m.startswith("airgnn_mesh.mesh.core"))
    assert "airgnn_mesh.mesh.core.node_protocol" in core and "airgnn_mesh.mesh.core.emulation" in core
    bad = {}
    for module in core:
        for imported in graph.find_modules_directly_imported_by(module):
            top = imported.split(".")[0]
            if imported.startswith("airgnn_mesh.mesh.core") or top in sys.stdlib_module_names:
                continue
            if not any(imported == ok or imported.startswith(ok + ".") for ok in CORE_MAY_IMPORT):
                bad.setdefault(module, []).append(imported)
    assert not bad, bad


def _functions(path: Path):
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node.name, node.lineno, node.end_lineno - node.lineno + 1


def test_no_runtime_function_is_longer_than_100_lines():
    files = [
        p for entry in RUNTIME for p in ([ROOT / entry] if entry.endswith(".py") else (ROOT / entry).rglob("*.py"))
    ]
    assert len(files) > 20
    long = [
        f"{p.relative_to(ROOT)}:{line} {name} ({n} lines)"
        for p in files
        for name, line, n in _functions(p)
        if n > MAX_FUNCTION_LINES
    ]
    assert not long, long
