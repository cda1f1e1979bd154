"""The benchmark harness (fivebar_ros/bench/harness.py, report.py, fivebar_ros/procstat.py) and the
test suite's marker tables (test/conftest.py).

Benchmarks print figures and no test decides on them; what is checked here is the machinery that
the figures go through: the percentiles (against numpy's), the /proc reader (against the kernel's
other CPU clocks for this process and thread, and on a synthetic stat line), the JSON record (its
keys, strict JSON, the printed text kept), the page generated from records, every bench module
taking the shared flags, and that every test the marker tables name exists.
"""

from __future__ import annotations

import argparse
import ast
import importlib
import json
import math
import os
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from fivebar_ros import procstat
from fivebar_ros.bench import harness, report
from fivebar_ros.bench.__main__ import main as bench_main
from fivebar_ros.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
#: CPU-time readings from /proc come in whole clock ticks; two clocks of one process or thread agree
#: within a tick each way (the kernel scales utime + stime to the precise runtime, then truncates)
TICK = 1.0 / procstat.CLK_TCK


# -- statistics --------------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [1, 2, 3, 10, 101, 1000])
def test_percentiles_match_numpy(n: int) -> None:
    rng = np.random.default_rng(n)
    x = rng.lognormal(size=n)
    x[: n // 3] = x[0]  # ties
    for p in (0.0, 1.0, 25.0, 50.0, 90.0, 99.0, 99.9, 100.0):
        assert harness.percentile(x, p) == pytest.approx(float(np.percentile(x, p)), rel=1e-12, abs=0.0)
    s = harness.stats(x, scale=1e3, percentiles=(50.0, 99.0, 99.9))
    assert s["n"] == n
    assert s["median"] == pytest.approx(float(np.median(x)) * 1e3, rel=1e-12)
    assert s["p99"] == pytest.approx(float(np.percentile(x, 99)) * 1e3, rel=1e-12)
    assert s["p99.9"] == pytest.approx(float(np.percentile(x, 99.9)) * 1e3, rel=1e-12)
    assert s["mean"] == pytest.approx(float(np.mean(x)) * 1e3, rel=1e-12)
    assert (s["min"], s["max"]) == (float(x.min()) * 1e3, float(x.max()) * 1e3)


def test_stats_of_nothing_are_nan_and_a_bad_percentile_is_refused() -> None:
    s = harness.stats([])
    assert s["n"] == 0 and all(math.isnan(s[k]) for k in ("mean", "min", "max", "median", "p99"))
    assert harness.fmt_stats(s, "ms") == "no samples"
    assert math.isnan(harness.percentile([], 50.0))
    with pytest.raises(ValueError, match="101"):
        harness.percentile([1.0, 2.0], 101.0)


def test_fmt_stats_prints_the_summary() -> None:
    s = harness.stats([0.001, 0.002, 0.003], scale=1e3)
    assert harness.fmt_stats(s, "ms") == "median 2.00 ms, p99 2.98 ms, max 3.00 ms (n=3)"


def test_positive_refuses_zero_naming_it() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--seconds", type=harness.positive(float))
    assert p.parse_args(["--seconds", "2.5"]).seconds == 2.5
    with pytest.raises(SystemExit):
        p.parse_args(["--seconds", "0"])


# -- the /proc reader --------------------------------------------------------------------------------


def _busy(cpu_s: float) -> None:
    end = time.thread_time() + cpu_s
    while time.thread_time() < end:
        pass


def test_read_stat_counts_fields_after_a_command_name_with_spaces_and_parentheses(tmp_path: Path) -> None:
    # fields 14 and 15 of proc(5): utime 250, stime 75 ticks
    rest = "S 1 2 3 4 5 6 7 8 9 10 250 75 0 0 20 0 1 0 100 1000 10"
    path = tmp_path / "stat"
    path.write_text(f"4242 (a b) (c)) {rest}\n")
    st = procstat.read_stat(path)
    assert st.comm == "a b) (c)"
    assert st.user == pytest.approx(250 * TICK) and st.system == pytest.approx(75 * TICK)
    assert st.total == pytest.approx(325 * TICK)


def test_process_cpu_agrees_with_os_times() -> None:
    _busy(0.05)
    t = os.times()
    own = procstat.process_cpu_s(os.getpid())
    assert own is not None
    assert own == pytest.approx(t.user + t.system, abs=2 * TICK)
    assert procstat.process_cpu_s() == pytest.approx(t.user + t.system, abs=2 * TICK)
    comm = Path("/proc/self/comm").read_text().strip()
    assert procstat.read_stat(f"/proc/{os.getpid()}/stat").comm == comm


def test_process_cpu_of_a_process_that_is_gone_is_none() -> None:
    pid = os.fork()
    if pid == 0:
        os._exit(0)
    os.waitpid(pid, 0)
    assert procstat.process_cpu_s(pid) is None
    meter = harness.CpuMeter({"gone": pid, "me": None}).start()
    _busy(0.02)
    out = meter.stop()
    assert out["gone"] is None and out["me"] is not None and out["me"] > 0.0


def test_thread_cpu_sees_a_busy_thread_as_its_own_clock_does() -> None:
    measured: dict[str, float] = {}

    def work() -> None:
        c0 = time.thread_time()
        _busy(0.15)
        measured["cpu"] = time.thread_time() - c0
        done.wait()

    done = threading.Event()
    th = threading.Thread(target=work, name="busy-probe")
    before = procstat.thread_cpu()
    th.start()
    while "cpu" not in measured:
        time.sleep(0.01)
    after = procstat.thread_cpu()
    done.set()
    th.join()
    delta = procstat.thread_cpu_delta(before, after)
    assert th.native_id in delta
    assert delta[th.native_id].total == pytest.approx(measured["cpu"], abs=2 * TICK)


# -- the record and the page -------------------------------------------------------------------------


def _toy_measure(args: argparse.Namespace) -> dict[str, Any]:
    print(f"toy: {args.n} samples")
    return {"n": args.n, "stats": harness.stats(np.arange(args.n, dtype=float)), "nan": math.nan,
            "array": np.array([1.5, 2.5]), "path": Path("/x")}


def _toy_record(tmp_path: Path, capsys: pytest.CaptureFixture[str], n: int = 5) -> dict[str, Any]:
    p = harness.parser("toy_bench", "A toy bench.\n\nMore text.")
    p.add_argument("--n", type=int, default=3)
    out = tmp_path / "sub" / "toy.json"
    assert harness.run("toy_bench", p, _toy_measure, ["--n", str(n), "--json", str(out)]) == 0
    printed = capsys.readouterr().out
    assert printed.startswith(f"toy: {n} samples\n") and f"wrote {out}" in printed
    return json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


def test_run_writes_a_record_with_the_schema_machine_and_printed_text(tmp_path: Path,
                                                                       capsys: pytest.CaptureFixture[str]) -> None:
    rec = _toy_record(tmp_path, capsys)
    assert tuple(rec) == harness.RECORD_KEYS
    assert rec["schema"] == harness.SCHEMA and rec["bench"] == "toy_bench"
    assert rec["command"] == "python -m fivebar_ros.bench.toy_bench --n 5"  # where the JSON went is left out
    assert rec["args"] == {"n": 5}
    assert rec["text"] == "toy: 5 samples\n"
    assert rec["results"]["n"] == 5 and rec["results"]["nan"] is None
    assert rec["results"]["array"] == [1.5, 2.5] and rec["results"]["path"] == "/x"
    assert rec["results"]["stats"]["median"] == 2.0 and rec["results"]["stats"]["n"] == 5
    m = rec["machine"]
    assert m["cores"] == os.cpu_count() and m["python"].count(".") == 2
    assert m["packages"]["numpy"] == np.__version__ and m["cpu_model"]
    assert len(m["load_average"]) == 3
    assert rec["wall_s"] >= 0.0 and rec["started"].endswith("+00:00")


def test_write_record_refuses_a_record_without_its_keys(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="machine"):
        harness.write_record(tmp_path / "x.json", {k: None for k in harness.RECORD_KEYS if k != "machine"})
    assert not (tmp_path / "x.json").exists()


def test_page_from_records(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    rec = _toy_record(tmp_path, capsys)
    core = dict(rec, bench="core_bench", command="python -m fivebar_ros.bench.core_bench", text="step 1 us\n",
                started="2026-01-02T03:04:05+00:00")
    paths = []
    for r in (core, rec):
        paths.append(tmp_path / f"{r['bench']}.json")
        paths[-1].write_text(json.dumps(r))
    assert report.main([str(p) for p in paths]) == 0
    page = capsys.readouterr().out
    assert page == report.render([report.load_record(p) for p in reversed(paths)])  # the records alone decide
    m = rec["machine"]
    for text in (f"| CPU | {m['cpu_model']} |", f"| cores | {m['cores']} |", f"| Python | {m['python']} |",
                 f"| numpy | {m['packages']['numpy']} |", "`python -m fivebar_ros.bench.core_bench`",
                 "```text\nstep 1 us\n```", "```text\ntoy: 5 samples\n```", f"and {rec['started']} (UTC)"):
        assert text in page
    assert page.index("## core_bench") < page.index("## toy_bench")  # catalog order, unknown benches last
    not_run = page[page.index("## Not run here"):]
    assert "core_bench" not in not_run
    for b in harness.CATALOG[1:]:
        assert f"| {b.name} | `{b.command}` |" in not_run


def test_page_refuses_what_is_not_a_record(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps({"schema": "other/1"}))
    with pytest.raises(ConfigError, match=r"bad\.json.*'other/1'"):
        report.load_record(bad)
    bad.write_text("{")
    with pytest.raises(ConfigError, match="bad.json: not a readable JSON"):
        report.load_record(bad)
    assert report.main([str(bad)]) == 2
    assert "bad.json" in capsys.readouterr().err


# -- the bench modules -------------------------------------------------------------------------------


def test_every_bench_module_is_in_the_catalog_and_takes_the_shared_flags() -> None:
    modules = sorted(p.stem for p in (REPO / "fivebar_ros" / "bench").glob("*_bench.py"))
    assert modules == sorted(b.name for b in harness.CATALOG)
    for b in harness.CATALOG:
        mod = importlib.import_module(f"fivebar_ros.bench.{b.name}")
        assert mod.NAME == b.name
        p = mod.build_parser()
        assert p.prog == f"python -m fivebar_ros.bench.{b.name}"
        args = p.parse_args([*b.args, "--json", "out.json"])
        assert args.json == "out.json" and callable(mod.measure) and callable(mod.main)


def test_bench_runner_refuses_an_unknown_name(capsys: pytest.CaptureFixture[str]) -> None:
    assert bench_main(["core_bench", "no_such_bench"]) == 2
    assert "no_such_bench" in capsys.readouterr().err


# -- the marker tables of test/conftest.py -----------------------------------------------------------


def _test_functions(module: str) -> set[str]:
    tree = ast.parse((REPO / "test" / f"{module}.py").read_text(encoding="utf-8"))
    return {n.name for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)}


def test_marker_tables_name_tests_and_fixtures_that_exist() -> None:
    import conftest

    for module in conftest.INTEGRATION_MODULES | set(conftest.SLOW_TESTS) | set(conftest.SLOW_FIXTURES):
        assert (REPO / "test" / f"{module}.py").is_file(), module
    for module, names in (*conftest.SLOW_TESTS.items(), *conftest.INTEGRATION_TESTS.items()):
        assert (REPO / "test" / f"{module}.py").is_file(), module
        assert names <= _test_functions(module), (module, names - _test_functions(module))
    for module, fixtures in conftest.SLOW_FIXTURES.items():
        assert fixtures <= _test_functions(module), (module, fixtures - _test_functions(module))


def test_trial_bench_takes_suites_and_refuses_an_unknown_one(capsys: pytest.CaptureFixture[str]) -> None:
    from fivebar_ros.bench import trial_bench

    parser = trial_bench.build_parser()
    assert parser.parse_args([]).suite == ["separate"]
    assert parser.parse_args(["--suite", "composed,separate"]).suite == ["composed", "separate"]
    with pytest.raises(SystemExit):
        parser.parse_args(["--suite", "composed,bogus"])
    assert "bogus" in capsys.readouterr().err
