"""protocol.wire: msgpack round trips and payload layout, encoding checks, speed, trusted
construction."""

from __future__ import annotations

import struct
import time

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from wire_samples import (
    assert_states_equal,
    commands,
    finite,
    int64s,
    make_command,
    make_state,
    payload,
    states,
)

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

SETTINGS = settings(derandomize=True, database=None, deadline=None, max_examples=300)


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


def test_bytearray_and_memoryview_decode() -> None:
    data = wire.encode_state(make_state())
    assert_states_equal(wire.decode_state(bytearray(data)), make_state())
    assert_states_equal(wire.decode_state(memoryview(data)), make_state())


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
