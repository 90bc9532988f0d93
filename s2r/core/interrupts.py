"""Ctrl-C for the command line: one interrupt stops the work, once, and clean-up is not cut short.

The first SIGINT raises :class:`KeyboardInterrupt` where the main thread happens to be; the
clean-up code (``finally`` blocks, :func:`s2r.core.atomic.atomic_path`) then removes every
partial output. Further SIGINTs are ignored so that a second Ctrl-C cannot cut that clean-up
short.

That one exception can be lost: Python drops a KeyboardInterrupt raised inside a finaliser
or a weakref callback (it prints "Exception ignored in ..."), and a library's ``except
BaseException`` keeps it (trimesh has 144 of them); the command would then run on to the end.
CI saw `s2r estimate` do that once; reproduced, the interrupt had landed in a
``WeakValueDictionary`` callback that an h5py write set off. Long loops therefore
call :func:`check` once per item (frame, step, episode, view): if an interrupt has come and the
work is still going, the exception was lost, and :func:`check` raises it again.
Outside the command line (no handler installed) :func:`check` does nothing.
"""

from __future__ import annotations

import signal
from types import FrameType
from typing import Any

__all__ = ["InterruptHandler", "install", "restore", "requested", "check"]


class InterruptHandler:
    """SIGINT handler: the first call raises :class:`KeyboardInterrupt`, later ones only count."""

    def __init__(self) -> None:
        self.count = 0

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        self.count += 1
        if self.count == 1:
            raise KeyboardInterrupt


_active: InterruptHandler | None = None


def install() -> tuple[InterruptHandler, Any]:
    """Install a fresh :class:`InterruptHandler` for SIGINT; returns it and the handler it
    replaced (``None`` when not on the main thread, where signals cannot be handled)."""
    global _active
    handler = InterruptHandler()
    try:
        previous = signal.signal(signal.SIGINT, handler)
    except ValueError:  # not the main thread
        return handler, None
    _active = handler
    return handler, previous


def restore(previous: Any) -> None:
    """Put back the SIGINT handler :func:`install` replaced (no-op for ``None``)."""
    global _active
    _active = None
    if previous is not None:
        try:
            signal.signal(signal.SIGINT, previous)
        except ValueError:
            pass


def requested() -> bool:
    """Whether Ctrl-C has come since the installed handler was installed."""
    return _active is not None and _active.count > 0


def check() -> None:
    """Raise :class:`KeyboardInterrupt` if Ctrl-C has come and the work is still running
    (its first exception was swallowed). Call it once per item of a long loop, never in
    clean-up code."""
    if requested():
        raise KeyboardInterrupt
