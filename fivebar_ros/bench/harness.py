"""What every benchmark shares: argument conventions, the CPU meter, statistics, the node-in-thread
runner, and the JSON record that ``docs/benchmarks.md`` is generated from.

A benchmark module has ``NAME``, a ``build_parser()`` made with :func:`parser` (so that it takes
``--json PATH``), a ``measure(args) -> dict`` that prints its figures as text while it runs and
returns them as data, and ``main(argv) = run(NAME, build_parser(), measure, argv)``. :func:`run`
tees what is printed, and with ``--json PATH`` writes one record (:data:`SCHEMA`): the bench, the
command line, its arguments, the machine (CPU model, cores, Python and package versions, load
average), the start date, the wall time, the figures and the printed text.

Benchmarks print figures; no test decides on them (the tests of this module check the harness).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime
import importlib.metadata
import io
import json
import math
import os
import platform
import shlex
import sys
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from fivebar_ros.procstat import StatTimes, process_cpu_s, thread_cpu, thread_cpu_delta

__all__ = [
    "CATALOG", "SCHEMA", "Bench", "CpuMeter", "SpinThread", "StatTimes", "fmt_stats", "jsonable", "machine",
    "parser", "percentile", "process_cpu_s", "rclpy_context", "run", "samples", "spin_for", "stats",
    "thread_cpu", "thread_cpu_delta", "write_record",
]

#: the JSON record's format name (bump when a field changes meaning)
SCHEMA = "fivebar_ros.bench/1"
#: the record's top-level keys, all present in every record
RECORD_KEYS = ("schema", "bench", "command", "args", "machine", "started", "wall_s", "results", "text")


@dataclass(frozen=True)
class Bench:
    """One benchmark module: its name (``fivebar_ros.bench.<name>``), whether it finishes in about a
    minute on a shared 2-core machine (``quick``: ``make bench`` runs it), the extra arguments that
    run uses, and what it needs beyond the ROS-free core."""

    name: str
    quick: bool
    args: tuple[str, ...] = ()
    needs: str = ""
    #: how long a run with the default arguments takes, for the ones ``make bench`` leaves out
    takes: str = ""

    @property
    def command(self) -> str:
        """The command line that runs it (with ``args``)."""
        return " ".join(["python -m", f"fivebar_ros.bench.{self.name}", *self.args])


#: every benchmark, in the order ``python -m fivebar_ros.bench`` runs them
CATALOG: tuple[Bench, ...] = (
    Bench("core_bench", True),
    Bench("estimator_bench", True),
    Bench("controller_bench", True, ("--duration", "3"), "the colcon build (rclpy)"),
    Bench("executor_bench", False, (), "the colcon build (node processes)",
          "about 2 min: 13 node-process windows of warm-up + 5 s"),
    Bench("driver_bench", True, ("--seconds", "3", "--cpu-seconds", "3"), "the colcon build (rclpy)"),
    Bench("mock_bench", False, (), "the colcon build (whole-suite trials)",
          "several minutes: 5 wall-clock trials of the whole suite"),
    Bench("reaction_bench", True, (), "the colcon build (rclpy)"),
    Bench("trial_bench", False, (), "the colcon build (whole-suite trials)",
          "about 40 wall-clock and sim-clock trials of the whole suite, 10 min and more"),
    Bench("loop_bench", False, (), "the colcon build (the robot executable, whole-suite trials)",
          "about 1 min: two 8 s runs of the composed loop on the CAN emulator, three wall-clock trials"),
    Bench("mujoco_bench", True, (), "mujoco (pip install .[mujoco])"),
    Bench("robustness_bench", True, (), "dask distributed (pip install .[cluster])"),
    Bench("replay_bench", False, (), "", "11 replays of the 5.5 s full turn at 1 kHz, several minutes"),
    Bench("suite_turn_bench", False, (), "", "20 replays of the 6 s full turn on sampled robots, about a minute on 2 workers"),
)


# -- arguments ---------------------------------------------------------------------------------------


def parser(name: str, doc: str | None) -> argparse.ArgumentParser:
    """The argument parser of bench ``name``: prog ``python -m fivebar_ros.bench.<name>``, the
    module docstring's first line as description, and the shared ``--json PATH``."""
    first = (doc or name).strip().splitlines()[0].replace("``", "")  # help is plain text, not reST
    p = argparse.ArgumentParser(prog=f"python -m fivebar_ros.bench.{name}", description=first)
    p.add_argument("--json", metavar="PATH", default=None,
                   help="also write the figures, the machine and the printed text as JSON here")
    return p


