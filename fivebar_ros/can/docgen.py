"""Generate docs/can_protocol.md from config/fivebar.dbc, mit.py and config/mit_models.yaml.

Usage::

    python -m fivebar_ros.can.docgen > docs/can_protocol.md

The output is deterministic, so a test can check that the committed file is up to date.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from cantools.database.can import Message, Signal

from fivebar_ros.can import mit
from fivebar_ros.can.bus_budget import frame_bits
from fivebar_ros.can.dbc_codec import DbcCodec, kind_of_message
from fivebar_ros.can.devices import IntegritySettings
from fivebar_ros.can.mit import MitModel, load_mit_models


def _num(value: float | None) -> str:
    if value is None:
        return ""
    return f"{value:g}"


def _signal_row(sig: Signal) -> str:
    choices = ", ".join(f"{k} {v}" for k, v in sig.choices.items()) if sig.choices else ""
    comment = (sig.comment or "").replace("|", "/")
    typ = ("int" if sig.is_signed else "uint") + str(sig.length)
    return (
        f"| {sig.name} | {sig.start} | {sig.length} | {typ} | {_num(sig.scale)} | {_num(sig.offset)} | "
        f"{_num(sig.minimum)} .. {_num(sig.maximum)} | {sig.unit or ''} | {choices} | {comment} |"
    )


def _byte_map(message: Message) -> str:
    """One row per byte: which signals own its bits (Intel byte order, bit 0 = LSB of byte 0)."""
    owners: list[str] = ["-"] * (8 * message.length)
    for sig in message.signals:
        for bit in range(sig.start, sig.start + sig.length):
            owners[bit] = sig.name
    lines = ["| byte | bits 7..0 |", "|---|---|"]
    for byte in range(message.length):
        bits = owners[8 * byte : 8 * byte + 8][::-1]
        groups: list[str] = []
        for name in bits:
            if groups and groups[-1].split(" x")[0] == name:
                head, _, count = groups[-1].partition(" x")
                groups[-1] = f"{head} x{int(count or 1) + 1}"
            else:
                groups.append(name)
        lines.append(f"| {byte} | {' / '.join(groups)} |")
    return "\n".join(lines)


def _generic_comment(comment: str | None) -> str:
    """A message comment without its device prefix ("Host to LeftMotor: ..." -> "...")."""
    text = (comment or "").strip()
    head, sep, rest = text.partition(": ")
    if sep and (head.startswith("Host to ") or head.endswith(" to host")):
        direction = "host -> device" if head.startswith("Host to ") else "device -> host"
        return f"{direction}: {rest}"
    return text


def _dbc_section(codec: DbcCodec) -> list[str]:
    messages = sorted(codec.database.messages, key=lambda m: m.frame_id)
    out = [
        "## Default protocol: config/fivebar.dbc",
        "",
        "Classic CAN 2.0A (11-bit ids), Intel (little-endian) byte order, signed values two's complement.",
        "Frame id = function base + node id. All values are device-side; config/devices.yaml maps them to",
        "joints (direction, offset, gear ratio) and the gyro's rate to rad/s (direction, bias, scale:",
        "`(direction * RateZ - bias) / scale`).",
        "",
        "| id | message | kind | DLC | sender | receivers | cycle | worst-case bits |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for m in messages:
        receivers = sorted({r for s in m.signals for r in s.receivers})
        cycle = f"{m.cycle_time} ms" if m.cycle_time else "event"
        out.append(
            f"| 0x{m.frame_id:03X} | {m.name} | {kind_of_message(m)} | {m.length} | {', '.join(m.senders)} | "
            f"{', '.join(receivers)} | {cycle} | {frame_bits(m.length)} |"
        )
    out.append("")
    # One detailed layout per distinct (kind, signal layout); list the messages that share it.
    seen: dict[tuple[str, tuple[tuple[str, int, int], ...]], list[Message]] = {}
    for m in messages:
        key = (kind_of_message(m), tuple((s.name, s.start, s.length) for s in m.signals))
        seen.setdefault(key, []).append(m)
    for (kind, _layout), group in seen.items():
        first = group[0]
        names = ", ".join(f"{m.name} (0x{m.frame_id:03X})" for m in group)
        out += [
            f"### {kind}: {names}",
            "",
            _generic_comment(first.comment),
            "",
            "| signal | start bit | bits | type | scale | offset | range | unit | values | comment |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        out += [_signal_row(s) for s in first.signals]
        out += ["", _byte_map(first), ""]
    return out


def _mit_section(models: dict[str, MitModel]) -> list[str]:
    out = [
        "## MIT mini-cheetah protocol (protocol: mit)",
        "",
        "Big-endian bit fields, each value `x` scaled over the model range `[min, max]` into an unsigned",
        "integer `u = (int)((x - min) * (2^bits - 1) / (max - min))` (float32, truncated), decoded as",
        "`x = u * (max - min) / (2^bits - 1) + min` (the firmware's float_to_uint / uint_to_float).",
        "",
        f"Command, host -> actuator (id = actuator CAN id), DLC {mit.COMMAND_DLC}:",
        "",
        "| byte | content |",
        "|---|---|",
        "| 0 | p[15:8] |",
        "| 1 | p[7:0] |",
        "| 2 | v[11:4] |",
        "| 3 | v[3:0] kp[11:8] |",
        "| 4 | kp[7:0] |",
        "| 5 | kd[11:4] |",
        "| 6 | kd[3:0] t[11:8] |",
        "| 7 | t[7:0] |",
        "",
        f"Reply, actuator -> host (id = firmware CAN_MASTER, 0 by default), DLC {mit.REPLY_DLC} "
        f"(or {mit.REPLY_DLC_EXTENDED}):",
        "",
        "| byte | content |",
        "|---|---|",
        "| 0 | actuator id |",
        "| 1 | p[15:8] |",
        "| 2 | p[7:0] |",
        "| 3 | v[11:4] |",
        "| 4 | v[3:0] t[11:8] |",
        "| 5 | t[7:0] |",
        "| 6 | temperature, degC (8-byte replies only) |",
        "| 7 | error code, 0 none (8-byte replies only) |",
        "",
        "Special frames to the actuator id: "
        f"`{mit.ENTER_MOTOR_MODE.hex(' ').upper()}` enter motor mode, "
        f"`{mit.EXIT_MOTOR_MODE.hex(' ').upper()}` exit motor mode, "
        f"`{mit.SET_ZERO_POSITION.hex(' ').upper()}` set zero. Torque-only control sends kp = kd = 0.",
        "",
        "Model ranges (config/mit_models.yaml; sources are cited there):",
        "",
        "| model | p rad | v rad/s | t N.m | kp N.m/rad | kd N.m.s/rad | torque LSB N.m |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in sorted(models):
        m = models[name]
        lsb = mit.quantum(m.t_min, m.t_max, mit.T_BITS)
        out.append(
            f"| {name} | {m.p_min:g} .. {m.p_max:g} | {m.v_min:g} .. {m.v_max:g} | {m.t_min:g} .. {m.t_max:g} | "
            f"{m.kp_min:g} .. {m.kp_max:g} | {m.kd_min:g} .. {m.kd_max:g} | {lsb:.5f} |"
        )
    out.append("")
    return out


def _integrity_section() -> list[str]:
    """The receive check (fivebar_ros/can/integrity.py): what each check catches and what it cannot."""
    s = IntegritySettings()
    passes = (s.max_lost_frames + 1) / 16
    return [
        "## Receive check: is a well-formed frame the device's own?",
        "",
        "The codecs above reject malformed frames. A frame that is well formed but not the device's own (a",
        "second device misconfigured to the same id, a gateway replaying old frames, a payload corrupted",
        "into another valid one) is the job of the receive check (fivebar_ros/can/integrity.py), one state",
        "machine per device and receive id, after the AUTOSAR end-to-end profiles: a verdict per frame, and",
        "only the values of frames that pass are used. A rejected frame is dropped and counted; it reaches",
        "no joint_states or imu message and does not count as heard, so a device whose frames keep failing",
        "goes silent for the driver: `device_timeout`, then a fault and zero torque, as a silent device.",
        "",
        "| check | verdict, counter | catches | cannot catch |",
        "|---|---|---|---|",
        "| counter (DBC feedback, rate, heartbeat) | the same value: `repeated_frames`; a jump over more than "
        f"`max_lost_frames` ({s.max_lost_frames}) lost frames: `sequence_errors` | a frozen sender, replays "
        f"and foreign frames whose counter is not the successor ({1 - passes:.0%} of random counters) | a "
        f"foreign or replayed frame whose counter happens to be a successor ({passes:.0%} of random 4-bit "
        "counters); MIT replies, which carry no counter |",
        "| position step (every protocol) | beyond `plausible.velocity` x elapsed time + `position_margin` "
        f"({s.position_margin:g} rad): `implausible_frames` | foreign and corrupted positions (a random DBC "
        "position lands within 0.22 rad of the joint's in 5e-4 of the cases) | a value within physics of the "
        "device's own: a replay of a robot at rest, a flip of the low bits |",
        "| velocity, effort range (every protocol) | beyond `plausible.velocity` + `velocity_margin` "
        f"({s.velocity_margin:g} rad/s), `plausible.effort` + `effort_margin` ({s.effort_margin:g} N.m) | "
        "out-of-range velocities, measured torques | values within the limits |",
        "| gyro rate (DBC) | a speed (absolute rate) beyond `plausible.velocity` (the full scale), or growing faster than "
        "`plausible.acceleration` x elapsed time + `velocity_margin`: `implausible_frames` | foreign rates "
        "far from the present one | a rate within that growth, or any smaller speed: a landing's impact "
        "stops a rotation within one sample, so a fall of the speed is never implausible |",
        f"| confirmation | after a rejection, `confirm_frames` ({s.confirm_frames}) frames in a row must pass "
        "before the values are used again | a foreign frame that passed by chance right after a rejected "
        "one | - |",
        f"| fault window | `fault_frames` ({s.fault_frames}) rejections of one device within `fault_window` "
        f"({s.fault_window * 1e3:g} ms): a latched fault `<device>: integrity: ... id 0x...: <verdict> "
        "(<reason>)` on /diagnostics and in the log; no value of the device is used until `~/clear_faults` "
        "| a persistent second talker, replaying gateway, frozen counter or corrupt device, within 10 ms "
        "at the device's rate | one lucky foreign frame before the window fills |",
        "",
        "The elapsed time is the one between receive times on the driver's clock (the time the samples are "
        "stamped with). They bunch when the receiving thread stalls, so `position_margin` covers 10 rad/s "
        "over 10 ms of bunched frames (the emulator, starved, also catches up with up to five periods at once).",
        "",
        "Frames that agree with each other (successive counters, plausible steps) for `confirm_frames` "
        "frames but not with the last accepted one become the new reference: a device that restarted "
        "(a new counter, a new position) is followed after them, and a reference taken from a foreign "
        "frame is left behind. A replay of a whole contiguous recorded stream agrees with itself and is "
        "followed too once it is the only stream on the id (before that, interleaved with the device's "
        "own frames, it trips the fault).",
        "",
        "What no receive check can tell apart: a well-formed MIT reply within physics (the protocol has no "
        "counter: a replay of a motor at rest is its present reply), a foreign DBC frame with a successor "
        "counter and values within physics, a flip of low value bits within the margins (the DBC has no "
        "CRC; the CAN frame's own CRC catches flips on the wire). The estimator checks the position step "
        "again (60 rad/s, fivebar_ros/estimation/estimator.py) for any source of joint_states.",
        "",
        "Counters: `repeated_frames`, `sequence_errors`, `implausible_frames` in the `driver: CAN bus` "
        "status and per device; `counter_gaps` counts the frames lost within the allowance. Settings: "
        "`driver.integrity` and each device's `plausible` in config/devices.yaml. Measured: the fuzz "
        "harness (test/test_can_fuzz.py) and `python -m fivebar_ros.bench.driver_bench --integrity`.",
        "",
    ]


def render(codec: DbcCodec | None = None, models: dict[str, MitModel] | None = None) -> str:
    """The whole Markdown document."""
    codec = codec or DbcCodec.load()
    models = models if models is not None else load_mit_models()
    lines = [
        "# fivebar CAN protocol",
        "",
        "<!-- GENERATED by `python -m fivebar_ros.can.docgen > docs/can_protocol.md`"
        " from config/fivebar.dbc, config/mit_models.yaml and fivebar_ros/can/integrity.py; do not edit by hand. -->",
        "",
        "Worst-case bits: stuffed 11-bit classic CAN frame, `8n + 44 + floor((34 + 8n - 1) / 4)` for n data",
        "bytes (fivebar_ros/can/bus_budget.py).",
        "",
    ]
    lines += _dbc_section(codec)
    lines += _mit_section(models)
    lines += _integrity_section()
    return "\n".join(lines).rstrip() + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    """Print the document to stdout (or ``--output FILE``)."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0] if __doc__ else None)
    parser.add_argument("--dbc", type=Path, default=None, help="DBC file (default config/fivebar.dbc)")
    parser.add_argument("--mit-models", type=Path, default=None, help="MIT model table (default config/mit_models.yaml)")
    parser.add_argument("--output", type=Path, default=None, help="write here instead of stdout")
    args = parser.parse_args(argv)
    text = render(DbcCodec.load(args.dbc), load_mit_models(args.mit_models))
    if args.output is None:
        sys.stdout.write(text)
    else:
        args.output.write_text(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
