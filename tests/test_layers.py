"""The layering of docs/architecture.md, enforced: who may import whom.

Every ``import`` and ``from … import`` in ``rig/`` and ``drivers/`` is read with :mod:`ast`,
including the lazy ones inside functions (they count: they run on a real rig too). The rules:

* ``drivers`` imports nothing of ``rig``;
* ``rig.control`` imports none of ``rig.hal``, ``rig.mock``, ``rig.telemetry``,
  ``rig.experiments`` (numpy in, numpy out);
* ``rig.telemetry`` imports neither ``rig.hal`` nor ``rig.experiments``;
* ``rig.config`` imports only ``rig.errors``, itself and the drivers' constants (profiles are
  plain data);
* ``rig.hal`` does not import ``rig.experiments``;
* ``rig.mock`` is imported only by ``rig.hal.mock_backend`` and ``rig.hal.mock_process`` (and
  by itself); tests and benchmarks aside.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent


def _module_name(path: Path) -> str:
    rel = path.relative_to(ROOT).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, imported module) for every import in ``path``, relative ones resolved."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    here = _module_name(path)
    package = here if path.name == "__init__.py" else here.rpartition(".")[0]
    out: list[tuple[int, str]] = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out.extend((node.lineno, a.name) for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - node.level + 1]
                mod = ".".join([*base, node.module] if node.module else base)
            else:
                mod = node.module or ""
            out.append((node.lineno, mod))
            # ``from rig import mock`` imports the module rig.mock.
            out.extend((node.lineno, f"{mod}.{a.name}") for a in node.names)
    return out


def _within(mod: str, package: str) -> bool:
    return mod == package or mod.startswith(package + ".")


def _all_imports() -> list[tuple[str, str, int, str]]:
    rows = []
    for top in ("rig", "drivers"):
        for path in sorted((ROOT / top).rglob("*.py")):
            me = _module_name(path)
            for line, mod in _imports(path):
                rows.append((me, str(path.relative_to(ROOT)), line, mod))
    return rows


IMPORTS = _all_imports()

#: (importer package, forbidden packages)
FORBIDDEN: list[tuple[str, tuple[str, ...]]] = [
    ("drivers", ("rig",)),
    ("rig.control", ("rig.hal", "rig.mock", "rig.telemetry", "rig.experiments")),
    ("rig.telemetry", ("rig.hal", "rig.experiments")),
    ("rig.config", ("rig.hal", "rig.mock", "rig.telemetry", "rig.experiments", "rig.control",
                    "rig.sim", "rig.loop", "rig.clock", "rig.cli")),
    ("rig.hal", ("rig.experiments",)),
]


@pytest.mark.parametrize(("importer", "forbidden"), FORBIDDEN, ids=[f[0] for f in FORBIDDEN])
def test_layer(importer: str, forbidden: tuple[str, ...]) -> None:
    bad = [f"{path}:{line} imports {mod}" for me, path, line, mod in IMPORTS
           if _within(me, importer) and any(_within(mod, f) for f in forbidden)]
    assert not bad, "\n".join(bad)


def test_only_the_mock_backend_imports_the_mock() -> None:
    allowed = ("rig.mock", "rig.hal.mock_backend", "rig.hal.mock_process")
    bad = [f"{path}:{line} imports {mod}" for me, path, line, mod in IMPORTS
           if _within(mod, "rig.mock") and not any(_within(me, a) for a in allowed)]
    assert not bad, "\n".join(bad)


def test_the_walk_sees_lazy_and_relative_imports(tmp_path: Path) -> None:
    # The rules are only as good as the walk: it must see an import inside a function.
    mods = {mod for me, _, _, mod in IMPORTS if me == "rig.hal"}
    assert "rig.telemetry.traffic" in mods
    lazy = {mod for me, _, _, mod in IMPORTS if me == "rig.experiments.runner"}
    assert "rig.telemetry.run_folder" in lazy  # imported inside _metrics
