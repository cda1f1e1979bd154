"""Every command-line tool's --help: every flag has help text, every flag with a
default says it, and the descriptions are short plain text (no Sphinx or markdown markup).

ROS-free: the parsers are imported and formatted, nothing is run (fivebar-trial's module imports
rclpy only inside the trial's functions).
"""

from __future__ import annotations

import argparse
import importlib
import math
import re
from pathlib import Path
from typing import Any

import pytest

REPO = Path(__file__).resolve().parents[1]
#: tool -> module with build_parser() and main(argv)
CLIS = {
    "fivebar-sim": "fivebar_ros.cli.sim",
    "fivebar-plan": "fivebar_ros.cli.plan",
    "fivebar-trial": "fivebar_ros.cli.trial",
    "fivebar-plot": "fivebar_ros.cli.plot",
    "fivebar-robustness": "fivebar_ros.cli.robustness",
    "fivebar-singularity-map": "fivebar_ros.cli.singularity_map",
    "fivebar-calibrate": "fivebar_ros.cli.calibrate",
    "fivebar-identify": "fivebar_ros.cli.identify",
    "fivebar-emulator": "fivebar_ros.cli.emulator",
    "fivebar-demo": "fivebar_ros.cli.demo",  # `make demo` (python -m fivebar_ros.cli.demo)
}
#: a --help description: one paragraph of at most this many characters
MAX_DESCRIPTION = 400
#: reStructuredText / Sphinx markup that must not reach a terminal
MARKUP = re.compile(r"``|:(mod|data|func|class|meth|attr|ref|doc):`|\*\*")


def _parser(tool: str) -> argparse.ArgumentParser:
    return importlib.import_module(CLIS[tool]).build_parser()


def _default_forms(value: Any) -> list[str]:
    """How a default may be written in the help: str(), %g for floats, comma- or space-joined lists."""
    if isinstance(value, float):
        return [str(value), f"{value:g}"] + ([str(int(value))] if value.is_integer() else [])
    if isinstance(value, (list, tuple)):
        forms = [str(value)]
        for items in ([str(v) for v in value], [f"{v:g}" if isinstance(v, float) else str(v) for v in value]):
            forms += [",".join(items), ", ".join(items), " ".join(items)]
        return forms
    return [str(value)]


def _actions(tool: str) -> list[argparse.Action]:
    return [a for a in _parser(tool)._actions if not isinstance(a, argparse._HelpAction)]


def test_every_launcher_is_covered() -> None:
    """Each scripts/bin/fivebar-* launcher and each console script is one of CLIS (a new tool is checked too)."""
    launched = {}
    for path in sorted((REPO / "scripts" / "bin").glob("fivebar-*")):
        m = re.search(r"from (fivebar_ros\.cli\.\w+) import main", path.read_text(encoding="utf-8"))
        assert m, f"{path} does not launch a fivebar_ros.cli module"
        launched[path.name] = m.group(1)
    cfg = (REPO / "setup.cfg").read_text(encoding="utf-8")
    launched.update(dict(re.findall(r"^\s+(fivebar-[\w-]+) = (fivebar_ros\.cli\.\w+):main", cfg, re.M)))
    assert launched and all(CLIS.get(tool) == module for tool, module in launched.items()), launched


@pytest.mark.parametrize("tool", sorted(CLIS))
def test_every_flag_has_help(tool: str) -> None:
    missing = [a.dest for a in _actions(tool) if not (a.help and a.help.strip() and a.help != argparse.SUPPRESS)]
    assert not missing, f"{tool}: no help for {missing}"


@pytest.mark.parametrize("tool", sorted(CLIS))
def test_every_default_is_shown(tool: str) -> None:
    parser = _parser(tool)
    formatter = parser._get_formatter()
    bad = []
    for action in _actions(tool):
        d = action.default
        if d is None or d is False or d == argparse.SUPPRESS:
            continue
        if isinstance(d, float) and not math.isfinite(d):
            continue
        text = formatter._expand_help(action)  # the help as --help prints it (%(default)s filled in)
        if "default" not in text or not any(form in text for form in _default_forms(d)):
            bad.append(f"{action.option_strings or action.dest} (default {d!r}): {text!r}")
    assert not bad, f"{tool}: defaults not shown:\n" + "\n".join(bad)


@pytest.mark.parametrize("tool", sorted(CLIS))
def test_help_is_short_plain_text(tool: str, capsys: pytest.CaptureFixture[str]) -> None:
    module = importlib.import_module(CLIS[tool])
    with pytest.raises(SystemExit) as exit_info:
        module.main(["--help"])
    assert exit_info.value.code == 0
    out = capsys.readouterr().out
    assert out == _parser(tool).format_help()  # main() uses build_parser()
    assert out.startswith(f"usage: {tool} ")
    found = sorted({m.group(0) for m in MARKUP.finditer(out)})
    assert not found, f"{tool} --help has markup {found}"
    assert "%%" not in out  # (a description is printed verbatim: %% is not un-escaped there)
    description = _parser(tool).description or ""
    assert description.strip(), f"{tool}: no description"
    assert len(description) <= MAX_DESCRIPTION and "\n\n" not in description.strip(), \
        f"{tool}: description of {len(description)} characters (at most {MAX_DESCRIPTION}, one paragraph)"
