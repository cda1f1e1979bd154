"""The bag tools (fivebar_ros.trial.bag): write rosbag2 (MCAP) bags with the package's custom types
and read them back into numpy columns. ROS-free (rosbags only); each bag a few hundred messages.

Every message here is built from seeded random values, so a field that is dropped, reordered,
truncated or mixed up with its neighbour changes what is read back. Floats are compared exactly
(CDR carries IEEE doubles unchanged); header stamps, read back as float seconds, to 1e-9 s.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.typesys.store import Typestore

from fivebar_ros.errors import ConfigError, InputError
from fivebar_ros.topics import CONTROLLER_STATUS, CUSTOM_TYPES, EFFORT_COMMAND, GROUND_TRUTH, ROLLING_STATE
from fivebar_ros.trial.bag import (
    BAG_VERSION,
    TRIAL_KEY,
    BagWriter,
    make_typestore,
    msg_dir,
    read_bag,
    write_bag,
)

ROLLING = "fivebar_ros/msg/RollingState"
STATUS = "fivebar_ros/msg/ControllerStatus"
JOINT_STATE = "sensor_msgs/msg/JointState"
SEED = 20261216
N = 60  # messages per topic
T0_NS = 1_765_000_000_123_456_789  # a wall-clock epoch: stamps near 1.8e9 s test the float conversion
PERIOD_NS = 2_000_000
STAMP_TOL = 1e-9  # s: ~0.25 ulp of a float64 near 1.8e9 s is 1.2e-7; stamps are checked as ints too
JOINTS = ["left_motor_joint", "right_motor_joint"]


@pytest.fixture(scope="module")
def store() -> Typestore:
    return make_typestore()


def _stamp(store: Typestore, t_ns: int) -> Any:
    Time = store.types["builtin_interfaces/msg/Time"]
    return Time(sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000)


def _header(store: Typestore, t_ns: int, frame: str) -> Any:
    return store.types["std_msgs/msg/Header"](stamp=_stamp(store, t_ns), frame_id=frame)


def _rolling_states(store: Typestore, rng: np.random.Generator) -> list[tuple[int, Any]]:
    """(bag time, RollingState) with every field random, as the estimator fills them."""
    RollingState = store.types[ROLLING]
    out = []
    for k in range(N):
        t = T0_NS + k * PERIOD_NS
        v = rng.normal(size=10)
        out.append((t + 150_000, RollingState(  # received 0.15 ms after its stamp
            header=_header(store, t, "floor"), valid=bool(k % 7), reason="" if k % 7 else f"stale {k}",
            contact_case="AB"[k // 40], floor_link="base_link", pivot_joint="left_base_joint",
            phi=v[0], phi_dot=v[1], phi_g=v[2], phi_g_dot=v[3], cog_x=v[4], cog_y=v[5], cog_x_dot=v[6],
            cog_y_dot=v[7], theta=rng.normal(size=4), theta_dot=rng.normal(size=4), closure_residual=abs(v[8]))))
    return out


def _statuses(store: Typestore, rng: np.random.Generator) -> list[tuple[int, Any]]:
    ControllerStatus = store.types[STATUS]
    names = ("idle", "cog", "shape", "hold", "fault")
    out = []
    for k in range(N):
        t = T0_NS + k * PERIOD_NS
        mode = int(rng.integers(0, 5))
        v = rng.normal(size=9)
        cmd = rng.normal(scale=3.0, size=2)
        out.append((t + 300_000, ControllerStatus(
            header=_header(store, t, ""), mode=mode, mode_name=names[mode], strategy="switching",
            contact_case="A", kappa=v[0], phi_g=v[1], phi_g_ddot_desired=v[2], phi_g_ddot_achieved=v[3],
            phi_grav=v[4], condition_number=abs(v[5]) * 100, cond_limit=200.0, joint_names=list(JOINTS),
            torque_commanded=cmd, torque_saturated=np.clip(cmd, -6.0, 6.0), saturated=bool(np.any(np.abs(cmd) > 6)),
            compute_time=abs(v[6]) * 1e-4, input_age=abs(v[7]) * 1e-3, fault_code=mode if mode == 4 else 0,
            fault_text=f"fault at step {k}" if mode == 4 else "")))
    return out


def _commands(store: Typestore, rng: np.random.Generator) -> list[tuple[int, Any]]:
    JointState = store.types[JOINT_STATE]
    return [(T0_NS + k * PERIOD_NS + 400_000,
             JointState(header=_header(store, T0_NS + k * PERIOD_NS, ""), name=list(JOINTS),
                        position=np.zeros(0), velocity=np.zeros(0), effort=rng.normal(size=2)))
            for k in range(N)]


@pytest.fixture(scope="module")
def written(tmp_path_factory: pytest.TempPathFactory, store: Typestore) -> tuple[Path, dict[str, list[tuple[int, Any]]]]:
    """A bag of three topics, written in shuffled time order with BagWriter.write_message."""
    rng = np.random.default_rng(SEED)
    msgs = {ROLLING_STATE: _rolling_states(store, rng), CONTROLLER_STATUS: _statuses(store, rng),
            EFFORT_COMMAND: _commands(store, rng)}
    types = {ROLLING_STATE: ROLLING, CONTROLLER_STATUS: STATUS, EFFORT_COMMAND: JOINT_STATE}
    rows = [(topic, t, m) for topic, lst in msgs.items() for t, m in lst]
    order = rng.permutation(len(rows))  # out of order: read_bag sorts each topic by bag time
    path = tmp_path_factory.mktemp("bag") / "bag"
    with BagWriter(path, store, custom_data={TRIAL_KEY: json.dumps({"kappa": 0.8, "q0": [1.0, 2.0]})}) as bag:
        for topic, msgtype in types.items():
            bag.add_topic(topic, msgtype)
        for i in order:
            topic, t, m = rows[i]
            bag.write_message(topic, t, m)
    return path, msgs


def _leaf_values(msg: Any, prefix: str = "") -> dict[str, Any]:
    """Every field of a rosbags message by dotted name, independently of bag.py's own flattening."""
    out: dict[str, Any] = {}
    for name in msg.__dataclass_fields__:
        if name.isupper() or name == "__msgtype__":
            continue
        v = getattr(msg, name)
        if hasattr(v, "__dataclass_fields__"):
            out.update(_leaf_values(v, f"{prefix}{name}."))
        else:
            out[f"{prefix}{name}"] = v
    return out


