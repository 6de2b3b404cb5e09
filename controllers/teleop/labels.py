"""An objective stability label for a simulated (or recorded) teleoperation run.

Definition used throughout the project (document it with any result that uses it):

* After the operator reaches hold (``t_hold``, plus an optional settling time), take an early window
  [t0, t0 + w] and a late window [t_end - w, t_end] of the master position (or the slave position:
  a heavy hand can hide an oscillation of the slave).
* The reference is the mean master position over the late window (the equilibrium the hand and the
  reflected tissue force settle to; it is unknown beforehand because it depends on both), unless
  one is given.
* ``growth_ratio`` = peak |x - x_ref| in the late window / peak in the early window. The oscillation
  envelope of a stable loop shrinks (ratio < 1), that of an unstable loop grows (ratio > 1).
* The run is labelled UNSTABLE if the ratio exceeds ``growth_threshold`` (default 1) while the late
  peak exceeds ``amplitude_floor_m`` (so rounding noise around a settled equilibrium is not
  "growth") and the late window holds an oscillation, or if any value is not finite, or if the late
  peak exceeds ``limit_cycle_amplitude_m`` when given (a saturated, non-growing oscillation is still
  unstable).
* "Holds an oscillation": the deviation from the reference changes sign at least ``min_half_cycles``
  times (default 3, one and a half cycles) in the late window, counted with a hysteresis of a quarter
  of the late peak so that noise riding on a drift does not count. A late excursion with fewer sign
  changes is aperiodic: a one-off transient, e.g. time-domain passivity control releasing energy
  stored in the viscoelastic phantom once its observer allows it (with an f v dt master observer the
  master stepped back by under 1 mm and settled; nothing recurred). It is compared by its peak only if
  it is still departing at the end of the run (the late peak in the last 5 % of the window: a slow
  divergence, or an oscillation slower than the window); otherwise the run is stable ("aperiodic
  transient"). An oscillation's envelope is what "growth" measures; a single excursion has none.
* ``energy_injected_J`` = growth of the network energy (actuator work on the handle plus slave work
  on the environment) between t0 and the end: the energy the teleoperator (controllers + channel)
  generated after hold. It is reported, not used for the label: a delayed force-reflecting loop can
  be stable and still generate energy that the device damping absorbs.

A fit of the envelope's exponential growth rate (per window maxima, log-linear least squares) is
reported as ``growth_rate_per_s`` for sweeps that want a continuous measure.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from controllers.teleop._validate import require_finite, require_nonnegative, require_positive
from controllers.teleop.loop import TeleopRecord


@dataclass(frozen=True)
class StabilityVerdict:
    """Outcome of :func:`label_stability` (SI units)."""

    stable: bool
    growth_ratio: float
    growth_rate_per_s: float
    early_peak_m: float
    late_peak_m: float
    reference_m: float
    energy_injected_J: float
    reason: str


def label_stability(
    record: TeleopRecord,
    axis: int = 0,
    settle_s: float = 0.0,
    window_s: float | None = None,
    reference_m: float | None = None,
    growth_threshold: float = 1.0,
    amplitude_floor_m: float = 1e-6,
    limit_cycle_amplitude_m: float | None = None,
    signal: str = "master_position",
    min_half_cycles: int = 3,
) -> StabilityVerdict:
    """Label a run stable or unstable from its master position after hold (see module docs).

    Args:
        record: the run.
        axis: which axis to judge.
        settle_s: time after hold to skip (s).
        window_s: length of the early and late windows (s); default a quarter of the post-hold span.
        reference_m: the hold position to measure from; default the late-window mean.
        growth_threshold: ratio above which the envelope counts as growing.
        amplitude_floor_m: late peak below which the run counts as settled whatever the ratio (m).
        limit_cycle_amplitude_m: late peak above which the run is unstable whatever the ratio (m).
        signal: "master_position" (default) or "slave_position": which trajectory is judged.
        min_half_cycles: sign changes of the late deviation that make it an oscillation (see module docs).
    """
    if not 0 <= axis < record.x_m_m.shape[1]:
        raise ValueError(f"label_stability: axis = {axis!r} outside 0..{record.x_m_m.shape[1] - 1}")
    require_nonnegative("label_stability", "settle_s", settle_s)
    require_positive("label_stability", "growth_threshold", growth_threshold)
    require_nonnegative("label_stability", "amplitude_floor_m", amplitude_floor_m)
    if reference_m is not None:
        require_finite("label_stability", "reference_m", reference_m)
    if limit_cycle_amplitude_m is not None:
        require_positive("label_stability", "limit_cycle_amplitude_m", limit_cycle_amplitude_m)
    if not (isinstance(min_half_cycles, int) and min_half_cycles >= 1):
        raise ValueError(f"label_stability: min_half_cycles must be a positive integer, got {min_half_cycles!r}")
    signals = {"master_position": record.x_m_m, "slave_position": record.x_s_m}
    if signal not in signals:
        raise ValueError(f"label_stability: signal must be one of {sorted(signals)}, got {signal!r}")
    t = record.t_s
    x = signals[signal][:, axis]
    t0 = record.hold_time_s + settle_s
    t_end = t[-1] if len(t) else 0.0
    span = t_end - t0
    if span <= 0:
        raise ValueError(f"label_stability: the run ends ({t_end} s) before hold + settle ({t0} s)")
    w = span / 4.0 if window_s is None else require_positive("label_stability", "window_s", window_s)
    if 2 * w > span + 1e-12:
        raise ValueError(
            f"label_stability: window_s = {w} s: two windows do not fit in the {span} s after hold"
        )
    early = (t >= t0) & (t <= t0 + w)
    late = t >= t_end - w
    energy = record.network_energy_J[:, axis]
    i0 = int(np.argmax(t >= t0))
    e_inj = float(energy[-1] - energy[i0])
    if not (np.all(np.isfinite(x[t >= t0]))):
        return StabilityVerdict(
            False,
            float("inf"),
            float("inf"),
            float("nan"),
            float("inf"),
            float("nan"),
            e_inj,
            "non-finite state",
        )
    ref = float(np.mean(x[late])) if reference_m is None else float(reference_m)
    dev = np.abs(x - ref)
    early_peak = float(np.max(dev[early]))
    late_peak = float(np.max(dev[late]))
    ratio = late_peak / early_peak if early_peak > 0 else (float("inf") if late_peak > 0 else 0.0)

    # Envelope growth rate from window maxima after t0 (8 windows).
    post = t >= t0
    tp, dp = t[post], dev[post]
    n_win = 8
    edges = np.linspace(tp[0], tp[-1], n_win + 1)
    centres, peaks = [], []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        sel = (tp >= a) & (tp <= b)
        if np.any(sel) and np.max(dp[sel]) > 0:
            centres.append(0.5 * (a + b))
            peaks.append(np.max(dp[sel]))
    rate = float(np.polyfit(centres, np.log(peaks), 1)[0]) if len(peaks) >= 2 else 0.0

    if limit_cycle_amplitude_m is not None and late_peak > limit_cycle_amplitude_m:
        return StabilityVerdict(
            False,
            ratio,
            rate,
            early_peak,
            late_peak,
            ref,
            e_inj,
            f"late peak {late_peak:.3g} m above the limit-cycle amplitude",
        )
    if late_peak <= amplitude_floor_m:
        return StabilityVerdict(
            True,
            ratio,
            rate,
            early_peak,
            late_peak,
            ref,
            e_inj,
            f"settled: late peak {late_peak:.3g} m below the floor",
        )
    if ratio > growth_threshold:
        half_cycles = _sign_changes(x[late] - ref, 0.25 * late_peak)
        if half_cycles >= min_half_cycles:
            return StabilityVerdict(
                False, ratio, rate, early_peak, late_peak, ref, e_inj, f"envelope grew x{ratio:.3g}"
            )
        late_dev = dev[late]
        if int(np.argmax(late_dev)) >= int(0.95 * late_dev.size):
            return StabilityVerdict(
                False, ratio, rate, early_peak, late_peak, ref, e_inj,
                f"aperiodic excursion x{ratio:.3g} still departing at the end",
            )
        return StabilityVerdict(
            True, ratio, rate, early_peak, late_peak, ref, e_inj,
            f"aperiodic transient x{ratio:.3g} ({half_cycles} sign changes), turned back",
        )
    return StabilityVerdict(
        True, ratio, rate, early_peak, late_peak, ref, e_inj, f"envelope shrank x{ratio:.3g}"
    )


def _sign_changes(dev: np.ndarray, hysteresis: float) -> int:
    """Sign changes of ``dev`` with a hysteresis band of +-``hysteresis`` (a Schmitt trigger)."""
    state = 0
    changes = 0
    for v in dev:
        if v > hysteresis and state <= 0:
            changes += state != 0
            state = 1
        elif v < -hysteresis and state >= 0:
            changes += state != 0
            state = -1
    return int(changes)
