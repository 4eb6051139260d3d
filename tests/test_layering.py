"""The layering, checked at run time: import a module in a fresh interpreter, inspect sys.modules.

import-linter (``make layering``) checks the static imports; this checks what really loads,
including imports done inside functions at import time.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

HEAVY = ("asyncio", "pymavlink", "zenoh", "textual")

PURE = [
    "coordinator.law.saturation",
    "coordinator.law.frames",
    "coordinator.law.graph",
    "coordinator.law.formation",
    "coordinator.law.reference",
    "coordinator.law.laws",
    "coordinator.law.outer",
    "vehiclesim.params",
    "vehiclesim.dynamics",
    "vehiclesim.attitude",
    "vehiclesim.position",
]


def loaded_after_import(module: str) -> set[str]:
    """Top-level package names in sys.modules after ``import module`` in a fresh interpreter."""
    code = (
        "import importlib, json, sys; importlib.import_module(sys.argv[1]); "
        "print(json.dumps(sorted({m.split('.')[0] for m in sys.modules})))"
    )
    out = subprocess.run(
        [sys.executable, "-c", code, module], check=True, capture_output=True, text=True
    )
    return set(json.loads(out.stdout))


@pytest.mark.parametrize("module", PURE)
def test_pure_modules_load_no_io_frameworks(module: str) -> None:
    loaded = loaded_after_import(module)
    assert not loaded & set(HEAVY), f"{module} loads {sorted(loaded & set(HEAVY))}"


def test_cli_parser_loads_neither_textual_nor_zenoh() -> None:
    loaded = loaded_after_import("coordinator.cli")
    assert "textual" not in loaded
    assert "zenoh" not in loaded