def test_custom_types_are_registered_from_msg(store: Typestore) -> None:
    for t in CUSTOM_TYPES:
        assert t in store.fielddefs, t
        text = (msg_dir() / f"{t.rsplit('/', 1)[1]}.msg").read_text(encoding="utf-8")
        declared = [ln.split("#")[0].split()[1] for ln in text.splitlines()
                    if ln.split("#")[0].strip() and "=" not in ln.split("#")[0]]
        assert [f for f, _ in store.fielddefs[t][1]] == declared, t  # every field of the .msg, in order
    consts = {name: value for name, _, value in store.fielddefs[STATUS][0]}
    assert consts["MODE_SHAPE"] == 2 and consts["FAULT_SINGULAR"] == 4


def test_metadata_is_mcap_version_9_with_definitions(written: tuple[Path, dict]) -> None:
    import yaml

    path, msgs = written
    info = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == BAG_VERSION == 9 and info["storage_identifier"] == "mcap"
    counts = {t["topic_metadata"]["name"]: t["message_count"] for t in info["topics_with_message_count"]}
    assert counts == {t: N for t in msgs}
    assert info["message_count"] == 3 * N
    # the definitions are in the MCAP file itself: a reader with an EMPTY typestore decodes the custom types
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([path], default_typestore=get_typestore(Stores.EMPTY)) as reader:
        conn = next(c for c in reader.connections if c.topic == ROLLING_STATE)
        _, _, raw = next(iter(reader.messages(connections=[conn])))
        assert reader.deserialize(raw, ROLLING).contact_case == "A"


