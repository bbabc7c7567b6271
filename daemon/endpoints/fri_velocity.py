"""Joint velocity from measured positions: backward difference, then a first-order low-pass.

FRI 1.x reports positions only, so the FRI endpoint differentiates them::

    v_k  = (q_k - q_{k-1}) / dt                  # backward difference
    dq_k = dq_{k-1} + alpha (v_k - dq_{k-1})     # first-order low-pass
    alpha = dt / (dt + 1 / (2 pi f_c))           # as libfranka's lowpassFilter

Delay and noise (dt = 1 ms): the difference lags by dt/2, the low-pass by (1 - alpha)/alpha * dt
at low frequency, so the estimate lags the true velocity by ``delay_s`` = dt/2 + (1 - alpha)/alpha
dt. White position noise of std sigma [rad] leaves a velocity noise of std
``noise_gain * sigma`` [rad/s], noise_gain = alpha sqrt(2 / (2 - alpha)) / dt (the raw difference
alone: sqrt(2) / dt). The default cutoff of 100 Hz (libfranka's default at 1 kHz too) gives a
2.1 ms delay and a noise gain of 430 1/s (raw: 1414 1/s): with ~1e-5 rad position noise, about
4e-3 rad/s. A lower cutoff trades delay for noise (50 Hz: 3.7 ms, 255 1/s; 20 Hz: 8.5 ms,
115 1/s). In closed loop (exp2a, CA+eAVA, the plant's 1e-5 rad noise, float32 positions) the
delay costs more than the noise: against the plant's own dq, tracking RMS grows by 0.4 % at
100 Hz, 0.8 % at 50 Hz, 2.3 % at 20 Hz.

The filter forgets its state on a sequence gap: the first sample after a gap of ``k`` periods
(2 <= k <= max_gap) restarts it from the mean velocity over the gap; after a longer gap, on the
first sample, and after ``reset()``, the estimate is zero until the next consecutive sample, which
restarts the filter from its raw difference. A repeated or older sequence number returns the last
estimate unchanged.
"""

from __future__ import annotations

import math

import numpy as np

from daemon import jit
from daemon.endpoints import velocity_kernel
from protocol.robot import DT, N_JOINTS

DEFAULT_CUTOFF_HZ = 100.0  # low-pass cutoff [Hz] (see the module docstring for the trade-off)
DEFAULT_MAX_GAP = 20  # longest gap [periods] bridged by the mean velocity over it


def lowpass_alpha(cutoff_hz: float, dt: float) -> float:
    """The low-pass gain for cutoff f_c [Hz] at period dt [s]."""
    return dt / (dt + 1.0 / (2.0 * math.pi * cutoff_hz))


