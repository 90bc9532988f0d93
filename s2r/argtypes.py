"""Shared command-line argument types: every bad value is refused at the boundary, in one line.

Each factory returns a callable for ``argparse``'s ``type=`` that converts the text or
raises :class:`argparse.ArgumentTypeError` with a message saying what was expected;
:class:`s2r.cli.S2RArgumentParser` prints it as one ``s2r: error:`` line (exit status 2).
The same checks are available as plain functions (``check_*``) for values that do not
come from the command line.

Negative numbers are passed the natural way: ``--target -0.2 -0.2 0.015`` (three
numbers), ``--target -0.2,-0.2,0.015`` (one comma list) or ``--target=-0.2,-0.2,0.015``.
"""

from __future__ import annotations

import argparse
import math
import os
import re
from pathlib import Path
from typing import Callable, Sequence

from s2r.core.seeds import SEED_MAX  # seeds accepted everywhere (numpy RandomState range)


#: A token that is a number, or a comma list of numbers, even when it starts with "-".
NUMBER_TOKEN = re.compile(
    r"^\s*-?(\d+\.?\d*|\.\d+|inf|nan)([eE][-+]?\d+)?(\s*,\s*-?(\d+\.?\d*|\.\d+|inf|nan)([eE][-+]?\d+)?)*\s*,?\s*$",
    re.IGNORECASE,
)


def _g(v: float) -> str:
    return str(v) if isinstance(v, int) else f"{v:g}"