def positive(kind: Callable[[str], Any]) -> Callable[[str], Any]:
    """An argparse type: ``kind`` (int or float) that must be > 0, with an error naming the value."""

    def convert(text: str) -> Any:
        value = kind(text)
        if not value > 0:
            raise argparse.ArgumentTypeError(f"{text!r} must be > 0")
        return value

    convert.__name__ = kind.__name__
    return convert


# -- the CPU meter -----------------------------------------------------------------------------------


class CpuMeter:
    """CPU of processes over a wall-clock window, as fractions of one core (user + system, /proc).

    ``pids`` maps a label to a process id, or None for this process. :meth:`start` reads them,
    :meth:`stop` reads again and returns label -> fraction (None for a process that was gone at
    either reading).
    """

    def __init__(self, pids: Mapping[str, int | None]) -> None:
        self.pids = dict(pids)
        self._t0 = 0.0
        self._c0: dict[str, float | None] = {}
        self.wall = math.nan

    def start(self) -> CpuMeter:
        self._c0 = {k: process_cpu_s(p) for k, p in self.pids.items()}
        self._t0 = time.monotonic()
        return self

    def stop(self) -> dict[str, float | None]:
        c1 = {k: process_cpu_s(p) for k, p in self.pids.items()}
        self.wall = time.monotonic() - self._t0
        out: dict[str, float | None] = {}
        for k, after in c1.items():
            before = self._c0.get(k)
            out[k] = None if before is None or after is None else (after - before) / self.wall
        return out


# -- statistics --------------------------------------------------------------------------------------


def percentile(values: Sequence[float] | np.ndarray, p: float) -> float:
    """The ``p``-th percentile (0..100) with linear interpolation between order statistics (numpy's
    default method); NaN for no values."""
    a = np.sort(np.asarray(values, dtype=float).ravel())
    return _sorted_percentile(a, p)


def _sorted_percentile(a: np.ndarray, p: float) -> float:
    if not 0.0 <= p <= 100.0:
        raise ValueError(f"percentile {p!r} is outside 0..100")
    if a.size == 0:
        return math.nan
    pos = (a.size - 1) * p / 100.0
    lo = int(math.floor(pos))
    hi = min(lo + 1, a.size - 1)
    return float(a[lo] + (a[hi] - a[lo]) * (pos - lo))


def stats(values: Sequence[float] | np.ndarray, scale: float = 1.0,
          percentiles: Sequence[float] = (50.0, 99.0)) -> dict[str, float]:
    """Summary of a sample, each value multiplied by ``scale`` (e.g. 1e3: s -> ms): ``n``, ``mean``,
    ``min``, ``max``, ``median`` and ``p<P>`` for each of ``percentiles`` (one sort for all). An
    empty sample gives n 0 and NaN figures."""
    a = np.sort(np.asarray(values, dtype=float).ravel()) * scale
    out: dict[str, float] = {"n": float(a.size)}
    empty = a.size == 0
    out["mean"] = math.nan if empty else float(a.mean())
    out["min"] = math.nan if empty else float(a[0])
    out["max"] = math.nan if empty else float(a[-1])
    out["median"] = _sorted_percentile(a, 50.0)
    for p in percentiles:
        out[f"p{p:g}"] = _sorted_percentile(a, p)
    return out


def fmt_stats(s: Mapping[str, float], unit: str = "", digits: int = 2, keys: Sequence[str] = ("median", "p99", "max"),
              count: bool = True) -> str:
    """``median 1.23 ms, p99 4.56 ms, max 7.89 ms (n=100)`` from a :func:`stats` summary."""
    if not s.get("n"):
        return "no samples"
    u = f" {unit}" if unit else ""
    body = ", ".join(f"{k} {s[k]:.{digits}f}{u}" for k in keys)
    return body + (f" (n={int(s['n'])})" if count else "")


def samples(fn: Callable[[], object], n: int, warmup: int = 0) -> np.ndarray:
    """Wall time (s, ``perf_counter``) of ``n`` calls of ``fn``, after ``warmup`` untimed ones."""
    for _ in range(warmup):
        fn()
    out = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        fn()
        out[i] = time.perf_counter() - t0
    return out


# -- nodes in a thread -------------------------------------------------------------------------------


class SpinThread:
    """Spin an rclpy executor in a daemon thread (``spin_once(timeout)`` until stopped): the nodes
    added to it run while the bench's main thread measures. A context manager; on exit the thread
    is joined and the executor shut down (the nodes are the caller's to destroy)."""

    def __init__(self, executor: Any, timeout: float = 0.05, name: str = "bench-spin") -> None:
        self.executor = executor
        self.timeout = timeout
        self._running = threading.Event()
        self.thread = threading.Thread(target=self._spin, name=name, daemon=True)

    def _spin(self) -> None:
        while self._running.is_set():
            self.executor.spin_once(timeout_sec=self.timeout)

    def start(self) -> SpinThread:
        self._running.set()
        self.thread.start()
        return self

    def stop(self, join_timeout: float = 2.0) -> None:
        self._running.clear()
        if self.thread.is_alive():
            self.thread.join(timeout=join_timeout)
        self.executor.shutdown(timeout_sec=1.0)

    def __enter__(self) -> SpinThread:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()


