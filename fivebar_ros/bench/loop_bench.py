"""Loop benchmark: the one-process robot (driver, estimator, controller on one loop) against the separate suite.

Two parts (``--only can,trials``):

- ``can``: the robot's nodes (``fivebar_ros.nodes.robot``: RobotHost, the CAN driver part, the
  estimator and the controller) in this process, ``backend: can`` against a
  :class:`fivebar_ros.sim.emulator.RobotEmulator` streaming at 500 Hz. ``--emulator process`` (the
  default): the emulator in a process of its own (``fivebar-emulator``), the driver on python-can's
  ``socketcand`` bus to it over localhost TCP, as the robot's devices are apart from its computer
  (a machine without ``vcan`` has no other bus between processes); the emulator process' CPU is
  printed beside. ``--emulator thread``: the emulator's thread in this process on a ``virtual`` bus
  (python-can's ``virtual`` bus connects buses of one process only); its thread's CPU is left out,
  its share of the GIL is not. This bench's main thread is left out in both. The plant
  is held at rest for ``--rest`` s (the estimator's gyro bias window), then released: a rolling step
  from rest under the law at 500 Hz. Over ``--seconds`` s after the release, per telemetry rate
  (``--telemetry`` Hz, 0 = every cycle): the CPU of the loop's threads from /proc (the loop thread,
  the telemetry thread, the executor and the native DDS threads: what the robot process costs), the
  loop's overruns, and the latency from the newest sensor frame of a cycle on the bus (its python-can
  timestamp) to the command's frames written, median and p99, in periods. Then ``--idle`` s with the
  plant held: the overruns idle.
- ``trials``: ``--trials`` K wall-clock ``fivebar-trial`` runs (kappa 0.8, the simulated robot) per suite,
  separate and composed (full-rate telemetry; then one composed at 100 Hz), with the strict
  reproduction (phi_G within 0.3 deg of the offline run) and the offline outcome (the pass of 90 deg
  and the landing) counted per suite, and the CPU per process from the trial's summary
  (fraction of one core over the rolling step; the composed loop then also steps the simulated
  plant, which the separate suite's mock_driver process does).

Figures, never assertions. Run: ``python -m fivebar_ros.bench.loop_bench [--only can,trials]
[--seconds 4] [--rest 1.2] [--idle 3] [--telemetry 0 100] [--phase-lead 0 0.0003] [--emulator process]
[--trials 1]
[--realtime-priority 30] [--cpu-affinity 1] [--json PATH]``; under competing load:
``scripts/under-load 1 python -m fivebar_ros.bench.loop_bench`` (label the figures so).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import tempfile
import threading
import time
import uuid
from pathlib import Path
from typing import Any

import numpy as np

from fivebar_ros.bench import harness

NAME = "loop_bench"
PERIOD_S = 0.002
EMULATORS = ("process", "thread")


def build_parser() -> argparse.ArgumentParser:
    p = harness.parser(NAME, __doc__)
    p.add_argument("--only", default="can,trials", help="comma-separated parts: can, trials (default %(default)s)")
    p.add_argument("--seconds", type=harness.positive(float), default=4.0, help="s measured after the release")
    p.add_argument("--rest", type=harness.positive(float), default=1.2, help="s held at rest first (the gyro bias)")
    p.add_argument("--idle", type=harness.positive(float), default=3.0, help="s held idle for the idle overruns")
    p.add_argument("--telemetry", type=float, nargs="+", default=[0.0, 100.0],
                   help="telemetry rates, Hz (0: every cycle; default %(default)s)")
    p.add_argument("--trials", type=harness.positive(int), default=1,
                   help="wall-clock trials per suite (kappa 0.8; default %(default)s), then one composed at 100 Hz")
    p.add_argument("--phase-lead", type=float, nargs="+", default=[0.0, 0.0003],
                   help="s, the loop's phase lead on the sensor frames (0: no phase lock; read_wait twice it)")
    p.add_argument("--realtime-priority", type=int, default=0,
                   help="SCHED_FIFO priority 1-99 of the robot's loop thread (robot:realtime_priority; 0: normal "
                        "scheduling, the default)")
    p.add_argument("--emulator", choices=EMULATORS, default="process",
                   help="where the CAN part's emulator runs (default %(default)s; module docstring)")
    p.add_argument("--cpu-affinity", type=int, nargs="+", default=[-1],
                   help="CPUs of the loop thread (robot:cpu_affinity; -1: none, the default)")
    return p


def _robot_nodes(interface: str, channel: str, telemetry_hz: float, phase_lead: float, read_wait: float,
                 rt: tuple[int, list[int]] = (0, [-1])) -> tuple[Any, list[Any]]:
    """The robot process' nodes in this process: host, CAN driver, estimator, controller."""
    from rclpy.parameter import Parameter

    from fivebar_ros.model.dynamics import RobotModel
    from fivebar_ros.nodes.robot import CanDriverPart, ControllerPart, EstimatorPart, RobotHost
    from fivebar_ros.sim.plant import PAPER_Q0

    model = RobotModel.load()
    ns = f"/loopbench_{uuid.uuid4().hex[:8]}"
    host = RobotHost(model, namespace=ns, parameter_overrides=[
        Parameter("backend", value="can"), Parameter("telemetry_rate_hz", value=float(telemetry_hz)),
        Parameter("phase_lead", value=float(phase_lead)), Parameter("read_wait", value=float(read_wait)),
        Parameter("realtime_priority", value=int(rt[0])), Parameter("cpu_affinity", value=[int(c) for c in rt[1]])])
    est = EstimatorPart(host, namespace=ns, parameter_overrides=[
        Parameter("contact_case", value="A"), Parameter("phi0", value=float(PAPER_Q0[4]))])
    # start_rate 0: the law from the release on (the robot starts from rest, below any start_rate)
    ctl = ControllerPart(host, namespace=ns, parameter_overrides=[Parameter("kappa", value=0.8),
                                                                  Parameter("start_rate", value=0.0)])
    drv = CanDriverPart(host, namespace=ns, parameter_overrides=[
        Parameter("can_interface", value=interface), Parameter("can_channel", value=channel),
        Parameter("device_timeout", value=1.0)])
    return host, [host, est, ctl, drv]


