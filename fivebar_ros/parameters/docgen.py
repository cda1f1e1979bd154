"""Write config/params.yaml (every node's defaults) and docs/parameters.md from the parameter schemas.

Usage::

    python -m fivebar_ros.parameters.docgen            # rewrite both files in the source tree
    python -m fivebar_ros.parameters.docgen --check    # exit 1 naming the stale file(s), write nothing

The schemas (config/parameters/<node>.yaml) are the one source; both outputs are deterministic, so
test/test_parameters.py fails when a committed file differs from what the schemas give.
"""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from fivebar_ros.parameters.rules import CROSS_CHECKS
from fivebar_ros.parameters.schema import NodeSchema, ParamSpec, load_all

#: the source tree (config/, docs/) when run from a checkout or a symlink install
REPO = Path(__file__).resolve().parents[2]
PARAMS_FILE = Path("config") / "params.yaml"
DOC_FILE = Path("docs") / "parameters.md"
COMMAND = "python -m fivebar_ros.parameters.docgen"
WIDTH = 100


def yaml_value(value: Any) -> str:
    """A value as the params file writes it: doubles always with a decimal point (so that rcl's YAML
    parser and PyYAML both read a double, never an integer or a string), strings quoted."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        text = repr(value)
        mantissa, e, exponent = text.partition("e")
        if "." not in mantissa:
            text = f"{mantissa}.0{e}{exponent}"
        return text
    if isinstance(value, str):
        return json.dumps(value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(yaml_value(v) for v in value) + "]"
    raise TypeError(f"cannot write {value!r} to the params file")


def _default(spec: ParamSpec) -> Any:
    return list(spec.default) if spec.is_array else spec.default


def render_params_yaml(schemas: Mapping[str, NodeSchema]) -> str:
    """config/params.yaml: one ``<node>: ros__parameters:`` section per schema, every parameter at its
    default, its description as the comment above it."""
    lines = [
        "# Parameters of the fivebar_ros node suite, loaded with `--ros-args --params-file config/params.yaml`",
        "# (fivebar-trial, launch/bringup.launch.py, the integration tests). One section per node name.",
        f"# GENERATED from config/parameters/<node>.yaml by `{COMMAND}`: edit the schema",
        "# and regenerate (test/test_parameters.py fails when this file is stale). Every value is the node's",
        "# default; docs/parameters.md has the ranges and rules. Units: SI, angles in rad.",
    ]
    for node, schema in schemas.items():
        lines += ["", f"{node}:", "  ros__parameters:"]
        for name, spec in schema.params.items():
            lines += textwrap.wrap(spec.description, WIDTH, initial_indent="    # ", subsequent_indent="    # ",
                                   break_on_hyphens=False)
            lines.append(f"    {name}: {yaml_value(_default(spec))}")
    return "\n".join(lines) + "\n"


def _cell(text: str) -> str:
    return text.replace("|", "\\|")


def render_markdown(schemas: Mapping[str, NodeSchema]) -> str:
    """docs/parameters.md: per node a table of every parameter and the node's cross-field rules."""
    out = [
        "# Node parameters",
        "",
        f"Generated from `config/parameters/<node>.yaml` by `{COMMAND}`; do not edit by hand",
        "(test/test_parameters.py fails when this file or config/params.yaml is stale).",
        "",
        "The schemas are the one source of every parameter: each node declares its parameters from its",
        "schema (fivebar_ros/nodes/params.py: a ParameterDescriptor with the description, the range as",
        "a FloatingPointRange or IntegerRange, read_only for the ones read only at start, the checks",
        "in words as additional_constraints), and checks every set against it (fivebar_ros.parameters:",
        "type, finite, bounds, one of, sizes, the cross-field rules below) before its own settings",
        "validation; a rejected set returns successful=false with the reason and leaves the old value.",
        "Every double must be finite. A descriptor's range is closed: an open bound such as `(0, pi)` is",
        "declared as its closed hull and enforced exactly by the check. config/params.yaml holds these",
        "defaults. The format is generate_parameter_library's; `fivebar_ros::` validators are the",
        "package's own (fivebar_ros/parameters/rules.py). Units: SI, angles in rad.",
    ]
    for node, schema in schemas.items():
        out += ["", f"## {node}", "", f"Schema: `config/parameters/{node}.yaml`.", "",
                "| parameter | type | default | constraints | description |", "|---|---|---|---|---|"]
        for name, spec in schema.params.items():
            typ = spec.type + (", read-only" if spec.read_only else "")
            out.append(f"| `{name}` | {typ} | `{yaml_value(_default(spec))}` | {_cell(spec.constraints())} | "
                       f"{_cell(spec.description)} |")
        rules = CROSS_CHECKS.get(node, ())
        if rules:
            out += ["", "Cross-field rules:", ""]
            out += [f"- `{rule.name}`: {rule.doc}" for rule in rules]
    return "\n".join(out) + "\n"


def outputs(schemas: Mapping[str, NodeSchema] | None = None) -> dict[Path, str]:
    """Relative path -> the text it must hold."""
    schemas = schemas if schemas is not None else load_all()
    return {PARAMS_FILE: render_params_yaml(schemas), DOC_FILE: render_markdown(schemas)}


def main(argv: Sequence[str] | None = None) -> int:
    """Write (or with ``--check`` compare) config/params.yaml and docs/parameters.md under ``--root``."""
    p = argparse.ArgumentParser(prog=COMMAND, description="Write config/params.yaml and docs/parameters.md "
                                "from the parameter schemas config/parameters/<node>.yaml.")
    p.add_argument("--root", type=Path, default=REPO, help="source tree holding config/ and docs/ (default: %(default)s)")
    p.add_argument("--check", action="store_true", help="write nothing; exit 1 if a file differs from the schemas")
    args = p.parse_args(argv)
    stale = []
    for rel, text in outputs().items():
        path = args.root / rel
        current = path.read_text() if path.is_file() else None
        if current == text:
            continue
        stale.append(str(rel))
        if not args.check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
    if args.check and stale:
        print(f"stale: {', '.join(stale)}; run {COMMAND}", file=sys.stderr)
        return 1
    if not stale:
        print("up to date")
    return 0


if __name__ == "__main__":
    sys.exit(main())