def test_every_field_and_time_round_trips(written: tuple[Path, dict]) -> None:
    path, msgs = written
    bag = read_bag(path)
    assert sorted(bag.topics) == sorted(msgs)
    for topic, sent in msgs.items():
        d = bag[topic]
        assert len(d) == N and d.msgtype == {ROLLING_STATE: ROLLING, CONTROLLER_STATUS: STATUS}.get(topic, JOINT_STATE)
        assert d.t.dtype == np.int64 and d.t.tolist() == [t for t, _ in sent]  # bag times, exact and sorted
        ints = [(m.header.stamp.sec, m.header.stamp.nanosec) for m in d.messages]
        assert ints == [(m.header.stamp.sec, m.header.stamp.nanosec) for _, m in sent]
        want_stamp = np.array([m.header.stamp.sec + m.header.stamp.nanosec * 1e-9 for _, m in sent])
        assert np.max(np.abs(d.stamp - want_stamp)) <= STAMP_TOL
        for name, first in _leaf_values(sent[0][1]).items():
            if name.startswith("header.stamp"):
                continue
            col = d[name]
            want = [_leaf_values(m)[name] for _, m in sent]
            if isinstance(first, np.ndarray):
                assert col.shape == (N, len(first)), (topic, name, col.shape)
                assert np.array_equal(col, np.stack(want)), (topic, name)
            elif isinstance(first, list):  # string[]: a tuple per message
                assert [list(v) for v in col] == want, (topic, name)
            else:
                assert col.tolist() == want, (topic, name)
    rs = bag[ROLLING_STATE]
    assert rs["valid"].dtype == bool and rs["phi"].dtype == np.float64 and rs["theta"].dtype == np.float64
    assert bag[CONTROLLER_STATUS]["mode"].dtype == np.int64
    assert set(rs["contact_case"]) == {"A", "B"} and rs["header.frame_id"][0] == "floor"


def test_custom_data_and_trial_settings(written: tuple[Path, dict]) -> None:
    bag = read_bag(written[0])
    assert bag.trial == {"kappa": 0.8, "q0": [1.0, 2.0]}
    assert json.loads(bag.custom_data[TRIAL_KEY]) == bag.trial


def test_topics_filter_and_keep_messages(written: tuple[Path, dict]) -> None:
    path, msgs = written
    only = read_bag(path, topics=[CONTROLLER_STATUS, "/not_in_the_bag"])
    assert list(only.topics) == [CONTROLLER_STATUS] and len(only[CONTROLLER_STATUS]) == N
    assert ROLLING_STATE not in only and GROUND_TRUTH not in only
    full = read_bag(path)
    assert np.array_equal(only[CONTROLLER_STATUS]["torque_commanded"], full[CONTROLLER_STATUS]["torque_commanded"])
    lean = read_bag(path, topics=[ROLLING_STATE], keep_messages=False)
    assert lean[ROLLING_STATE].messages == [] and np.array_equal(lean[ROLLING_STATE]["phi_g"], full[ROLLING_STATE]["phi_g"])
    assert read_bag(path, topics=[]).topics == {}


def test_missing_topic_and_field_name_the_bad_value(written: tuple[Path, dict]) -> None:
    bag = read_bag(written[0])
    with pytest.raises(KeyError, match="/nope"):
        bag["/nope"]
    with pytest.raises(KeyError, match="phi_gg"):
        bag[ROLLING_STATE]["phi_gg"]


def test_write_bag_of_cdr_records_sorts_by_time(tmp_path: Path, store: Typestore) -> None:
    """write_bag takes serialized CDR (what a raw=True subscription gives) in any order."""
    rng = np.random.default_rng(SEED + 1)
    sent = _rolling_states(store, rng)
    records = [(GROUND_TRUTH, t, store.serialize_cdr(m, ROLLING)) for t, m in reversed(sent)]
    path = write_bag(tmp_path / "bag", {GROUND_TRUTH: ROLLING}, records)
    d = read_bag(path)[GROUND_TRUTH]
    assert d.t.tolist() == [t for t, _ in sent]
    assert np.array_equal(d["phi_g"], [m.phi_g for _, m in sent])
    assert np.array_equal(d["theta"], np.stack([m.theta for _, m in sent]))


def test_empty_topic_reads_as_empty(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "bag", {ROLLING_STATE: ROLLING}, [])
    bag = read_bag(path)
    assert len(bag.topics[ROLLING_STATE]) == 0 and ROLLING_STATE not in bag  # no messages: "not in"
    assert bag.trial == {}