def _cpu(t0: dict[int, Any], t1: dict[int, Any], skip: set[int], wall: float) -> dict[str, float]:
    delta = harness.thread_cpu_delta(t0, t1)
    names = {t.native_id: t.name for t in threading.enumerate() if t.native_id is not None}
    out = {"total": 0.0, "robot-loop": 0.0, "robot-telemetry": 0.0, "executor": 0.0, "native": 0.0}
    for tid, st in delta.items():
        if tid in skip:
            continue
        name = names.get(tid, "")
        key = name if name in out else ("executor" if name == "robot-executor" else "native")
        out[key] += st.total / wall
        out["total"] += st.total / wall
    return out


def _window(loop: Any, seconds: float, skip: set[int]) -> tuple[float, dict[str, float], int, int]:
    """``seconds`` of the running loop: (wall s, CPU by thread group, overruns, cycles)."""
    o0, c0, t0, w0 = loop.stats.overruns, loop.stats.cycles, harness.thread_cpu(), time.perf_counter()
    time.sleep(seconds)
    wall = time.perf_counter() - w0
    return wall, _cpu(t0, harness.thread_cpu(), skip, wall), loop.stats.overruns - o0, loop.stats.cycles - c0


class _ThreadEmulator:
    """The emulator's thread in this process, on a python-can ``virtual`` bus."""

    interface = "virtual"

    def __init__(self) -> None:
        from fivebar_ros.model.dynamics import RobotModel
        from fivebar_ros.sim.emulator import RobotEmulator
        from fivebar_ros.sim.plant import PAPER_Q0, RollingPlant

        self.channel = f"fivebar-loopbench-{uuid.uuid4().hex}"
        plant = RollingPlant(RobotModel.load(), case="A", q0=PAPER_Q0, qd0=np.zeros(5))
        self._emu = RobotEmulator(self.channel, plant=plant, hold=True).start()

    def release(self) -> None:
        self._emu.set_hold(False)

    def cpu_s(self) -> float | None:
        return None

    def stop(self) -> None:
        self._emu.stop()


class _ProcessEmulator:
    """``fivebar-emulator --hold`` in a process of its own; the driver reaches it by socketcand."""

    interface = "socketcand"
    channel = "can0"

    def __init__(self) -> None:
        from fivebar_ros.cli.emulator import EmulatorProcess

        self._child = EmulatorProcess("--hold")
        self.config = self._child.can_config

    def release(self) -> None:
        self._child.ask("release", "release: ")

    def cpu_s(self) -> float | None:
        from fivebar_ros.procstat import process_cpu_s

        return process_cpu_s(self._child.proc.pid)

    def stop(self) -> None:
        self._child.close()


@contextlib.contextmanager
def _can_config(config: dict[str, Any] | None) -> Any:
    """python-can's ``CAN_CONFIG`` (the socketcand server's host and port) while the driver opens its bus."""
    old = os.environ.get("CAN_CONFIG")
    if config is not None:
        os.environ["CAN_CONFIG"] = json.dumps(config)
    try:
        yield
    finally:
        if config is not None:
            if old is None:
                os.environ.pop("CAN_CONFIG", None)
            else:
                os.environ["CAN_CONFIG"] = old


