"""Lifecycle state machine and flight recorder."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from daemon.errors import ConfigError, LifecycleError, LoopError, WatchdogTimeout
from daemon.lifecycle import (
    TRANSITIONS,
    FlightRecorder,
    Lifecycle,
    LifecycleState,
    load_flight_record,
)
from protocol.messages import JointState, TorqueCommand

S = LifecycleState

ALLOWED = {
    ("configure", S.UNCONFIGURED): S.INACTIVE,
    ("activate", S.INACTIVE): S.ACTIVE,
    ("deactivate", S.ACTIVE): S.INACTIVE,
    ("finalize", S.UNCONFIGURED): S.FINALIZED,
    ("finalize", S.INACTIVE): S.FINALIZED,
    **{("error", s): S.FINALIZED for s in S},
}
PATH_TO = {  # transitions that lead from unconfigured to each state
    S.UNCONFIGURED: [],
    S.INACTIVE: ["configure"],
    S.ACTIVE: ["configure", "activate"],
    S.FINALIZED: ["finalize"],
}


def in_state(state: LifecycleState) -> Lifecycle:
    lc = Lifecycle()
    for t in PATH_TO[state]:
        lc.transition(t)
    assert lc.state is state
    return lc


def test_lifecycle_starts_unconfigured():
    assert Lifecycle().state is S.UNCONFIGURED


def test_lifecycle_full_path():
    lc = Lifecycle()
    assert lc.configure() is S.INACTIVE
    assert lc.activate() is S.ACTIVE
    assert lc.active
    assert lc.deactivate() is S.INACTIVE
    assert not lc.active
    assert lc.activate() is S.ACTIVE
    assert lc.deactivate() is S.INACTIVE
    assert lc.finalize() is S.FINALIZED


@pytest.mark.parametrize(("transition", "state"), sorted(ALLOWED, key=str))
def test_allowed_transitions_reach_their_target(transition, state):
    lc = in_state(state)
    assert lc.allowed(transition)
    assert lc.transition(transition) is ALLOWED[(transition, state)]


ILLEGAL = [(t, s) for t in TRANSITIONS for s in S if (t, s) not in ALLOWED]


@pytest.mark.parametrize(("transition", "state"), ILLEGAL, ids=str)
def test_illegal_transition_raises_naming_from_and_to(transition, state):
    lc = in_state(state)
    assert not lc.allowed(transition)
    with pytest.raises(LifecycleError) as e:
        lc.transition(transition)
    target = TRANSITIONS[transition][1]
    assert e.value.from_state == state.value
    assert e.value.to_state == target.value
    assert f"{state.value} -> {target.value}" in str(e.value)
    assert lc.state is state


def test_finalize_while_active_requires_deactivate():
    lc = in_state(S.ACTIVE)
    with pytest.raises(LifecycleError, match="active -> finalized"):
        lc.finalize()


def test_error_from_any_state_finalizes():
    for s in S:
        lc = in_state(s)
        assert lc.error() is S.FINALIZED


def test_unknown_transition_is_a_value_error():
    with pytest.raises(ValueError, match="unknown lifecycle transition"):
        Lifecycle().transition("reboot")


def test_lifecycle_error_pickles():
    e = pickle.loads(pickle.dumps(LifecycleError("inactive", "finalized", "x")))
    assert (e.from_state, e.to_state, e.transition) == ("inactive", "finalized", "x")


# FlightRecorder


def state(k: int) -> JointState:
    return JointState(seq=k, t_ns=k * 1_000_000, q=np.full(7, 0.01 * k), dq=np.arange(7.0) * k)


def command(k: int) -> TorqueCommand:
    return TorqueCommand(seq=100 + k, state_seq=k, tau=np.linspace(-1.0, 1.0, 7) * k)


def test_flight_recorder_keeps_last_n_oldest_first():
    fr = FlightRecorder(3)
    for k in range(5):
        fr.record(k, -k)
    assert fr.records() == [(2, -2), (3, -3), (4, -4)]
    assert len(fr) == 3


def test_flight_recorder_partial_fill():
    fr = FlightRecorder(10)
    fr.record("s", "c")
    assert fr.records() == [("s", "c")]


@pytest.mark.parametrize("n", [0, -1, 2.5, True])
def test_flight_recorder_rejects_bad_size(n):
    with pytest.raises(ConfigError) as e:
        FlightRecorder(n)
    assert e.value.field == "n"


def test_flight_recorder_dump_round_trips(tmp_path):
    fr = FlightRecorder(4)
    for k in range(6):
        fr.record(state(k), command(k))
    path = fr.dump(tmp_path / "flight")
    assert path == tmp_path / "flight"  # exactly that name, no suffix added
    data = load_flight_record(path)
    kept = range(2, 6)
    np.testing.assert_array_equal(data["state_seq"], list(kept))
    np.testing.assert_array_equal(data["state_t_ns"], [state(k).t_ns for k in kept])
    np.testing.assert_array_equal(data["state_q"], np.stack([state(k).q for k in kept]))
    np.testing.assert_array_equal(data["state_dq"], np.stack([state(k).dq for k in kept]))
    np.testing.assert_array_equal(data["command_seq"], [command(k).seq for k in kept])
    np.testing.assert_array_equal(data["command_tau"], np.stack([command(k).tau for k in kept]))
    assert data["state_valid"].all()
    assert data["command_valid"].all()
    assert data["state_t_ns"].dtype == np.int64


def test_flight_recorder_dump_marks_missing_commands(tmp_path):
    fr = FlightRecorder(3)
    fr.record(state(1), None)
    fr.record(state(2), command(2))
    data = load_flight_record(fr.dump(tmp_path / "f.npz"))
    np.testing.assert_array_equal(data["command_valid"], [False, True])
    np.testing.assert_array_equal(data["command_seq"], [-1, 102])
    assert np.all(np.isnan(data["command_tau"][0]))
    np.testing.assert_array_equal(data["command_tau"][1], command(2).tau)


def test_flight_recorder_dump_empty(tmp_path):
    data = load_flight_record(FlightRecorder(3).dump(tmp_path / "e.npz"))
    assert data["state_q"].shape == (0, 7)
    assert data["command_seq"].shape == (0,)


def test_loop_error_carries_flight_record():
    fr = FlightRecorder(2)
    fr.record(state(1), command(1))
    e = WatchdogTimeout("no state for 5 ms", fr.records())
    assert isinstance(e, LoopError)
    assert e.flight_record == fr.records()
    again = pickle.loads(pickle.dumps(e))
    assert type(again) is WatchdogTimeout
    assert again.flight_record[0][0].seq == 1


def test_config_error_message_names_field():
    e = ConfigError("rate", "must be > 0")
    assert str(e) == "config field 'rate': must be > 0"
    assert isinstance(e, ValueError)
    assert pickle.loads(pickle.dumps(e)).field == "rate"
