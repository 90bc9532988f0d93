"""Read a YAML input file with the project's error messages (missing file, invalid YAML)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

from s2r.core.errors import ConfigError


def load_yaml(path: str | os.PathLike, what: str, hint: str = "") -> Any:
    """Parsed YAML of ``path``; ``what`` names the file in errors (e.g. ``"rig file"``),
    ``hint`` is appended to the invalid-YAML message. Raises :class:`ConfigError`."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{what} {p} is a folder; expected a YAML file")
    if not p.is_file():
        raise ConfigError(f"{what} {p} does not exist")
    import yaml

    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{what} {p}: cannot be read as UTF-8 text ({type(exc).__name__}){hint}") from None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML ({yaml_error_line(exc)}){hint}") from None


def yaml_error_line(exc: Exception) -> str:
    """A YAML parser error in one line: what is wrong and where (line, column)."""
    problem = getattr(exc, "problem", None)
    mark = getattr(exc, "problem_mark", None) or getattr(exc, "context_mark", None)
    if problem:
        where = f" at line {mark.line + 1}, column {mark.column + 1}" if mark is not None else ""
        context = getattr(exc, "context", None)
        return f"{problem}{where}" + (f", {context}" if context else "")
    return " ".join(str(exc).split())
