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
    if not p.is_file():
        raise ConfigError(f"{what} {p} does not exist")
    import yaml

    try:
        return yaml.safe_load(p.read_text(encoding="utf-8"))
    except yaml.YAMLError as exc:
        raise ConfigError(f"{p}: not valid YAML ({exc}){hint}") from None
