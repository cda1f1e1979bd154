"""SIGINT/SIGTERM in a node process (fivebar_ros/nodes/shutdown.py, run.py), under both executors.

- :class:`ShutdownSignals`: a signal sets a flag and raises nothing; a second one is counted only.
- :func:`run_node` in a child process, with a toy node whose timer raises a signal in the executor
  thread: the spin loop ends, ``on_signal`` runs with the context still up, then ``destroy_node``
  (during which a second, different signal arrives and interrupts nothing), ``cleanup``, and the
  context is shut down last; exit status 0. For ``events`` and ``single``.
- The installed estimator, controller and mock_driver with ``executor:=events``: SIGINT or SIGTERM,
  exit status 0, run_node's own shutdown (its log line), no segfault.

No timed assertion: the waits have generous deadlines that only turn a hang into a failure. (The
driver's signal test, with its zero torque + disable frames, is test_driver_node.py's.)
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
import uuid
from collections.abc import Callable
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

from fivebar_ros.nodes.shutdown import ShutdownSignals  # noqa: E402

EXECUTORS = ("events", "single")


def test_a_signal_sets_the_flag_and_raises_nothing() -> None:
    before = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    flag = ShutdownSignals().install()
    try:
        assert not flag.received and flag.count == 0 and flag.name() == "request"
        signal.raise_signal(signal.SIGTERM)  # delivered to this thread before raise_signal returns
        assert flag.received and flag.count == 1 and flag.first == signal.SIGTERM and flag.name() == "SIGTERM"
        first_time = flag.first_time
        signal.raise_signal(signal.SIGINT)  # no KeyboardInterrupt: counted, the first one stays
        assert flag.count == 2 and flag.first == signal.SIGTERM and flag.first_time == first_time
    finally:
        flag.restore()
    assert {sig: signal.getsignal(sig) for sig in before} == before  # restore() put the runner's back


CHILD = r"""
import json, signal, sys
import rclpy
from rclpy.node import Node
from fivebar_ros.nodes.run import run_node

kind, first, second = sys.argv[1], signal.Signals[sys.argv[2]], signal.Signals[sys.argv[3]]
log = []

class Toy(Node):
    def __init__(self):
        super().__init__(f"toy_{sys.argv[4]}")
        self.ticks = 0
        self.timer = self.create_timer(0.01, self.tick)

    def tick(self):
        self.ticks += 1
        if self.ticks == 3:  # in the executor's callback, as a signal may land anywhere
            signal.raise_signal(first)
            log.append("callback went on")

    def destroy_node(self):
        log.append(("destroy", rclpy.ok()))
        signal.raise_signal(second)  # a second signal in the middle of the teardown
        log.append("teardown went on")
        super().destroy_node()

def on_signal(node):
    log.append(("on_signal", rclpy.ok(), node.ticks))
    raise KeyboardInterrupt  # the controller's hook ends this way

run_node(Toy, "toy", ["--ros-args", "-p", f"executor:={kind}"], on_signal=on_signal,
         cleanup=lambda node: log.append("cleanup"))
log.append(("after", rclpy.ok()))
print("LOG " + json.dumps(log), flush=True)
"""


@pytest.mark.parametrize("kind", EXECUTORS)
@pytest.mark.parametrize(("first", "second"), [("SIGTERM", "SIGINT"), ("SIGINT", "SIGTERM")])
def test_run_node_shuts_down_in_order_on_a_signal(kind: str, first: str, second: str) -> None:
    proc = subprocess.run([sys.executable, "-X", "faulthandler", "-c", CHILD, kind, first, second, uuid.uuid4().hex[:8]],
                          capture_output=True, text=True, timeout=60.0, env=dict(os.environ))
    assert proc.returncode == 0, proc.stderr
    lines = [s for s in proc.stdout.splitlines() if s.startswith("LOG ")]
    assert lines, proc.stdout + proc.stderr
    log = json.loads(lines[-1][len("LOG "):])
    # the handler raised nothing in the callback; the loop ended at its next check (3 ticks, no more);
    # on_signal and destroy_node ran with the context up; the second signal interrupted nothing;
    # the context went down last
    assert log == ["callback went on", ["on_signal", True, 3], ["destroy", True], "teardown went on", "cleanup",
                   ["after", False]], log
    assert f"{first}: shutting down" in proc.stderr


PARAMS = Path(__file__).resolve().parents[1] / "config" / "params.yaml"
#: (executable, signal, a log line it prints once it runs: configured and active)
EXECUTABLES = [("estimator", signal.SIGINT, "estimating in case"),
               ("estimator", signal.SIGTERM, "estimating in case"),
               ("controller", signal.SIGTERM, "active:"),
               ("mock_driver", signal.SIGINT, "activated"),
               ("mock_driver", signal.SIGTERM, "activated")]


@pytest.mark.parametrize(("name", "sig", "ready"), EXECUTABLES, ids=[f"{n}-{s.name}" for n, s, _ in EXECUTABLES])
def test_node_executable_with_events_exits_0_on_a_signal(node_executable: Callable[[str], Path], tmp_path: Path,
                                                        name: str, sig: signal.Signals, ready: str) -> None:
    exe = node_executable(name)
    log_path = tmp_path / f"{name}.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen([sys.executable, "-X", "faulthandler", str(exe), "--ros-args", "--params-file",
                                 str(PARAMS), "-r", f"__ns:=/sig_{uuid.uuid4().hex[:10]}", "-p", "autostart:=true",
                                 "-p", "executor:=events"], stdout=log, stderr=subprocess.STDOUT, cwd="/")
        try:
            deadline = time.monotonic() + 60.0  # only a hang fails here
            while ready not in log_path.read_text():
                assert proc.poll() is None, log_path.read_text()
                assert time.monotonic() < deadline, f"{name} never printed {ready!r}:\n{log_path.read_text()}"
                time.sleep(0.05)
            proc.send_signal(sig)
            rc = proc.wait(30.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
    text = log_path.read_text()
    assert rc == 0, text
    assert "Segmentation fault" not in text, text
    assert f"{sig.name}: shutting down" in text, text