def _fmt_range(lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> str:
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_g(lo)}, {_g(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return ("> " if lo_open else "at least ") + _g(lo)
    if hi is not None:
        return ("< " if hi_open else "at most ") + _g(hi)
    return ""


def parse_float(text: str, what: str = "a number") -> float:
    """``float(text)`` or ArgumentTypeError naming what was expected."""
    try:
        return float(str(text).strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be {what}, got {text!r}") from None


def float_in(lo: float | None = None, hi: float | None = None, *, lo_open: bool = False, hi_open: bool = False,
             unit: str = "") -> Callable[[str], float]:
    """A finite float within the given bounds (``lo_open`` / ``hi_open``: strict)."""
    rng = _fmt_range(lo, hi, lo_open, hi_open)
    what = "a finite number" + (f" {rng}" if rng else "") + (f" ({unit})" if unit else "")

    def conv(text: str) -> float:
        v = parse_float(text, what)
        bad = not math.isfinite(v)
        bad = bad or (lo is not None and (v <= lo if lo_open else v < lo))
        bad = bad or (hi is not None and (v >= hi if hi_open else v > hi))
        if bad:
            raise argparse.ArgumentTypeError(f"must be {what}, got {text}")
        return v

    conv.__name__ = "number"
    return conv


def finite_float(unit: str = "") -> Callable[[str], float]:
    """Any finite float (NaN and inf refused)."""
    return float_in(unit=unit)


def positive_float(unit: str = "") -> Callable[[str], float]:
    """A finite float > 0."""
    return float_in(0.0, lo_open=True, unit=unit)


def nonneg_float(unit: str = "") -> Callable[[str], float]:
    """A finite float >= 0."""
    return float_in(0.0, unit=unit)


def int_in(lo: int | None = None, hi: int | None = None, what: str = "an integer") -> Callable[[str], int]:
    """An integer within ``[lo, hi]`` (either bound may be None)."""
    rng = _fmt_range(lo, hi, False, False)

    def conv(text: str) -> int:
        try:
            v = int(str(text).strip())
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {what}{' ' + rng if rng else ''}, got {text!r}") from None
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise argparse.ArgumentTypeError(f"must be {rng}, got {text}")
        return v

    conv.__name__ = "integer"
    return conv


def positive_int(what: str = "an integer") -> Callable[[str], int]:
    """An integer >= 1."""
    return int_in(1, None, what)


def nonneg_int(what: str = "an integer") -> Callable[[str], int]:
    """An integer >= 0."""
    return int_in(0, None, what)


#: A random seed: an integer in [0, 2^32 - 1].
seed = int_in(0, SEED_MAX, "a seed (integer)")


def seed_range(text: str) -> list[int]:
    """Seeds ``A-B`` (inclusive) or ``A,B,C`` in [0, SEED_MAX] (:func:`s2r.core.seeds.parse_seeds`)."""
    from s2r.core.seeds import parse_seeds

    try:
        return parse_seeds(text)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"must be {str(exc)[len('expected '):]}") from None


seed_range.__name__ = "seeds"


def split_numbers(text: str) -> list[str]:
    """Comma- and/or whitespace-separated items of ``text`` (empty items dropped)."""
    return [s for s in re.split(r"[,\s]+", str(text).strip()) if s]


def float_list(n: int | None = None, what: str = "numbers", *, finite: bool = True) -> Callable[[str], list[float]]:
    """A non-empty comma list of finite floats (exactly ``n`` when given)."""
    desc = f"{n} comma-separated {what}" if n else f"a non-empty comma-separated list of {what}"

    def conv(text: str) -> list[float]:
        items = split_numbers(text)
        try:
            vals = [float(s) for s in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {desc}, got {text!r}") from None
        if not vals or (n is not None and len(vals) != n):
            raise argparse.ArgumentTypeError(f"must be {desc}, got {len(vals)} in {text!r}")
        if finite and not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentTypeError(f"must be {desc} (finite, no NaN or inf), got {text!r}")
        return vals

    conv.__name__ = "list"
    return conv


def int_list(lo: int | None = None, hi: int | None = None, what: str = "integers") -> Callable[[str], list[int]]:
    """A non-empty comma list of integers within ``[lo, hi]``."""
    rng = _fmt_range(lo, hi, False, False)
    desc = f"a non-empty comma-separated list of {what}" + (f" {rng}" if rng else "")

    def conv(text: str) -> list[int]:
        items = split_numbers(text)
        try:
            vals = [int(s) for s in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {desc}, got {text!r}") from None
        if not vals or any((lo is not None and v < lo) or (hi is not None and v > hi) for v in vals):
            raise argparse.ArgumentTypeError(f"must be {desc}, got {text!r}")
        return vals

    conv.__name__ = "list"
    return conv


class NumberVector(argparse.Action):
    """``--opt X Y Z`` (separate numbers, negative ones included) or ``--opt X,Y,Z``: exactly
    ``n`` finite floats. Use with ``nargs="+"`` (set by :func:`add_vector`)."""

    def __init__(self, option_strings, dest, n: int = 3, what: str = "numbers", **kw) -> None:
        self.n, self.what = n, what
        kw["nargs"] = "+"
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None) -> None:
        tokens = [values] if isinstance(values, str) else list(values)
        items = [s for t in tokens for s in split_numbers(t)]
        desc = f"{self.n} comma-separated numbers ({self.what}), or {self.n} numbers separated by spaces"
        try:
            vals = [float(s) for s in items]
        except ValueError:
            raise argparse.ArgumentError(self, f"expected {desc}, got {' '.join(tokens)!r}") from None
        if len(vals) != self.n:
            raise argparse.ArgumentError(self, f"expected {desc}, got {len(vals)} in {' '.join(tokens)!r}")
        if not all(math.isfinite(v) for v in vals):
            raise argparse.ArgumentError(self, f"expected {desc} (finite, no NaN or inf), got {' '.join(tokens)!r}")
        setattr(namespace, self.dest, vals)


def add_vector(parser: argparse.ArgumentParser, *flags: str, n: int, what: str, **kw) -> argparse.Action:
    """Add an option taking ``n`` numbers (see :class:`NumberVector`)."""
    return parser.add_argument(*flags, action=NumberVector, n=n, what=what, **kw)


# --- output paths -----------------------------------------------------------------------
def output_problem(path: str | os.PathLike, *, folder: bool = False) -> str | None:
    """Why ``path`` cannot be written as an output file (or folder), or None if it can.

    The nearest existing ancestor must be a writable folder; an existing file must be
    writable; a file output must not be an existing folder (and a folder output not a file).
    """
    p = Path(path)
    if str(path).strip() == "":
        return "is empty"
    if p.exists():
        if folder and not p.is_dir():
            return "exists and is not a folder"
        if not folder and p.is_dir():
            return "is a folder (expected a file name)"
        if not os.access(p, os.W_OK):
            return "is not writable"
        # outputs are written beside the target, then renamed onto it
        if not _can_create_in(p if folder else p.parent):
            return f"cannot be written: folder {p if folder else p.parent} is not writable"
        return None
    anc = p.parent
    while not anc.exists() and anc != anc.parent:
        anc = anc.parent
    if not anc.exists() or not anc.is_dir():
        return f"cannot be created: {anc} is not a folder"
    if not _can_create_in(anc):
        return f"cannot be created: folder {anc} is not writable"
    return None


def _can_create_in(folder: Path) -> bool:
    """True when a file can be created in ``folder`` (tried: permissions alone do not tell
    on read-only or virtual file systems, or for root); the probe is removed at once."""
    import tempfile

    try:
        fd, tmp = tempfile.mkstemp(prefix=".s2r-probe-", dir=folder)
    except OSError:
        return False
    os.close(fd)
    try:
        os.unlink(tmp)
    except OSError:
        pass
    return True


def output_file(suffixes: Sequence[str] | None = None, what: str = "file") -> Callable[[str], str]:
    """A path that can be written (checked before any work); ``suffixes``: allowed endings."""

    def conv(text: str) -> str:
        if suffixes and not str(text).lower().endswith(tuple(s.lower() for s in suffixes)):
            raise argparse.ArgumentTypeError(f"must be a {' or '.join(suffixes)} {what}, got {text!r}")
        why = output_problem(text)
        if why:
            raise argparse.ArgumentTypeError(f"{text!r} {why}")
        return text

    conv.__name__ = "path"
    return conv


def output_dir(text: str) -> str:
    """A folder that exists (writable) or can be created."""
    why = output_problem(text, folder=True)
    if why:
        raise argparse.ArgumentTypeError(f"{text!r} {why}")
    return text


output_dir.__name__ = "folder"


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """True when ``a`` and ``b`` name the same existing file (or the same path)."""
    pa, pb = Path(a), Path(b)
    try:
        if pa.exists() and pb.exists():
            return os.path.samefile(pa, pb)
    except OSError:
        pass
    return pa.resolve() == pb.resolve()


def perturbation(text: str):
    """A ``--perturb`` spec, ``KIND@TRIGGER[:KEY=VALUE,...]`` (:func:`s2r.loop.perturbation.parse_perturbation`)."""
    from s2r.loop.perturbation import PerturbationSpecError, parse_perturbation

    try:
        return parse_perturbation(text)
    except PerturbationSpecError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


perturbation.__name__ = "perturbation"


def expert_spec(text: str) -> str:
    """An expert spec, ``NAME[:FIELD=VALUE,...]`` (:func:`policy.pushl.policy.parse_expert_spec`),
    checked at parse time and returned as given."""
    from policy.pushl.policy import parse_expert_spec
    from s2r.core.errors import S2RError

    try:
        parse_expert_spec(text)
    except S2RError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None
    return text


expert_spec.__name__ = "expert spec"
