"""mavcodec imports only the standard library and declared dependencies (numpy, pymavlink,
fastcrc): read from its source (AST), checked against pyproject.toml's ``dependencies``."""

from __future__ import annotations

import ast
import re
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ALLOWED = {"numpy", "pymavlink", "fastcrc"}


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), str(path))
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            out.add(node.module.split(".")[0])
    return out


def test_mavcodec_imports_the_standard_library_numpy_pymavlink_fastcrc_only() -> None:
    files = sorted((ROOT / "mavcodec").glob("*.py"))
    assert len(files) >= 6
    found: dict[str, set[str]] = {}
    for f in files:
        for name in _imports(f) - set(sys.stdlib_module_names) - {"mavcodec"}:
            found.setdefault(name, set()).add(f.name)
    assert set(found) <= ALLOWED, found
    assert {"numpy", "pymavlink", "fastcrc"} <= set(found)  # the check really saw them


def test_every_third_party_import_of_mavcodec_is_a_declared_dependency() -> None:
    deps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["dependencies"]
    declared = {re.split(r"[<>=!~\[ ;]", d, maxsplit=1)[0].lower() for d in deps}
    assert not ALLOWED - declared, ALLOWED - declared
