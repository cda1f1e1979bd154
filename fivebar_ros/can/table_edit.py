"""Edits of a device table's text (config/devices.yaml's format) that keep its comments: a key's
value in a device's block replaced, or the key added when the block leaves it at its default. The
calibration (fivebar-calibrate) and the identification (fivebar-identify --devices-out) write their
results into a table this way."""

from __future__ import annotations

import re
from dataclasses import dataclass

from fivebar_ros.errors import InputError


@dataclass
class Change:
    """One value of the device table to change: device, key, old and new value, and why."""

    device: str
    key: str
    old: float
    new: float
    note: str = ""



def apply_changes(text: str, changes: list[Change]) -> str:
    """The device table's text with ``changes`` applied in each device's block (comments kept)."""
    lines = text.splitlines(keepends=True)
    for ch in changes:
        start = next((i for i, ln in enumerate(lines) if re.match(rf"^\s+{re.escape(ch.device)}:\s*(#.*)?$", ln)), None)
        if start is None:
            raise InputError(f"device {ch.device!r} not found in the table's text")
        indent = len(lines[start]) - len(lines[start].lstrip())
        done = False
        for i in range(start + 1, len(lines)):
            ln = lines[i]
            if ln.strip() and not ln.lstrip().startswith("#") and len(ln) - len(ln.lstrip()) <= indent:
                break
            m = re.match(rf"^(\s+{ch.key}:\s*)([^#\s]+)(.*)$", ln.rstrip("\n"))
            if m:
                value = f"{int(ch.new)}" if ch.key == "direction" else f"{ch.new:.6g}"
                lines[i] = f"{m.group(1)}{value}{m.group(3)}\n"
                done = True
                break
        if not done:  # the key was absent (its default): add it after the device's first line
            key_indent = " " * (indent + 4)
            value = f"{int(ch.new)}" if ch.key == "direction" else f"{ch.new:.6g}"
            lines.insert(start + 1, f"{key_indent}{ch.key}: {value}\n")
    return "".join(lines)