class VelocityEstimator:
    """dq [rad/s] from successive (seq, q) samples. cutoff_hz: low-pass cutoff [Hz];
    period_s: sample period [s]; max_gap: longest sequence gap [periods] bridged."""

    def __init__(
        self,
        cutoff_hz: float = DEFAULT_CUTOFF_HZ,
        period_s: float = DT,
        max_gap: int = DEFAULT_MAX_GAP,
        *,
        compiled: bool | None = None,
    ) -> None:
        if not (math.isfinite(cutoff_hz) and cutoff_hz > 0.0):
            raise ValueError(f"cutoff_hz: must be a finite frequency > 0 [Hz], got {cutoff_hz!r}")
        if not (math.isfinite(period_s) and period_s > 0.0):
            raise ValueError(f"period_s: must be a finite period > 0 [s], got {period_s!r}")
        if isinstance(max_gap, bool) or not isinstance(max_gap, int) or max_gap < 1:
            raise ValueError(f"max_gap: must be an integer >= 1, got {max_gap!r}")
        self.cutoff_hz = float(cutoff_hz)
        self.max_gap = max_gap
        self.gaps = 0  # sequence gaps seen
        self.period_s = float(period_s)
        self.alpha = lowpass_alpha(self.cutoff_hz, self.period_s)
        self._seq: int | None = None
        self._q = np.zeros(N_JOINTS)
        self._dq = np.zeros(N_JOINTS)
        self._filtering = False  # whether _dq holds a filter state
        self._out = self._frozen(self._dq)
        self._kstate = np.array([-1, 0], dtype=np.int64)  # the compiled path's seq, filtering
        self.compiled = jit.ENABLED if compiled is None else bool(compiled)
        if self.compiled:
            velocity_kernel.warm_up()
            self.update = self._update_compiled  # type: ignore[method-assign]

    @staticmethod
    def _frozen(a: np.ndarray) -> np.ndarray:
        out = a.copy()
        out.setflags(write=False)
        return out

    @property
    def delay_s(self) -> float:
        """Low-frequency delay of the estimate behind the true velocity [s]."""
        a = self.alpha
        return self.period_s * (0.5 + (1.0 - a) / a)

    @property
    def noise_gain(self) -> float:
        """Velocity noise std per unit of white position noise std [1/s]."""
        a = self.alpha
        return a * math.sqrt(2.0 / (2.0 - a)) / self.period_s

    @property
    def estimate(self) -> np.ndarray:
        """The last estimate [rad/s], read-only (zero before any sample)."""
        return self._out

    def set_period(self, period_s: float) -> None:
        """Change the sample period [s]; resets the estimator if it differs."""
        if period_s != self.period_s:
            if not (math.isfinite(period_s) and period_s > 0.0):
                raise ValueError(f"period_s: must be a finite period > 0 [s], got {period_s!r}")
            self.period_s = float(period_s)
            self.alpha = lowpass_alpha(self.cutoff_hz, self.period_s)
            self.reset()

    def reset(self) -> None:
        """Forget every sample: the next estimate is zero."""
        self._seq = None
        self._filtering = False
        self._kstate[:] = (-1, 0)
        self._dq[:] = 0.0
        self._out = self._frozen(self._dq)

    def update(self, seq: int, q: np.ndarray) -> np.ndarray:
        """The estimate after sample ``seq`` (16-bit counter) at position q (7,) [rad];
        a read-only (7,) array."""
        last = self._seq
        if last is None:
            step = 0
        else:
            step = (seq - last) & 0xFFFF
            if step == 0 or step >= 0x8000:  # repeated or older sample
                return self._out
        if step == 1:
            v = (q - self._q) / self.period_s
            if self._filtering:
                self._dq += self.alpha * (v - self._dq)
            else:
                self._dq[:] = v
                self._filtering = True
        elif step != 0 and step <= self.max_gap:  # gap: restart from its mean velocity
            self.gaps += 1
            self._dq[:] = (q - self._q) / (step * self.period_s)
            self._filtering = True
        else:  # first sample, or a gap too long to bridge
            if step != 0:
                self.gaps += 1
            self._dq[:] = 0.0
            self._filtering = False
        self._seq = seq
        self._q[:] = q
        self._out = self._frozen(self._dq)
        return self._out

    def _update_compiled(self, seq: int, q: np.ndarray) -> np.ndarray:
        """``update`` by ``velocity_kernel.update``: the same estimate, bit for bit."""
        if type(q) is not np.ndarray or q.dtype != np.float64 or q.shape != (N_JOINTS,):
            q = np.array(q, dtype=np.float64)
            if q.shape != (N_JOINTS,):
                raise ValueError(f"q: shape {q.shape}, expected ({N_JOINTS},)")
        r = _update(seq, q, self._q, self._dq, self._kstate, self.period_s, self.alpha,
                    self.max_gap)
        if r:
            if r == 2:
                self.gaps += 1
            out = self._dq.copy()  # the JointState's dq: its own read-only array
            out.setflags(write=False)
            self._out = out
        return self._out


_update = velocity_kernel.update
