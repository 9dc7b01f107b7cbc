"""Ctrl-C and SIGTERM while planning: exit 130 / 143, one line, no traceback, no output."""
from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import SCENARIOS


def _interrupt(tmp_path: Path, sig: int, after_s: float) -> tuple[int, str, Path]:
    out = tmp_path / f"plan-{sig}-{after_s}"
    proc = subprocess.Popen([sys.executable, "-m", "planner", "plan",
                             str(SCENARIOS / "moons-batch1-0052.json"), "--out", str(out)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    time.sleep(after_s)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=60)
    return proc.returncode, err, out


@pytest.mark.parametrize("sig, code", [(signal.SIGINT, 130), (signal.SIGTERM, 143)],
                         ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("after_s", [1.0, 3.0, pytest.param(6.0, marks=pytest.mark.slow)])
def test_a_signal_stops_the_plan_cleanly(tmp_path, sig, code, after_s):
    rc, err, out = _interrupt(tmp_path, sig, after_s)
    if rc == 0:
        pytest.skip("the plan finished before the signal")   # a fast machine
    if rc == -sig and not err:
        # (on a loaded machine the signal can come before the interpreter has run a
        # line of the planner: the default action ends it, and nothing is written)
        assert not out.exists() and not list(tmp_path.glob(".*"))
        return
    assert rc == code, err
    assert "Traceback" not in err and "Error" not in err, err
    lines = [line for line in err.splitlines() if not line.startswith("planner: compiling")]
    assert len(lines) == 1 and "interrupted" in lines[0], err
    assert not out.exists()
    assert not list(tmp_path.glob(".*")), "a partial output was left"


def test_a_signal_inside_a_class_body_is_remembered():
    """Python wraps an exception raised in ``__set_name__`` in a RuntimeError (as when
    the signal comes while a module defining a dataclass is imported); the guard still
    knows that a signal came, so the CLI reports an interrupt, not a traceback."""
    import os

    from planner.cli.interrupts import SignalGuard

    class Interrupting:
        def __set_name__(self, owner, name):
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.5)             # the handler runs here

    with SignalGuard() as guard, pytest.raises(RuntimeError) as caught:
        type("Defined", (), {"field": Interrupting()})
    assert guard.received == signal.SIGINT
    assert guard.exit_code() == 130
    assert type(caught.value.__cause__).__name__ == "InterruptedByUser"
