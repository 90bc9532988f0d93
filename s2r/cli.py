"""The ``s2r`` command line.

Each module in :mod:`s2r.commands` adds its command group through a
``register(subparsers)`` function and sets ``func`` on its parsers; a handler
returns the process exit status. User-fixable errors (:class:`S2RError`) and bad
arguments are printed as one clear ``s2r: error:`` line with exit status 2, never as a
traceback. Ctrl-C (SIGINT) prints ``s2r: interrupted`` and exits with status 130; outputs
are written atomically, so nothing half-written is left under a final name.
"""

from __future__ import annotations

import argparse
import importlib
import os
import pkgutil
import re
import sys
from typing import NoReturn, Sequence

from s2r import __version__
from s2r.argtypes import NUMBER_TOKEN
from s2r.core import interrupts
from s2r.core.errors import S2RError

#: Order of the groups in ``s2r --help``; modules not listed come after, alphabetically.
GROUP_ORDER = ("run", "record", "estimate", "calibrate", "verify", "synth", "robot", "pushl", "policy")


class S2RArgumentParser(argparse.ArgumentParser):
    """argparse with the project's error format: one ``s2r: error:`` line, exit status 2.

    Negative numbers and comma lists of numbers (``-0.2,-0.2,0.015``) are read as values,
    not as options."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self._negative_number_matcher = NUMBER_TOKEN

    def error(self, message: str) -> NoReturn:
        prog = self.prog
        # "argument --seed: must be ..." -> "--seed must be ..."
        message = re.sub(r"^argument ([^:]+): must ", r"\1 must ", " ".join(message.split("\n")))
        print(f"s2r: error: {prog[4:] if prog.startswith('s2r ') else prog}: {message} "
              f"(see `{prog} --help`)", file=sys.stderr)
        sys.exit(2)


def build_parser() -> argparse.ArgumentParser:
    parser = S2RArgumentParser(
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


def _interrupted(real_process: bool) -> int:
    print("s2r: interrupted", file=sys.stderr)
    if real_process:
        # leave without the interpreter's teardown: native threads (open3d, rerun, torch)
        # stopped half-way can crash it; every output has been finished or removed by now
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except Exception:  # noqa: BLE001
                pass
        os._exit(130)
    return 130


def main(argv: Sequence[str] | None = None) -> int:
    real_process = argv is None
    handler, old = interrupts.install()
    try:
        try:
            parser = build_parser()
            args = parser.parse_args(argv)
        except SystemExit as exc:  # argparse: a bad argument (already printed as one line) -> 2
            if exc.code in (0, None):  # --help, --version
                raise
            return exc.code if isinstance(exc.code, int) else 2
        func = getattr(args, "func", None)
        if func is None:
            # a group without a subcommand: show that group's help
            (getattr(args, "_parser", None) or parser).print_help()
            return 2 if args.command else 0
        rc = int(func(args) or 0)
        if handler.count:  # swallowed by a library after the last interrupts.check()
            print("s2r: Ctrl-C came as the work was finishing; it ran to the end and its outputs are complete",
                  file=sys.stderr)
        return rc
    except S2RError as exc:
        if handler.count:
            return _interrupted(real_process)
        msg = " ".join(str(exc).split("\n"))
        print(f"s2r: error: {msg}", file=sys.stderr)
        return 2
    except BrokenPipeError:  # output piped into e.g. `head`
        return 0
    except KeyboardInterrupt:
        return _interrupted(real_process)
    except BaseException:
        if handler.count:  # e.g. an ImportError of a module whose import Ctrl-C cut short
            return _interrupted(real_process)
        raise
    finally:
        interrupts.restore(old)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