def can_run(seconds: float, rest: float, idle: float, telemetry_hz: float, phase_lead: float = 0.0,
            read_wait: float = 0.0, rt: tuple[int, list[int]] = (0, [-1]), emulator: str = "process") -> dict[str, Any]:
    """One run of the ``can`` part at one telemetry rate (module docstring)."""
    from fivebar_ros.nodes.run import SPIN_TIMEOUT, make_executor

    emu: _ThreadEmulator | _ProcessEmulator = _ProcessEmulator() if emulator == "process" else _ThreadEmulator()
    host, nodes = _robot_nodes(emu.interface, emu.channel, telemetry_hz, phase_lead, read_wait, rt)
    executor = make_executor("events")
    for n in nodes:
        executor.add_node(n)
    spinner = harness.SpinThread(executor, SPIN_TIMEOUT, name="robot-executor").start()
    lat: list[float] = []
    try:
        drv, ctl = nodes[3], nodes[2]
        with _can_config(getattr(emu, "config", None)):
            drv.trigger_configure()
        ctl.trigger_configure()
        ctl.trigger_activate()
        drv.trigger_activate()
        loop = host.loop
        backend = drv.backend
        assert loop is not None and backend is not None

        def on_cycle(rec: Any, inner: Any = loop.on_cycle) -> None:
            inner(rec)
            if rec.samples.joints is not None and backend.wire_s > 0.0:
                lat.append(time.time() - backend.wire_s)

        loop.on_cycle = on_cycle
        time.sleep(rest)
        skip = {t.native_id for t in threading.enumerate()
                if (t.name.startswith("emulator") or t is threading.main_thread()) and t.native_id is not None}
        _, idle_cpu, idle_over, idle_cycles = _window(loop, idle, skip)  # held at rest, the law commanding
        emu.release()  # the rolling step from rest
        lat.clear()
        e0 = emu.cpu_s()
        wall, cpu, over, cycles = _window(loop, seconds, skip)
        e1 = emu.cpu_s()
        emu_cpu = (e1 - e0) / wall if e0 is not None and e1 is not None else None
        tel = host.telemetry.counters() if host.telemetry is not None else {}
        valid = host.estimator is not None and host.estimator.status().phase == "tracking"
    finally:
        for n in reversed(nodes):
            try:
                if n is nodes[3]:
                    n.trigger_deactivate()
            except Exception:  # noqa: BLE001 - best effort teardown
                pass
        spinner.stop()
        for n in reversed(nodes):
            n.destroy_node()
        emu.stop()
    periods = np.asarray(lat) / PERIOD_S
    return {"telemetry_hz": telemetry_hz, "phase_lead": phase_lead, "read_wait": read_wait, "realtime": host.rt_line,
            "emulator": emulator, "emulator_cpu": emu_cpu,
            "wall": wall, "cpu": cpu, "idle_cpu": idle_cpu, "cycles": cycles,
            "overruns": over, "overrun_pct": 100.0 * over / max(1, cycles + over),
            "idle_cycles": idle_cycles, "idle_overruns": idle_over,
            "idle_overrun_pct": 100.0 * idle_over / max(1, idle_cycles + idle_over),
            "latency_median_periods": float(np.median(periods)) if periods.size else float("nan"),
            "latency_p99_periods": float(np.percentile(periods, 99)) if periods.size else float("nan"),
            "latency_samples": int(periods.size), "telemetry": tel, "estimator_tracking": valid}


def trial_cpu(suite: str, telemetry_hz: float | None, domain_id: int, duration: float = 1.5,
              rt: tuple[int, list[int]] = (0, [-1])) -> dict[str, Any]:
    """One wall-clock trial (kappa 0.8, the simulated robot) of ``suite``; its summary's CPU and outcome."""
    from fivebar_ros.topics import NODE_CONTROLLER
    from fivebar_ros.trial.report import report
    from fivebar_ros.trial.runner import Trial

    overrides: dict[str, dict[str, Any]] = {NODE_CONTROLLER: {"kappa": 0.8}}
    if telemetry_hz is not None:
        overrides["robot"] = {"telemetry_rate_hz": float(telemetry_hz), "realtime_priority": int(rt[0]),
                              "cpu_affinity": [int(c) for c in rt[1]]}
    with tempfile.TemporaryDirectory() as d:
        tr = Trial(Path(d), overrides=overrides, domain_id=domain_id, quiet=True, clock="wall", suite=suite)
        err = ""
        try:
            tr.start()
            tr.bring_up(60.0)
            tr.note_settings(duration)
            tr.go()
            tr.meta["end"] = tr.run_for(duration)
        except (RuntimeError, TimeoutError) as exc:
            err = str(exc).splitlines()[0]
        finally:
            bag = tr.finish()
        if err or bag is None:
            return {"suite": suite, "error": err or "no bag"}
        s = report(bag, Path(d), extra={"processes": tr.exit_codes}, plots=False)
        cpu = dict(tr.meta.get("cpu") or s.get("cpu") or {})
    wall = float(cpu.get("wall_s") or float("nan"))
    per = {k: float(v) / wall for k, v in dict(cpu.get("cpu_s", {})).items() if k != "recorder" and v is not None}
    off = s.get("offline", {})
    same = (bool(s.get("passed_90")) == bool(off.get("offline_passed_90"))
            and (s.get("landing_time") is not None) == (off.get("offline_end") == "landed"))
    return {"suite": suite, "telemetry_hz": telemetry_hz, "cpu": per, "nodes_total": sum(per.values()),
            "reproduced": bool(s.get("reproduced")), "reason": s.get("reproduced_reason", ""),
            "same_outcome": same, "loop": s.get("loop", {})}


