"""protocol.wire: msgpack round trips, strict decoding, only DecodeError on bad input."""

from __future__ import annotations

import struct
import time

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from protocol import wire
from protocol.messages import (
    MESSAGE_VERSION,
    CommandMode,
    JointState,
    Quality,
    SessionState,
    TorqueCommand,
)
from protocol.robot import N_JOINTS
from protocol.wire import DecodeError

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)

finite = st.floats(allow_nan=False, allow_infinity=False)
vectors = st.lists(finite, min_size=N_JOINTS, max_size=N_JOINTS).map(np.array)
int64s = st.integers(-(1 << 63), (1 << 63) - 1)

states = st.builds(
    JointState,
    seq=int64s,
    t_ns=int64s,
    q=vectors,
    dq=vectors,
    tau_msr=vectors,
    tau_ext=vectors,
    state=st.sampled_from(SessionState),
    quality=st.sampled_from(Quality),
    period_ns=int64s,
)
commands = st.builds(
    TorqueCommand,
    seq=int64s,
    state_seq=int64s,
    tau=vectors,
    mode=st.sampled_from(CommandMode),
)


def make_state(**kw: object) -> JointState:
    base: dict[str, object] = {
        "seq": 7,
        "t_ns": 1_000_000,
        "q": np.linspace(-1.0, 1.0, N_JOINTS),
        "dq": np.full(N_JOINTS, 0.5),
        "tau_msr": np.arange(N_JOINTS, dtype=float),
        "tau_ext": -np.arange(N_JOINTS, dtype=float),
    }
    base.update(kw)
    return JointState(**base)  # type: ignore[arg-type]


def make_command() -> TorqueCommand:
    return TorqueCommand(seq=3, state_seq=7, tau=np.arange(N_JOINTS, dtype=float))


def payload(data: bytes) -> dict:
    return msgpack.unpackb(data, raw=False)


def repack(obj: object) -> bytes:
    return msgpack.packb(obj)


def assert_states_equal(a: JointState, b: JointState) -> None:
    assert (a.seq, a.t_ns, a.state, a.quality, a.period_ns) == (
        b.seq, b.t_ns, b.state, b.quality, b.period_ns)
    for name in ("q", "dq", "tau_msr", "tau_ext"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))


# --- round trips -------------------------------------------------------------------------------


@SETTINGS
@given(states)
def test_state_round_trip(state: JointState) -> None:
    back = wire.decode_state(wire.encode_state(state))
    assert_states_equal(back, state)
    assert type(back.state) is SessionState and type(back.quality) is Quality


@SETTINGS
@given(commands)
def test_command_round_trip(command: TorqueCommand) -> None:
    back = wire.decode_command(wire.encode_command(command))
    assert (back.seq, back.state_seq, back.mode) == (command.seq, command.state_seq, command.mode)
    assert type(back.mode) is CommandMode
    np.testing.assert_array_equal(back.tau, command.tau)


def test_decoded_arrays_are_read_only_float64() -> None:
    back = wire.decode_state(wire.encode_state(make_state()))
    for name in ("q", "dq", "tau_msr", "tau_ext"):
        a = getattr(back, name)
        assert a.dtype == np.float64 and a.shape == (N_JOINTS,)
        with pytest.raises(ValueError):
            a[0] = 1.0
    tau = wire.decode_command(wire.encode_command(make_command())).tau
    with pytest.raises(ValueError):
        tau[0] = 1.0


def test_payload_carries_version_and_type_tag() -> None:
    s, c = payload(wire.encode_state(make_state())), payload(wire.encode_command(make_command()))
    assert (s["v"], s["type"]) == (MESSAGE_VERSION, wire.STATE_TAG)
    assert (c["v"], c["type"]) == (MESSAGE_VERSION, wire.COMMAND_TAG)


def test_arrays_travel_as_little_endian_float64_bytes() -> None:
    state = make_state()
    p = payload(wire.encode_state(state))
    assert p["q"] == struct.pack("<7d", *state.q)
    assert p["state"] == int(state.state) and p["quality"] == int(state.quality)


