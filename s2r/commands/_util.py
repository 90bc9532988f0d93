"""Helpers shared by the command modules: JSON output and group parsers."""

from __future__ import annotations

import argparse
import json
import math
import sys
from typing import Any

import numpy as np


def add_group(subparsers: Any, name: str, help: str) -> tuple[argparse.ArgumentParser, Any]:
    """Add a command group; returns (group parser, its subparsers). Without a
    subcommand the group prints its own help."""
    p = subparsers.add_parser(name, help=help, description=help)
    p.set_defaults(_parser=p, func=None)
    return p, p.add_subparsers(dest=f"{name}_command", metavar="SUBCOMMAND")


def to_jsonable(obj: Any) -> Any:
    """Convert numpy values (and NaN) to plain JSON types (NaN -> null)."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        f = float(obj)
        return None if not math.isfinite(f) else f
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (np.bool_,)):
        return bool(obj)
    return obj


def print_json(obj: Any) -> None:
    """Print ``obj`` as one JSON document on stdout."""
    json.dump(to_jsonable(obj), sys.stdout, indent=2)
    sys.stdout.write("\n")


def parse_serials(text: str) -> dict[str, str]:
    """``--serials "cam0=123,cam1=456"`` -> ``{"cam0": "123", "cam1": "456"}`` (camera name ->
    RealSense serial)."""
    from s2r.core.errors import S2RError

    out = {}
    for item in filter(None, (t.strip() for t in text.split(","))):
        if "=" not in item:
            raise S2RError(f"--serials: expected NAME=SERIAL items separated by commas, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out
