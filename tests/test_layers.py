"""The layering rule, read from the sources' imports (every ``import``, also inside functions).

- ``s2r.core`` (the foundation) imports nothing from the project but itself.
- ``transforms``, ``calib``, ``perception`` and ``policy`` import nothing from ``s2r``
  except ``s2r.core`` and the recording format ``s2r.recording``.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
PROJECT = ("s2r", "transforms", "calib", "perception", "policy")


def _imports(path: Path) -> list[tuple[int, str]]:
    """(line, absolute module name) of every import in ``path``."""
    tree = ast.parse(path.read_text(), filename=str(path))
    pkg = ".".join(path.relative_to(ROOT).with_suffix("").parts[:-1])
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: resolve against the file's package
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # ``from s2r import recording`` names a module: check it as s2r.recording
            out += [(node.lineno, f"{mod}.{a.name}" if mod in PROJECT else mod) for a in node.names]
    return out


def _violations(packages: tuple[str, ...], allowed) -> list[str]:
    bad = []
    for pkg in packages:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            for line, mod in _imports(path):
                top = mod.split(".")[0]
                if top in PROJECT and not allowed(mod):
                    bad.append(f"{path.relative_to(ROOT)}:{line}: imports {mod}")
    return bad


def _is(mod: str, *prefixes: str) -> bool:
    return any(mod == p or mod.startswith(p + ".") for p in prefixes)


def test_libraries_import_only_the_foundation_from_s2r():
    bad = _violations(
        ("transforms", "calib", "perception", "policy"),
        lambda m: not _is(m, "s2r") or _is(m, "s2r.core", "s2r.recording"),
    )
    assert not bad, "\n".join(bad)


def test_foundation_imports_nothing_from_the_project():
    bad = _violations(("s2r/core",), lambda m: _is(m, "s2r.core"))
    assert not bad, "\n".join(bad)


def test_the_reader_sees_imports():
    # the rule is only as good as the import reader: it must see imports inside functions too
    found = dict((m, n) for n, m in _imports(ROOT / "s2r" / "loop" / "real.py"))
    assert "s2r.core.errors" in found and "perception.estimator" in found
