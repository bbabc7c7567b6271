"""Messages, strategies and payload edits shared by the protocol.wire tests."""

from __future__ import annotations

import msgpack
import numpy as np
from hypothesis import strategies as st

from protocol import wire
from protocol.messages import CommandMode, JointState, Quality, SessionState, TorqueCommand
from protocol.robot import N_JOINTS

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


DROP = object()  # as a change: remove the key


def changed(raw: bytes, /, **changes: object) -> bytes:
    """``raw``'s msgpack map with ``changes`` made (DROP removes the key), packed again."""
    p = payload(raw)
    for key, value in changes.items():
        if value is DROP:
            del p[key]
        else:
            p[key] = value
    return repack(p)


def state_with(**changes: object) -> bytes:
    """A valid JointState payload (``make_state()``) with ``changes``."""
    return changed(wire.encode_state(make_state()), **changes)


def command_with(**changes: object) -> bytes:
    """A valid TorqueCommand payload (``make_command()``) with ``changes``."""
    return changed(wire.encode_command(make_command()), **changes)
