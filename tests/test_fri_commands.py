"""protocol.fri_commands: the sequence counter and the remote's answers (torque, mirror), and the
sequence echo across the 16-bit wrap."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from fri_samples import full_cmd, full_msr

from protocol import fri
from protocol.fri import FriMsr
from protocol.fri_commands import mirror_cmd, seq_next, torque_cmd

# --- sequence counters and command helpers -----------------------------------------------------


def test_seq_next_wraps_at_16_bits() -> None:
    assert seq_next(0) == 1
    assert seq_next(65534) == 65535
    assert seq_next(65535) == 0
    with pytest.raises(ValueError):
        seq_next(65536)


def test_torque_cmd_follows_the_torque_mode_recipe() -> None:
    msr = full_msr()
    tau = np.array([1.0, -2.0, 3.5, -4.25, 0.5, 0.0, 7.0])
    cmd = torque_cmd(msr, tau, send_seq=42)
    assert cmd.send_seq == 42 and cmd.refl_seq == msr.send_seq
    assert cmd.cmd_flags == 0x0001 | 0x0010 | 0x0020 | 0x0004
    np.testing.assert_array_equal(cmd.jnt_pos, msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset)
    np.testing.assert_array_equal(cmd.add_jnt_trq, tau)
    np.testing.assert_array_equal(cmd.jnt_stiffness, np.zeros(7))
    np.testing.assert_array_equal(cmd.jnt_damping, np.zeros(7))
    data = fri.encode_cmd(cmd)
    assert struct.unpack_from("<2H", data, 0) == (42, msr.send_seq)
    assert struct.unpack_from("<I", data, 140) == (0x35,)
    np.testing.assert_array_equal(
        struct.unpack_from("<7f", data, 144),
        (msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset).astype(np.float32),
    )
    assert struct.unpack_from("<7f", data, 220) == tuple(tau)
    assert struct.unpack_from("<14f", data, 272) == (0.0,) * 14


def test_torque_cmd_carries_the_krl_block_it_is_given() -> None:
    previous = full_cmd()
    cmd = torque_cmd(full_msr(), np.zeros(7), 0, krl=previous)
    np.testing.assert_array_equal(cmd.int_data, previous.int_data)
    np.testing.assert_array_equal(cmd.real_data, previous.real_data)
    assert cmd.bool_data == previous.bool_data
    assert not torque_cmd(full_msr(), np.zeros(7), 0).int_data.any()


def test_torque_cmd_rejects_bad_torque() -> None:
    with pytest.raises(ValueError, match=r"^torque_cmd\.tau_add: shape \(6,\)"):
        torque_cmd(full_msr(), np.zeros(6), 0)
    with pytest.raises(ValueError, match=r"^torque_cmd\.tau_add: non-finite value$"):
        torque_cmd(full_msr(), np.full(7, np.inf), 0)


def test_mirror_cmd_sends_zero_torque_and_mirrors_position() -> None:
    msr = full_msr()
    cmd = mirror_cmd(msr, send_seq=7)
    assert (cmd.send_seq, cmd.refl_seq, cmd.cmd_flags) == (7, msr.send_seq, fri.FRI_CMD_TORQUE)
    np.testing.assert_array_equal(cmd.add_jnt_trq, np.zeros(7))
    np.testing.assert_array_equal(cmd.jnt_pos, msr.cmd_jnt_pos + msr.cmd_jnt_pos_fri_offset)


def test_sequence_echo_across_the_16_bit_wrap() -> None:
    box_seq, remote_seq = 65533, 65534
    for _ in range(6):
        msr = fri.decode_msr(fri.encode_msr(FriMsr(send_seq=box_seq, state=fri.FRI_STATE_CMD)))
        cmd = fri.decode_cmd(fri.encode_cmd(torque_cmd(msr, np.ones(7), remote_seq)))
        assert cmd.refl_seq == box_seq and cmd.send_seq == remote_seq
        box_seq, remote_seq = seq_next(box_seq), seq_next(remote_seq)
    assert (box_seq, remote_seq) == (3, 4)


def test_torque_cmd_copies_tau_and_hands_out_read_only_arrays() -> None:
    tau = np.ones(7)
    cmd = torque_cmd(full_msr(), tau, 1)
    tau[0] = 5.0
    assert cmd.add_jnt_trq[0] == 1.0
    for c in (cmd, mirror_cmd(full_msr(), 1)):
        for name in ("add_jnt_trq", "jnt_pos", "jnt_stiffness"):
            with pytest.raises(ValueError):
                getattr(c, name)[0] = 1.0


def test_mirror_cmd_checks_send_seq_as_torque_cmd_does() -> None:
    with pytest.raises(ValueError, match=r"^torque_cmd\.send_seq: 65536 outside \[0, 65535\]$"):
        mirror_cmd(full_msr(), 65536)
    with pytest.raises(ValueError, match=r"^torque_cmd\.send_seq: expected int, got bool$"):
        mirror_cmd(full_msr(), True)
