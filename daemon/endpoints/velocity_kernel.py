"""The velocity estimator's update compiled (``daemon.jit``): ``fri_velocity.VelocityEstimator``'s
backward difference, low-pass and gap handling on float64 arrays, operation for operation.

``update(seq, q, q_last, dq, state, period, alpha, max_gap)``: state is int64 [last seq (-1:
none), filtering (0/1)]; q_last, dq are the estimator's buffers (updated in place). Returns
0 for a repeated or older sample (nothing changed), 1 for an update, 2 for an update after a
sequence gap (the caller counts it).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from daemon import jit


@jit.kernel
def update(seq: int, q: np.ndarray, q_last: np.ndarray, dq: np.ndarray, state: np.ndarray,
           period: float, alpha: float, max_gap: int) -> int:
    """One sample: the new estimate into dq; 0 unchanged, 1 updated, 2 updated after a gap."""
    n = q.shape[0]
    last = state[0]
    result = 1
    if last < 0:
        step = 0
    else:
        step = (seq - last) & 0xFFFF
        if step == 0 or step >= 0x8000:  # repeated or older sample
            return 0
    if step == 1:
        if state[1]:
            for i in range(n):
                dq[i] += alpha * ((q[i] - q_last[i]) / period - dq[i])
        else:
            for i in range(n):
                dq[i] = (q[i] - q_last[i]) / period
            state[1] = 1
    elif step != 0 and step <= max_gap:  # gap: restart from its mean velocity
        result = 2
        span = step * period
        for i in range(n):
            dq[i] = (q[i] - q_last[i]) / span
        state[1] = 1
    else:  # first sample, or a gap too long to bridge
        if step != 0:
            result = 2
        for i in range(n):
            dq[i] = 0.0
        state[1] = 0
    state[0] = seq
    for i in range(n):
        q_last[i] = q[i]
    return result


@jit.warm_once
def warm_up() -> tuple[Any, ...]:
    """The estimator for read-only vectors of any layout, through its first-sample, step and
    repeat branches."""
    q_last, dq, state = np.zeros(7), np.zeros(7), np.array([-1, 0], dtype=np.int64)
    for seq in (0, 1, 3, 3):
        update(seq, jit.readonly_any(), q_last, dq, state, 1e-3, 0.5, 20)
    return (update,)
