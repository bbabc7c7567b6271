"""protocol.wire: strict decoding, every named error; arbitrary input raises only DecodeError."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from wire_samples import (
    DROP,
    changed,
    command_with,
    make_command,
    make_state,
    repack,
    state_with,
    states,
)

from protocol import wire
from protocol.messages import MESSAGE_VERSION, JointState
from protocol.robot import N_JOINTS
from protocol.wire import DecodeError

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)


# --- strict decoding: every named error --------------------------------------------------------


def test_wrong_version_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState: version 2, expected 1$"):
        wire.decode_state(state_with(v=MESSAGE_VERSION + 1))


def test_missing_version_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.v: missing$"):
        wire.decode_command(command_with(v=DROP))


def test_wrong_type_tag_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState: type tag 'command', expected 'state'$"):
        wire.decode_state(wire.encode_command(make_command()))
    with pytest.raises(DecodeError, match=r"^TorqueCommand: type tag 'state'"):
        wire.decode_command(wire.encode_state(make_state()))
    with pytest.raises(DecodeError, match=r"^status: type tag 'state'"):
        wire.decode_status(wire.encode_state(make_state()))


def test_missing_field_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState\.dq: missing$"):
        wire.decode_state(state_with(dq=DROP))


def test_extra_field_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.gain: unexpected field$"):
        wire.decode_command(command_with(gain=1.0))


def test_wrong_shape_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState\.q: shape \(6,\), expected \(7,\)$"):
        wire.decode_state(state_with(q=np.zeros(6).tobytes()))
    with pytest.raises(DecodeError, match=r"^JointState\.q: 50 bytes, expected \(7,\)$"):
        wire.decode_state(state_with(q=bytes(50)))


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
    with pytest.raises(DecodeError, match=rf"^JointState\.{field}: expected .*, got {kind}$"):
        wire.decode_state(state_with(**{field: value}))


@pytest.mark.parametrize("field", ["q", "dq", "tau_msr", "tau_ext"])
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_value_is_rejected(field: str, bad: float) -> None:
    a = np.zeros(N_JOINTS)
    a[3] = bad
    with pytest.raises(DecodeError, match=rf"^JointState\.{field}: non-finite value$"):
        wire.decode_state(state_with(**{field: a.tobytes()}))


def test_non_finite_torque_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.tau: non-finite value$"):
        wire.decode_command(command_with(tau=np.full(N_JOINTS, np.nan).tobytes()))


def test_huge_finite_values_are_accepted() -> None:
    big = np.full(N_JOINTS, np.finfo(float).max)  # their sum overflows; each value is finite
    back = wire.decode_state(wire.encode_state(make_state(q=big, dq=big)))
    np.testing.assert_array_equal(back.q, big)


@pytest.mark.parametrize(("field", "value"), [("state", 9), ("quality", -2)])
def test_unknown_enum_value_is_rejected(field: str, value: int) -> None:
    with pytest.raises(DecodeError, match=rf"^JointState\.{field}: {value} is not a "):
        wire.decode_state(state_with(**{field: value}))


def test_unknown_command_mode_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^TorqueCommand\.mode: 5 is not a CommandMode$"):
        wire.decode_command(command_with(mode=5))


def test_integer_beyond_int64_is_rejected() -> None:
    with pytest.raises(DecodeError, match=r"^JointState\.seq: .* outside int64$"):
        wire.decode_state(state_with(seq=(1 << 64) - 1))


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


def test_status_errors_name_the_key() -> None:
    good = wire.encode_status({"x": 1.0})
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
        with pytest.raises(DecodeError, match=message):
            wire.decode_status(changed(good, data=data))
    with pytest.raises(DecodeError, match=r"^status\.data: expected a map, got list$"):
        wire.decode_status(changed(good, data=[1]))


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