def spin_for(executor: Any, seconds: float, timeout: float = 0.05) -> None:
    """Spin ``executor`` in this thread for ``seconds`` s of wall time."""
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        executor.spin_once(timeout_sec=timeout)


@contextlib.contextmanager
def rclpy_context(own: bool = True) -> Iterator[Any]:
    """rclpy initialised for the block: a Context of its own (``own``), or the default one (None is
    yielded). DDS stays on this machine unless ROS_AUTOMATIC_DISCOVERY_RANGE says otherwise."""
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    import rclpy

    if not own:
        rclpy.init()
        try:
            yield None
        finally:
            rclpy.try_shutdown()
        return
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx)
    try:
        yield ctx
    finally:
        ctx.try_shutdown()


# -- the record --------------------------------------------------------------------------------------


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def cpu_model() -> str:
    """The CPU's model name (/proc/cpuinfo; the platform's processor string elsewhere)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, Any]:
    """What the figures were measured on: CPU model, cores, load average, OS, Python and the
    versions of the packages that the figures depend on."""
    packages = {d: _version(d) for d in ("numpy", "pin", "scipy", "python-can", "mujoco")}
    return {
        "cpu_model": cpu_model(),
        "cores": os.cpu_count(),
        "load_average": [round(x, 2) for x in os.getloadavg()],
        "os": platform.platform(),
        "python": platform.python_version(),
        "packages": {k: v for k, v in packages.items() if v is not None},
        "ros_distro": os.environ.get("ROS_DISTRO"),
    }


def jsonable(x: Any) -> Any:
    """``x`` as plain JSON data: numpy scalars and arrays to numbers and lists, tuples to lists,
    Paths to strings, NaN and infinities to None (JSON has no NaN)."""
    if isinstance(x, Mapping):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set, frozenset)):
        return [jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return [jsonable(v) for v in x.tolist()]
    if isinstance(x, np.generic):
        x = x.item()
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, (bool, int, str)) or x is None:
        return x
    if isinstance(x, Path):
        return str(x)
    return repr(x)


def write_record(path: str | Path, record: Mapping[str, Any]) -> None:
    """Write one record as JSON (strict: no NaN), creating the directory."""
    missing = [k for k in RECORD_KEYS if k not in record]
    if missing:
        raise ValueError(f"bench record lacks {missing}")
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(json.dumps(jsonable(record), indent=1, allow_nan=False) + "\n", encoding="utf-8")


class _Tee(io.TextIOBase):
    """Writes to ``out`` and keeps a copy."""

    def __init__(self, out: TextIO) -> None:
        self.out = out
        self.copy = io.StringIO()

    def write(self, s: str) -> int:
        self.out.write(s)
        self.copy.write(s)
        return len(s)

    def flush(self) -> None:
        self.out.flush()


def _command(name: str, argv: Sequence[str]) -> str:
    """The command line, without ``--json PATH`` (where the record went is not part of the run)."""
    kept, skip = [], False
    for a in argv:
        if skip:
            skip = False
        elif a == "--json":
            skip = True
        elif not a.startswith("--json="):
            kept.append(a)
    return shlex.join(["python", "-m", f"fivebar_ros.bench.{name}", *kept])


def run(name: str, p: argparse.ArgumentParser, measure: Callable[[argparse.Namespace], Mapping[str, Any]],
        argv: Sequence[str] | None = None) -> int:
    """Parse ``argv`` (None: sys.argv[1:]), run ``measure`` with what it prints teed, and with
    ``--json PATH`` write the record there. Returns 0 (the exit status)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    started = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")
    host = machine()  # before the run: the load average that the run found
    tee = _Tee(sys.stdout)
    t0 = time.monotonic()
    with contextlib.redirect_stdout(tee):  # type: ignore[type-var]
        results = measure(args)
    wall = time.monotonic() - t0
    if args.json:
        write_record(args.json, {
            "schema": SCHEMA, "bench": name, "command": _command(name, argv),
            "args": {k: v for k, v in vars(args).items() if k != "json"}, "machine": host, "started": started,
            "wall_s": round(wall, 2), "results": results, "text": tee.copy.getvalue(),
        })
        print(f"[{name}] wrote {args.json}", flush=True)
    return 0
