"""Benchmark: how often do trials through the node suite reproduce the offline run, per clock and suite?

Runs ``--trials`` K trials of each ``--kappas`` gain with ``fivebar-trial``'s API (the suite as
processes, recorded, reported; each trial on a DDS domain of its own) and prints, per clock and
gain, how many the report calls REPRODUCED (fivebar_ros.trial.report.reproduction: the same pass of
90 deg and end event, the switch within one control period, phi_G within 0.3 deg of the offline run
up to the end), the reasons of the others, and the wall time per trial. On the wall clock it also
prints the loop's health over the rolling step (command gaps, cycles without a command, input ages),
which is what breaks a wall-clock trial on a loaded machine. A bare 1 ms sleeper runs in this process
meanwhile: its overshoot is the machine's scheduling noise in the same run. ``--suite`` chooses what
runs: ``separate`` (a process per node, the default), ``composed`` (driver, estimator and controller
on one loop in the ``robot`` executable, ``fivebar-trial --suite composed``), or both, series by
series in the same run.

No assertions: it prints. Run ``python -m fivebar_ros.bench.trial_bench [--trials K] [--clock
wall,sim] [--suite separate,composed] [--json PATH]``, optionally under competing load: ``scripts/under-load 1 python -m ...`` (one
busy-loop process per count while the bench runs).
"""

from __future__ import annotations

import argparse
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from fivebar_ros.bench import harness
from fivebar_ros.bench.sleeper import Sleeper


def one_trial(out: Path, kappa: float, clock: str, domain_id: int, duration: float = 1.5,
              suite: str = "separate") -> dict[str, Any]:
    """One trial as ``fivebar-trial --clock CLOCK --kappa K --suite SUITE`` runs it; returns its summary
    (or an error)."""
    from fivebar_ros.trial.runner import Trial
    from fivebar_ros.topics import NODE_CONTROLLER
    from fivebar_ros.trial.report import report

    tr = Trial(out, overrides={NODE_CONTROLLER: {"kappa": kappa}}, domain_id=domain_id, quiet=True, clock=clock,
               suite=suite)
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
        return {"reproduced": False, "reproduced_reason": f"trial failed: {err or 'no bag'}"}
    return report(bag, out, extra={"processes": tr.exit_codes}, plots=False)


NAME = "trial_bench"


def build_parser() -> argparse.ArgumentParser:
    """The benchmark's flags."""
    p = harness.parser(NAME, __doc__)
    p.add_argument("--trials", type=harness.positive(int), default=10,
                   help="trials per gain and clock (default %(default)s)")
    p.add_argument("--kappas", default="1.0,0.8", help="gains, comma-separated (default %(default)s)")
    p.add_argument("--clock", default="wall,sim", help="clocks, comma-separated: wall, sim (default %(default)s)")
    p.add_argument("--suite", type=_suites, default=["separate"],
                   help="suites, comma-separated: separate (a process per node), composed (the robot "
                        "executable's one loop) (default separate)")
    return p


def _suites(text: str) -> list[str]:
    """``--suite``: comma-separated names of :data:`fivebar_ros.trial.settings.SUITES`."""
    from fivebar_ros.trial.settings import SUITES

    names = [n.strip() for n in text.split(",") if n.strip()]
    bad = [n for n in names if n not in SUITES]
    if not names or bad:
        raise argparse.ArgumentTypeError(f"{text!r}: each suite must be one of {list(SUITES)}")
    return names


def _series(tmp: Path, clock: str, kappa: float, trials: int, domain: int,
            suite: str = "separate") -> tuple[dict[str, Any], int]:
    """``trials`` trials of one suite, clock and gain (each line printed); their figures and the last
    domain id."""
    ok, same, reasons, walls, health = 0, 0, [], [], []
    for i in range(trials):
        domain = 1 + domain % 100
        t0 = time.monotonic()
        s = one_trial(tmp / f"{suite}_{clock}_{kappa:g}_{i}", kappa, clock, domain, suite=suite)
        walls.append(time.monotonic() - t0)
        ok += bool(s.get("reproduced"))
        o = s.get("offline") or {}
        same += bool(o) and "error" not in o and bool(s.get("passed_90")) == bool(o.get("offline_passed_90")) \
            and s.get("end_event") == o.get("offline_end")
        if not s.get("reproduced"):
            reasons.append(s.get("reproduced_reason", "?"))
        if "loop" in s:
            health.append(s["loop"])
        print(f"  {suite} {clock} kappa {kappa:g} #{i + 1}: {'REPRODUCED' if s.get('reproduced') else 'NOT'}"
              f" ({s.get('reproduced_reason', '')}), {walls[-1]:.1f} s", flush=True)
    wall = harness.stats(walls)
    line = (f"{suite:8} {clock:4} clock, kappa {kappa:g}: {ok} of {trials} reproduced, {same} of {trials} "
            "with the offline outcome (passed 90 deg, end event); "
            f"{wall['median']:.1f} s wall per trial (median)")
    out: dict[str, Any] = {"suite": suite, "clock": clock, "kappa": kappa, "trials": trials, "reproduced": ok,
                           "offline_outcome": same, "wall_per_trial_s": wall, "reasons": sorted(set(reasons))}
    if health:
        gap = max(h["command_gap_max_s"] for h in health)
        miss = int(harness.stats([h["missed_cycles"] for h in health])["median"])
        age = max(h["input_age_max_s"] for h in health)
        line += (f"; worst command gap {gap * 1e3:.1f} ms, median missed cycles {miss}, "
                 f"worst input age {age * 1e3:.1f} ms")
        out.update(command_gap_max_s=gap, missed_cycles_median=miss, input_age_max_s=age)
    print(line, flush=True)
    for r in sorted(set(reasons))[:5]:
        print(f"    not reproduced: {r}")
    return out, domain


def measure(args: argparse.Namespace) -> dict[str, Any]:
    """Run the trials beside the sleeper; print and return the figures."""
    kappas = [float(k) for k in args.kappas.split(",")]
    clocks = [c.strip() for c in args.clock.split(",") if c.strip()]
    sleeper = Sleeper(period=1e-3)
    threading.Thread(target=sleeper.run, daemon=True).start()
    domain = 1
    series = []
    try:
        with tempfile.TemporaryDirectory(prefix="fivebar_trial_bench_") as tmp:
            for suite in args.suite:
                for clock in clocks:
                    for kappa in kappas:
                        row, domain = _series(Path(tmp), clock, kappa, args.trials, domain, suite)
                        series.append(row)
    finally:
        sleeper.stop()
    print(sleeper.summary())
    return {"series": series, "sleeper": sleeper.figures()}


def main(argv: list[str] | None = None) -> int:
    """Print the figures (and with ``--json PATH`` write them)."""
    return harness.run(NAME, build_parser(), measure, argv)


if __name__ == "__main__":
    raise SystemExit(main())
