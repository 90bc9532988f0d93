"""The ``s2r`` command line.

Each module in :mod:`s2r.commands` adds its command group through a
``register(subparsers)`` function and sets ``func`` on its parsers; a handler
returns the process exit status. User-fixable errors (:class:`S2RError`) are
printed as one clear message with exit status 2, never as a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import pkgutil
import sys
from typing import Sequence

from s2r import __version__
from s2r.core.errors import S2RError

#: Order of the groups in ``s2r --help``; modules not listed come after, alphabetically.
GROUP_ORDER = ("run", "record", "estimate", "calibrate", "verify", "synth", "robot", "pushl", "policy")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="s2r",
        description="s2r: run the sim-trained Push-L policy on a real or synthetic four-camera table.",
    )
    parser.add_argument("--version", action="version", version=f"s2r {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    import s2r.commands as pkg

    names = [m.name for m in pkgutil.iter_modules(pkg.__path__) if not m.name.startswith("_")]
    names.sort(key=lambda n: (GROUP_ORDER.index(n) if n in GROUP_ORDER else len(GROUP_ORDER), n))
    for name in names:
        module = importlib.import_module(f"s2r.commands.{name}")
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func = getattr(args, "func", None)
    if func is None:
        # a group without a subcommand: show that group's help
        (getattr(args, "_parser", None) or parser).print_help()
        return 2 if args.command else 0
    try:
        return int(func(args) or 0)
    except S2RError as exc:
        print(f"s2r: error: {exc}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`
        return 0
    except KeyboardInterrupt:
        print("s2r: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