def test_sqlite3_bag_of_another_recorder_reads(tmp_path: Path, store: Typestore) -> None:
    """read_bag reads sqlite3 storage too (an older ``ros2 bag record`` default)."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    rng = np.random.default_rng(SEED + 2)
    sent = _statuses(store, rng)
    with Writer(tmp_path / "bag", version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
        conn = w.add_connection(CONTROLLER_STATUS, STATUS, typestore=store)
        for t, m in sent:
            w.write(conn, t, store.serialize_cdr(m, STATUS))
    d = read_bag(tmp_path / "bag")[CONTROLLER_STATUS]
    assert d["mode_name"].tolist() == [m.mode_name for _, m in sent]
    assert np.array_equal(d["torque_saturated"], np.stack([m.torque_saturated for _, m in sent]))


# -- bad input: the package's errors, naming the bad value, and nothing half-written -----------------
def test_unknown_type_and_conflicting_topic(tmp_path: Path, store: Typestore) -> None:
    with BagWriter(tmp_path / "bag", store) as bag:
        with pytest.raises(InputError, match="fivebar_ros/msg/NoSuchState"):
            bag.add_topic("/x", "fivebar_ros/msg/NoSuchState")
        bag.add_topic(ROLLING_STATE, ROLLING)
        bag.add_topic(ROLLING_STATE, ROLLING)  # the same again: fine
        with pytest.raises(InputError, match="ControllerStatus"):
            bag.add_topic(ROLLING_STATE, STATUS)
        with pytest.raises(InputError, match="/not_added"):
            bag.write("/not_added", 0, b"")


def test_record_of_an_undeclared_topic_writes_nothing(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="/y"):
        write_bag(tmp_path / "bag", {"/x": "std_msgs/msg/Float64"}, [("/y", 5, b"\x00\x01\x00\x00")])
    assert not (tmp_path / "bag").exists()


def test_existing_path_is_not_overwritten(tmp_path: Path) -> None:
    path = write_bag(tmp_path / "bag", {"/x": "std_msgs/msg/Float64"}, [])
    before = sorted(p.name for p in path.iterdir())
    with pytest.raises(InputError, match=str(path)):
        write_bag(path, {"/x": "std_msgs/msg/Float64"}, [])
    assert sorted(p.name for p in path.iterdir()) == before


def test_undecodable_message_names_topic_and_time(tmp_path: Path, store: Typestore) -> None:
    good = store.serialize_cdr(store.types["std_msgs/msg/Float64"](data=1.5), "std_msgs/msg/Float64")
    path = write_bag(tmp_path / "bag", {"/x": "std_msgs/msg/Float64"},
                     [("/x", 5, good), ("/x", 77, b"\x07\x07")])  # a truncated, wrongly encapsulated one
    with pytest.raises(InputError, match=r"'/x'.*77 ns"):
        read_bag(path)
    assert read_bag(path, topics=[]).topics == {}  # the rest of the bag is still readable


def test_not_a_bag(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="does not exist"):
        read_bag(tmp_path / "missing")
    (tmp_path / "empty").mkdir()
    with pytest.raises(InputError, match=str(tmp_path / "empty")):
        read_bag(tmp_path / "empty")


def test_missing_or_malformed_custom_type(tmp_path: Path) -> None:
    src = msg_dir()
    d = tmp_path / "msg"
    d.mkdir()
    shutil.copy(src / "RollingState.msg", d)  # ControllerStatus.msg missing
    with pytest.raises(ConfigError, match="ControllerStatus.msg"):
        make_typestore(d)
    shutil.copy(src / "ControllerStatus.msg", d)
    make_typestore(d)  # complete again: fine
    (d / "RollingState.msg").write_text("float64[ phi\n", encoding="utf-8")
    with pytest.raises(ConfigError, match="RollingState.msg.*malformed"):
        make_typestore(d)


def test_msg_dir_override_that_lacks_the_types_is_skipped(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    """$FIVEBAR_MSG_DIR without the .msg files falls through to the package's own msg/."""
    monkeypatch.setenv("FIVEBAR_MSG_DIR", str(tmp_path))
    assert msg_dir() != tmp_path and (msg_dir() / "RollingState.msg").is_file()
    shutil.copy(msg_dir() / "RollingState.msg", tmp_path)
    shutil.copy(msg_dir() / "ControllerStatus.msg", tmp_path)
    assert msg_dir() == tmp_path