def measure(args: argparse.Namespace) -> dict[str, Any]:
    parts = {p.strip() for p in args.only.split(",") if p.strip()}
    rt = (int(args.realtime_priority), [int(c) for c in args.cpu_affinity])
    out: dict[str, Any] = {"realtime_priority": rt[0], "cpu_affinity": rt[1]}
    print("loop benchmark (the robot executable's loop; docs/realtime.md)")
    if "can" in parts:
        out["can"] = []
        for hz, lead in [(hz, lead) for lead in args.phase_lead for hz in args.telemetry]:
            with harness.rclpy_context(own=False):
                r = can_run(args.seconds, args.rest, args.idle, hz, lead, 2.0 * lead, rt, args.emulator)
            out["can"].append(r)
            c = r["cpu"]
            label = ("every cycle" if hz <= 0 else f"{hz:g} Hz") + (f", phase lead {lead * 1e3:g} ms" if lead else "")
            emu_cpu = (f"emulator process {r['emulator_cpu']:.3f} core" if r["emulator_cpu"] is not None
                       else "emulator thread in this process")
            print(f"  CAN backend, telemetry {label} ({r['realtime']}; {emu_cpu}): rolling step {r['wall']:.1f} s: robot process {c['total']:.3f} core "
                  f"(loop {c['robot-loop']:.3f}, telemetry {c['robot-telemetry']:.3f}, executor {c['executor']:.3f}, "
                  f"native/DDS {c['native']:.3f}); overruns {r['overruns']} of {r['cycles']} ({r['overrun_pct']:.2f} %); "
                  f"sensor frame -> command median {r['latency_median_periods']:.2f}, p99 {r['latency_p99_periods']:.2f} "
                  f"periods ({r['latency_samples']} cycles); idle: {r['idle_cpu']['total']:.3f} core, overruns "
                  f"{r['idle_overruns']} of {r['idle_cycles']} ({r['idle_overrun_pct']:.2f} %); estimator tracking "
                  f"{r['estimator_tracking']}; telemetry {r['telemetry']}")
    if "trials" in parts:
        out["trials"] = []
        base = 40 + (int(time.time()) % 40)
        runs = [("separate", None), ("composed", 0.0)] * args.trials + [("composed", 100.0)]
        for i, (suite, hz) in enumerate(runs):
            r = trial_cpu(suite, hz, base + i % 50, rt=rt)
            out["trials"].append(r)
            if "error" in r:
                print(f"  trial {suite}: failed: {r['error']}")
                continue
            per = ", ".join(f"{k} {v:.2f}" for k, v in r["cpu"].items())
            label = "" if hz is None else (" telemetry every cycle" if hz <= 0 else f" telemetry {hz:g} Hz")
            print(f"  wall-clock trial {suite}{label}: {per}; nodes total {r['nodes_total']:.2f} core; "
                  f"reproduced {r['reproduced']} ({r['reason']}); loop {r['loop']}")
        for suite in ("separate", "composed"):
            rs = [r for r in out["trials"] if r["suite"] == suite and r.get("telemetry_hz") in (None, 0.0)]
            ok = sum(bool(r.get("reproduced")) for r in rs)
            outcome = sum(bool(r.get("same_outcome")) for r in rs)
            print(f"  {suite}: strict (phi_G within 0.3 deg) {ok} of {len(rs)}, the offline outcome {outcome} of {len(rs)}")
    return out


def main(argv: list[str] | None = None) -> int:
    return harness.run(NAME, build_parser(), measure, argv)


if __name__ == "__main__":
    raise SystemExit(main())