def test_status_round_trip_with_truth_fields() -> None:
    rng = np.random.default_rng(0)
    status = {
        "t_ns": 123_456_789_000,
        "theta": rng.normal(size=70),
        "tau_ext": rng.normal(size=N_JOINTS),
        "matrix": rng.normal(size=(3, 4)),
        "ints": np.arange(3),
        "ok": True,
        "note": "running",
        "missing": None,
        "rate": 999.5,
    }
    back = wire.decode_status(wire.encode_status(status))
    assert back.keys() == status.keys()
    for key in ("theta", "tau_ext", "matrix", "ints"):
        a = back[key]
        assert isinstance(a, np.ndarray) and a.dtype == np.float64 and not a.flags.writeable
        np.testing.assert_array_equal(a, status[key])
    for key in ("t_ns", "ok", "note", "missing", "rate"):
        assert back[key] == status[key] and type(back[key]) is type(status[key])


@SETTINGS
@given(
    st.dictionaries(
        st.text(min_size=1, max_size=8),
        st.one_of(
            st.none(),
            st.booleans(),
            int64s,
            finite,
            st.text(max_size=8),
            st.lists(finite, max_size=80).map(np.array),
        ),
        max_size=6,
    )
)
def test_status_round_trip_any_plain_values(status: dict) -> None:
    back = wire.decode_status(wire.encode_status(status))
    assert back.keys() == status.keys()
    for key, value in status.items():
        if isinstance(value, np.ndarray):
            np.testing.assert_array_equal(back[key], value)
        else:
            assert back[key] == value


# --- strict decoding: every named error --------------------------------------------------------


def test_wrong_version_is_rejected() -> None:
    p = payload(wire.encode_state(make_state()))
    p["v"] = MESSAGE_VERSION + 1
    with pytest.raises(DecodeError, match=r"^JointState: version 2, expected 1$"):
        wire.decode_state(repack(p))


def test_missing_version_is_rejected() -> None:
    p = payload(wire.encode_command(make_command()))
    del p["v"]
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.v: missing$"):
        wire.decode_command(repack(p))


def test_wrong_type_tag_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState: type tag 'command', expected 'state'$"):
        wire.decode_state(wire.encode_command(make_command()))
    with pytest.raises(DecodeError, match=r"^TorqueCommand: type tag 'state'"):
        wire.decode_command(wire.encode_state(make_state()))
    with pytest.raises(DecodeError, match=r"^status: type tag 'state'"):
        wire.decode_status(wire.encode_state(make_state()))


def test_missing_field_is_rejected() -> None:
    p = payload(wire.encode_state(make_state()))
    del p["dq"]
    with pytest.raises(DecodeError, match=r"^JointState\.dq: missing$"):
        wire.decode_state(repack(p))


def test_extra_field_is_rejected() -> None:
    p = payload(wire.encode_command(make_command()))
    p["gain"] = 1.0
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.gain: unexpected field$"):
        wire.decode_command(repack(p))


def test_wrong_shape_is_rejected() -> None:
    p = payload(wire.encode_state(make_state()))
    p["q"] = np.zeros(6).tobytes()
    with pytest.raises(DecodeError, match=r"^JointState\.q: shape \(6,\), expected \(7,\)$"):
        wire.decode_state(repack(p))
    p["q"] = bytes(50)
    with pytest.raises(DecodeError, match=r"^JointState\.q: 50 bytes, expected \(7,\)$"):
        wire.decode_state(repack(p))


@pytest.mark.parametrize(
    ("field", "value", "kind"),
    [
        ("seq", 1.0, "float"),
        ("seq", True, "bool"),
        ("t_ns", "1", "str"),
        ("q", [0.0] * N_JOINTS, "list"),
        ("state", None, "NoneType"),
    ],
)
def test_wrong_type_is_rejected(field: str, value: object, kind: str) -> None:
    p = payload(wire.encode_state(make_state()))
    p[field] = value
    with pytest.raises(DecodeError, match=rf"^JointState\.{field}: expected .*, got {kind}$"):
        wire.decode_state(repack(p))


