"""Ctrl-C that Python or a library swallows still stops the command (s2r.core.interrupts).

CI once saw `s2r estimate` run to the end (rc 0) after a SIGINT. Reproduced once in 127 tries
(a SIGINT 0-1.5 s after the progress bar shows, the handler printing its stack): the KeyboardInterrupt was raised inside a weakref callback that an h5py
write set off (``WeakValueDictionary...remove``), where Python drops it ("Exception ignored
in ..."), and the handler ignores every later SIGINT. The long loops now call
``interrupts.check()``, which raises it again."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from s2r.cli import main
from s2r.core import interrupts

ROOT = Path(__file__).resolve().parent.parent


def _sigint_in_a_weakref_callback() -> None:
    """What CI saw: the interrupt lands in a weakref callback, where Python drops the exception."""
    import weakref

    class _Obj:
        pass

    obj = _Obj()
    ref = weakref.ref(obj, lambda _r: signal.raise_signal(signal.SIGINT))  # noqa: F841
    del obj  # the callback runs here; its KeyboardInterrupt is printed and dropped


def _sigint_in_except_base_exception() -> None:
    """What a library's ``except BaseException`` does to an interrupt that lands inside it."""
    try:
        signal.raise_signal(signal.SIGINT)
    except BaseException:  # noqa: BLE001
        pass



@pytest.mark.parametrize("swallow", [_sigint_in_a_weakref_callback, _sigint_in_except_base_exception])
def test_check_raises_once_an_interrupt_was_swallowed(swallow, monkeypatch):
    dropped: list[type] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda u: dropped.append(u.exc_type))
    handler, old = interrupts.install()
    try:
        interrupts.check()  # nothing has come: no-op
        assert not interrupts.requested()
        swallow()  # no exception comes out
        assert dropped == ([KeyboardInterrupt] if swallow is _sigint_in_a_weakref_callback else [])
        assert handler.count == 1 and interrupts.requested()
        with pytest.raises(KeyboardInterrupt):
            interrupts.check()
        signal.raise_signal(signal.SIGINT)  # a second Ctrl-C only counts: clean-up is not cut short
        assert handler.count == 2
    finally:
        interrupts.restore(old)
    assert signal.getsignal(signal.SIGINT) is old
    assert not interrupts.requested()
    interrupts.check()  # no handler installed (library use): no-op


def test_first_interrupt_raises_where_the_main_thread_is():
    handler, old = interrupts.install()
    try:
        with pytest.raises(KeyboardInterrupt):
            signal.raise_signal(signal.SIGINT)
        assert handler.count == 1
    finally:
        interrupts.restore(old)


# the third frame's estimate sets off a weakref callback that the SIGINT lands in (as in CI)
_WRAP = r"""
import signal, sys, weakref
import perception.estimator as pe
orig = pe.BlockPoseEstimator.estimate
calls = [0]
class Obj:
    pass
def estimate(self, frame):
    calls[0] += 1
    if calls[0] == 3:
        obj = Obj()
        ref = weakref.ref(obj, lambda r: signal.raise_signal(signal.SIGINT))
        del obj
    return orig(self, frame)
pe.BlockPoseEstimator.estimate = estimate
from s2r.cli import main
sys.exit(main())
"""


@pytest.mark.slow
def test_estimate_stops_on_a_swallowed_interrupt_and_writes_nothing(tmp_path):
    src = tmp_path / "in"
    src.mkdir()
    assert main(["synth", "record", "--out", str(src / "rec.h5"), "--frames", "8", "--no-robot"]) == 0
    work = tmp_path / "work"
    work.mkdir()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    p = subprocess.run([sys.executable, "-c", _WRAP, "estimate", str(src / "rec.h5"), "--rig",
                        str(ROOT / "fixtures" / "rig_synthetic.yaml"), "--out", "p.h5", "--rrd", "p.rrd"],
                       cwd=work, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 130, p.stderr[-800:]
    assert "Exception ignored in" in p.stderr, "the interrupt was not swallowed as in CI: the test proves nothing"
    assert "s2r: interrupted" in p.stderr and "s2r: error" not in p.stderr, p.stderr[-800:]
    # stopped at the next frame's check (after 3 of 8), not at the end
    done = [int(n) for n in re.findall(r"\| *(\d+)/8 ", p.stderr)]
    assert done and max(done) == 3, done
    assert os.listdir(work) == []


def test_a_swallowed_interrupt_after_the_last_check_is_reported(capsys, monkeypatch):
    """The work finished: its rc and output as usual, and a line that says the outputs are complete."""
    import json

    import s2r.commands.robot as robot_cmd

    real = robot_cmd.print_json

    def late(obj):
        _sigint_in_a_weakref_callback()
        real(obj)

    monkeypatch.setattr(robot_cmd, "print_json", late)
    monkeypatch.setattr(sys, "unraisablehook", lambda u: None)  # Python drops it (what CI saw)
    assert main(["robot", "fk", "--q", "0,-1.57,1.57,-1.57,-1.57,0", "--json"]) == 0
    out, err = capsys.readouterr()
    assert len(json.loads(out)["q"]) == 6
    assert "s2r: Ctrl-C came as the work was finishing" in err and "s2r: interrupted" not in err
