"""fivebar-emulator: the simulated robot's CAN devices in a process of their own, served over socketcand.

The robot emulator (:class:`fivebar_ros.sim.emulator.RobotEmulator`: the actuators', encoders' and
gyro's firmware on the simulated robot) runs on a python-can ``virtual`` bus inside this process,
and a socketcand server (:mod:`fivebar_ros.can.socketcand`) makes that bus reachable over TCP. A
driver in another process then talks to it as it would to the robot, on a real python-can bus:

```bash
fivebar-emulator --port 29536 &
CAN_CONFIG='{"host": "127.0.0.1", "port": 29536, "tcp_tune": true}' \
  ros2 run fivebar_ros driver --ros-args -p can_interface:=socketcand -p can_channel:=can0
```

This is the bench set-up of a machine without ``vcan`` (the kernel module, or the right to create
one): the driver's process and the devices' process apart, as on the robot.

The first line on stdout is ``listening on HOST:PORT`` (``--port 0``: a free port, chosen by the
system). Commands on stdin, a line each: ``hold`` (the plant stands still), ``release`` (the plant
integrates), ``status`` (the emulator's and the server's counters as one line), ``truth`` (the
actuators' enabled state and applied torque, N m, as ``truth: {json}``), ``quit``; end of input quits
too. SIGINT or SIGTERM quit.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import queue
import signal
import subprocess
import sys
import threading
import uuid
from typing import Any

import numpy as np

from fivebar_ros.cli.common import load_model, run_cli
from fivebar_ros.errors import InputError


#: s the child process may take to import and listen (a loaded machine's imports are slow)
START_TIMEOUT_S = 60.0
#: s to wait for the answer to one stdin command
ANSWER_TIMEOUT_S = 10.0


class EmulatorProcess:
    """``fivebar-emulator --port 0 [ARGS]`` as a child process of this one, driven by its stdin commands.

    :attr:`port` is the port it listens on and :attr:`can_config` the python-can configuration a
    ``socketcand`` bus needs to reach it (``CAN_CONFIG``). Raises ``RuntimeError`` if it does not
    start listening within :data:`START_TIMEOUT_S`."""

    def __init__(self, *args: str) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "fivebar_ros.cli.emulator", "--port", "0", *args],
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
        self.lines: queue.Queue[str] = queue.Queue()
        threading.Thread(target=self._read, name="emulator-stdout", daemon=True).start()
        try:
            first = self.lines.get(timeout=START_TIMEOUT_S)
        except queue.Empty:
            first = ""
        if not first.startswith("listening on "):
            self.close()
            raise RuntimeError(f"fivebar-emulator did not start: {first or 'no output'}")
        host, port = first.removeprefix("listening on ").rsplit(":", 1)
        self.host, self.port = host, int(port)
        self.can_config = {"host": host, "port": self.port, "tcp_tune": True}

    def _read(self) -> None:
        assert self.proc.stdout is not None
        for line in self.proc.stdout:
            self.lines.put(line.strip())

    def ask(self, word: str, prefix: str) -> str:
        """Send the stdin command ``word``; its answer, the next line starting with ``prefix``
        (``queue.Empty`` after :data:`ANSWER_TIMEOUT_S` without one)."""
        assert self.proc.stdin is not None
        self.proc.stdin.write(word + "\n")
        self.proc.stdin.flush()
        while True:
            line = self.lines.get(timeout=ANSWER_TIMEOUT_S)
            if line.startswith(prefix):
                return line

    def truth(self) -> dict[str, Any]:
        """The actuators' ``enabled`` state and ``applied`` torque (N m), by device name."""
        return dict(json.loads(self.ask("truth", "truth: ")[len("truth: "):]))

    def close(self) -> None:
        """``quit`` (the final status line read), or a kill if it does not exit."""
        with contextlib.suppress(OSError, ValueError, queue.Empty):
            if self.proc.poll() is None:
                self.ask("quit", "status: ")
        try:
            self.proc.wait(timeout=ANSWER_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="fivebar-emulator", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1", help="address to listen on (default %(default)s: this machine only)")
    p.add_argument("--port", type=int, default=29536, help="TCP port (0: a free one; default %(default)s)")
    p.add_argument("--devices", default=None, help="device table (default config/devices.yaml)")
    p.add_argument("--config", default=None, help="robot.yaml of the simulated robot (default the package's)")
    p.add_argument("--case", default="A", help="contact case the robot starts in (default %(default)s)")
    p.add_argument("--hold", action="store_true", help="start with the plant held still (stdin 'release' lets it go)")
    p.add_argument("--gyro-noise-density", type=float, default=0.0, help="rad/s/sqrt(Hz) white gyro noise (default 0)")
    p.add_argument("--seed", type=int, default=0, help="seed of the noise and the fault injection (default 0)")
    return p


def _status(emu: Any, server: Any) -> str:
    c = server.counters
    return (f"status: emulator sent {emu.frames_sent}, received {emu.frames_received}, send errors "
            f"{emu.send_errors}; server clients {c.clients}, to client {c.to_client}, to bus {c.to_bus}, "
            f"malformed {c.malformed}, dropped while settling {c.dropped_settling}; plant "
            f"{emu.plant_error or 'running'}")


def _commands(emu: Any, server: Any, done: threading.Event) -> None:
    """The stdin commands (module docstring) until ``quit`` or the end of input."""
    for line in sys.stdin:
        word = line.strip()
        if word in ("hold", "release"):
            emu.set_hold(word == "hold")
            print(f"{word}: done", flush=True)
        elif word == "status":
            print(_status(emu, server), flush=True)
        elif word == "truth":
            truth = emu.truth()
            print("truth: " + json.dumps({"enabled": truth.enabled, "applied": truth.applied}), flush=True)
        elif word == "quit":
            break
        elif word:
            print(f"unknown command {word!r} (hold, release, status, truth, quit)", flush=True)
    done.set()


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def run() -> int:
        if not 0 <= args.port <= 65535:
            raise InputError(f"--port {args.port} is not a TCP port (0-65535)")
        import can

        from fivebar_ros.can.socketcand import SocketcandServer
        from fivebar_ros.sim.emulator import RobotEmulator
        from fivebar_ros.sim.plant import PAPER_Q0, RollingPlant

        channel = f"fivebar-emulator-{uuid.uuid4().hex}"
        plant = RollingPlant(load_model(args.config), case=args.case, q0=PAPER_Q0, qd0=np.zeros(5))
        emu = RobotEmulator(channel, args.devices, plant=plant, hold=args.hold,
                            gyro_noise_density=args.gyro_noise_density, seed=args.seed)
        try:
            server = SocketcandServer(
                lambda _name: can.Bus(interface="virtual", channel=channel, receive_own_messages=False),
                host=args.host, port=args.port)
        except OSError as exc:
            raise InputError(f"cannot listen on {args.host}:{args.port}: {exc}") from exc
        done = threading.Event()
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, lambda *_: done.set())
        emu.start()
        server.start()
        print(f"listening on {server.host}:{server.port}", flush=True)
        threading.Thread(target=_commands, args=(emu, server, done), name="stdin", daemon=True).start()
        try:
            while not done.wait(0.2):
                pass
        finally:
            server.stop()
            emu.stop()
        print(_status(emu, server), flush=True)
        return 0

    return run_cli(run)


if __name__ == "__main__":
    raise SystemExit(main())
