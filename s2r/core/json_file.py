"""Read a JSON input file with the project's error messages (missing file, invalid JSON)."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from s2r.core.errors import ConfigError


def load_json(path: str | os.PathLike, what: str) -> Any:
    """Parsed JSON of ``path``; ``what`` names the input in errors (an option such as
    ``"--init-states"`` or a kind of file). Raises :class:`ConfigError` (an ``S2RError``)."""
    p = Path(path)
    try:
        return json.loads(p.read_text(encoding="utf-8"))
    except (FileNotFoundError, IsADirectoryError):
        raise ConfigError(f"{what} {p}: file not found") from None
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{what} {p}: not valid JSON ({exc})") from None