@pytest.mark.parametrize("field", ["q", "dq", "tau_msr", "tau_ext"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_value_is_rejected(field: str, bad: float) -> None:
    p = payload(wire.encode_state(make_state()))
    a = np.zeros(N_JOINTS)
    a[3] = bad
    p[field] = a.tobytes()
    with pytest.raises(DecodeError, match=rf"^JointState\.{field}: non-finite value$"):
        wire.decode_state(repack(p))


def test_non_finite_torque_is_rejected() -> None:
    p = payload(wire.encode_command(make_command()))
    p["tau"] = np.full(N_JOINTS, np.nan).tobytes()
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.tau: non-finite value$"):
        wire.decode_command(repack(p))


def test_huge_finite_values_are_accepted() -> None:
    big = np.full(N_JOINTS, np.finfo(float).max)  # their sum overflows; each value is finite
    back = wire.decode_state(wire.encode_state(make_state(q=big, dq=big)))
    np.testing.assert_array_equal(back.q, big)


@pytest.mark.parametrize(("field", "value"), [("state", 9), ("quality", -2)])
def test_unknown_enum_value_is_rejected(field: str, value: int) -> None:
    p = payload(wire.encode_state(make_state()))
    p[field] = value
    with pytest.raises(DecodeError, match=rf"^JointState\.{field}: {value} is not a "):
        wire.decode_state(repack(p))


def test_unknown_command_mode_is_rejected() -> None:
    p = payload(wire.encode_command(make_command()))
    p["mode"] = 5
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.mode: 5 is not a CommandMode$"):
        wire.decode_command(repack(p))


def test_integer_beyond_int64_is_rejected() -> None:
    p = payload(wire.encode_state(make_state()))
    p["seq"] = (1 << 64) - 1
    with pytest.raises(DecodeError, match=r"^JointState\.seq: .* outside int64$"):
        wire.decode_state(repack(p))


def test_non_map_payload_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState: expected a map, got list$"):
        wire.decode_state(repack([1, 2, 3]))


def test_truncated_payload_is_rejected() -> None:
    data = wire.encode_state(make_state())
    with pytest.raises(DecodeError, match=r"^JointState: not a msgpack message"):
        wire.decode_state(data[:-5])


def test_trailing_bytes_are_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^TorqueCommand: not a msgpack message"):
        wire.decode_command(wire.encode_command(make_command()) + b"\x00")


def test_non_bytes_input_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState: expected bytes, got str$"):
        wire.decode_state("hello")  # type: ignore[arg-type]


def test_bytearray_and_memoryview_decode() -> None:
    data = wire.encode_state(make_state())
    assert_states_equal(wire.decode_state(bytearray(data)), make_state())
    assert_states_equal(wire.decode_state(memoryview(data)), make_state())


def test_status_errors_name_the_key() -> None:
    good = payload(wire.encode_status({"x": 1.0}))
    cases = [
        ({"x": float("nan")}, r"^status\.x: non-finite value$"),
        ({"x": [1.0, 2.0]}, r"^status\.x: unsupported type list$"),
        ({"x": msgpack.ExtType(9, b"")}, r"^status\.x: ext type 9, expected 1"),
        ({"x": msgpack.ExtType(1, b"\x01\x02\x00\x00\x00" + bytes(8))}, r"^status\.x: 8 data"),
        ({"x": msgpack.ExtType(1, b"\x02\x01")}, r"^status\.x: array header truncated$"),
        (
            {"x": msgpack.ExtType(1, b"\x01\x01\x00\x00\x00" + np.array([np.inf]).tobytes())},
            r"^status\.x: non-finite value$",
        ),
        ({"x": msgpack.ExtType(1, b"\x40")}, r"^status\.x: 64 dimensions, at most 32$"),
        ({"": 1}, r"^status key '': expected a non-empty str$"),
    ]
    for data, message in cases:
        good["data"] = data
        with pytest.raises(DecodeError, match=message):
            wire.decode_status(repack(good))
    good["data"] = [1]
    with pytest.raises(DecodeError, match=r"^status\.data: expected a map, got list$"):
        wire.decode_status(repack(good))


# --- encoding checks ---------------------------------------------------------------------------


def test_encode_rejects_non_integer_counters() -> None:
    with pytest.raises(ValueError, match=r"^JointState\.seq: expected int, got float$"):
        wire.encode_state(make_state(seq=1.5))
    with pytest.raises(ValueError, match=r"^TorqueCommand\.state_seq: .* outside int64$"):
        wire.encode_command(TorqueCommand(seq=0, state_seq=1 << 63, tau=np.zeros(N_JOINTS)))


def test_encode_accepts_numpy_integers() -> None:
    back = wire.decode_state(wire.encode_state(make_state(seq=np.int64(5), t_ns=np.uint32(9))))
    assert (back.seq, back.t_ns) == (5, 9)


@pytest.mark.parametrize(
    ("status", "message"),
    [
        ({"x": [1.0]}, r"^status\.x: unsupported type list"),
        ({"x": float("inf")}, r"^status\.x: non-finite value$"),
        ({"x": np.array([1.0, np.nan])}, r"^status\.x: non-finite value$"),
        ({"x": np.array(["a"])}, r"^status\.x: array dtype"),
        ({1: 1.0}, r"^status key 1: expected a non-empty str$"),
    ],
)
def test_encode_status_rejects_unsupported_values(status: dict, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        wire.encode_status(status)


# --- arbitrary input never raises anything but DecodeError -------------------------------------

DECODERS = (wire.decode_state, wire.decode_command, wire.decode_status)


def only_decode_error(data: bytes) -> None:
    for decode in DECODERS:
        try:
            decode(data)
        except DecodeError:
            pass


@SETTINGS
@given(st.binary(max_size=400))
def test_random_bytes_raise_only_decode_error(data: bytes) -> None:
    only_decode_error(data)


plain = st.recursive(
    st.one_of(
        st.none(),
        st.booleans(),
        st.integers(-(1 << 64), (1 << 64) - 1).filter(lambda i: -(1 << 63) <= i < (1 << 64)),
        st.floats(),
        st.text(max_size=10),
        st.binary(max_size=80),
        st.sampled_from(["v", "type", "seq", "q", "tau", "data", "state", "command", "status"]),
    ),
    lambda inner: (
        st.lists(inner, max_size=4)
        | st.dictionaries(st.sampled_from(sorted(wire._STATE_KEYS | {"data", "tau"})), inner)
    ),
    max_leaves=12,
)


@SETTINGS
@given(plain)
def test_random_msgpack_values_raise_only_decode_error(obj: object) -> None:
    only_decode_error(repack(obj))


@SETTINGS
@given(states, st.data())
def test_corrupted_payloads_raise_only_decode_error(state: JointState, data: st.DataObject) -> None:
    raw = bytearray(wire.encode_state(state))
    for _ in range(data.draw(st.integers(1, 4))):
        raw[data.draw(st.integers(0, len(raw) - 1))] = data.draw(st.integers(0, 255))
    only_decode_error(bytes(raw))


@SETTINGS
@given(st.dictionaries(st.sampled_from(sorted(wire._STATE_KEYS)), plain, min_size=8))
def test_near_valid_state_maps_raise_only_decode_error(fields: dict) -> None:
    fields.update(v=MESSAGE_VERSION, type=wire.STATE_TAG)
    only_decode_error(repack(fields))


# --- speed (loose bound; the figures are reported by benchmarks) -------------------------------


def test_encode_decode_run_well_within_a_control_period() -> None:
    state, command = make_state(), make_command()
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        wire.decode_state(wire.encode_state(state))
        wire.decode_command(wire.encode_command(command))
    per_cycle = (time.perf_counter() - t0) / n
    assert per_cycle < 500e-6  # both round trips, 1 ms cycle; typically ~30 us


def test_trusted_builds_without_copies_and_refuses_a_missing_field() -> None:
    from protocol.messages import trusted

    q = np.zeros(7)
    q.setflags(write=False)
    s = trusted(JointState, seq=1, t_ns=2, q=q, dq=q, tau_msr=q, tau_ext=q,
                state=SessionState.CMD, quality=Quality.OK, period_ns=2_000_000)
    assert s.q is q and s.quality == Quality.OK and s.t == 2e-9 and s.period_ns == 2_000_000
    with pytest.raises(TypeError, match=r"missing \['quality'\]"):
        trusted(JointState, seq=1, t_ns=2, q=q, dq=q, tau_msr=q, tau_ext=q,
                state=SessionState.CMD, period_ns=1_000_000)
    with pytest.raises(TypeError, match=r"unknown \['extra'\]"):
        trusted(TorqueCommand, seq=1, state_seq=1, tau=q, mode=CommandMode.TORQUE, extra=0)
