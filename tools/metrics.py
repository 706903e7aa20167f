"""Run metrics shared by the reproductions, the HIL summary and log analysis.

Pure functions on sampled signals (uniform sample time unless stated). Names
of the returned metrics carry their units and are the ones every JSON output
of the project uses.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

Array = NDArray[np.float64]


def max_abs(x: ArrayLike) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.max(np.abs(a))) if a.size else float("nan")


def rms(x: ArrayLike) -> float:
    a = np.asarray(x, dtype=float)
    return float(np.sqrt(np.mean(a * a))) if a.size else float("nan")


def tracking_errors(error: ArrayLike, prefix: str, unit: str) -> dict[str, float]:
    """max |e|, RMS e and mean e as ``max_<prefix>_error_<unit>`` etc."""
    e = np.asarray(error, dtype=float)
    return {
        f"max_{prefix}_error_{unit}": max_abs(e),
        f"rms_{prefix}_error_{unit}": rms(e),
        f"mean_{prefix}_error_{unit}": float(np.mean(e)) if e.size else float("nan"),
    }


def saturation_pct(u: ArrayLike, limit: float, tol: float = 1e-3) -> float:
    """Share of samples (%) with |u| within ``tol`` (relative) of ``limit``."""
    a = np.abs(np.asarray(u, dtype=float))
    if not a.size:
        return float("nan")
    return float(100.0 * np.mean(a >= limit * (1.0 - tol)))


def rate_rms(u: ArrayLike, dt: float) -> float:
    """RMS of the sample-to-sample rate of ``u`` (units of u per second)."""
    a = np.asarray(u, dtype=float)
    if a.size < 2:
        return float("nan")
    return rms(np.diff(a) / dt)


def total_variation_per_min(u: ArrayLike, dt: float) -> float:
    """sum |u[k+1] - u[k]| per minute of signal: how much the actuator travels."""
    a = np.asarray(u, dtype=float)
    if a.size < 2:
        return float("nan")
    return float(np.sum(np.abs(np.diff(a))) / ((a.size - 1) * dt) * 60.0)


def reversals_per_min(u: ArrayLike, dt: float, deadband: float = 0.0) -> float:
    """Direction reversals of ``u`` per minute (moves smaller than ``deadband`` ignored)."""
    a = np.asarray(u, dtype=float)
    if a.size < 3:
        return float("nan")
    steps = np.diff(a)
    signs = np.sign(steps[np.abs(steps) > deadband])
    flips = int(np.count_nonzero(signs[1:] != signs[:-1])) if signs.size > 1 else 0
    return float(flips / ((a.size - 1) * dt) * 60.0)


#: Length of the Welch segments of ``hf_power_ratio``, s of signal (256 samples at 10 Hz).
HF_SEGMENT_S = 25.6


def hf_power_ratio(u: ArrayLike, dt: float, cutoff_hz: float) -> float:
    """Share of the (mean-removed) power of ``u`` above ``cutoff_hz``: a chattering measure.

    Welch periodogram (Hann window) with segments of ``HF_SEGMENT_S`` of signal (fewer
    if the signal is shorter); 0 for a constant signal. The segments are a fixed
    duration, not a fixed number of samples, so that the frequency resolution (and
    the leakage of the wave band's power across the cutoff) does not depend on the
    sample rate: with 256 samples, a 50 Hz run had 5.12 s segments, 0.2 Hz bins, and
    read 0.09 where the same motion at 10 Hz read 0.002.
    """
    a = np.asarray(u, dtype=float)
    if a.size < 16:
        return float("nan")
    a = a - np.mean(a)
    if not np.any(a):
        return 0.0
    from scipy.signal import welch  # here: see autopilot.linear_model.discretise

    f, p = welch(a, fs=1.0 / dt, nperseg=min(round(HF_SEGMENT_S / dt), a.size))
    total = float(np.sum(p))
    return float(np.sum(p[f > cutoff_hz]) / total) if total > 0 else 0.0


def plane_activity(
    u: ArrayLike,
    dt: float,
    limit: float,
    cutoff_hz: float,
    unit_scale: float,
    prefix: str = "plane",
) -> dict[str, float]:
    """Activity metrics of one actuator signal (rad), reported in deg (``unit_scale``)."""
    a = np.asarray(u, dtype=float)
    return {
        f"{prefix}_saturation_pct": saturation_pct(a, limit),
        f"{prefix}_rate_rms_deg_s": rate_rms(a, dt) * unit_scale,
        f"{prefix}_tv_deg_per_min": total_variation_per_min(a, dt) * unit_scale,
        f"{prefix}_reversals_per_min": reversals_per_min(a, dt),
        f"{prefix}_hf_power_ratio": hf_power_ratio(a, dt, cutoff_hz),
    }


def detection_delay(t: ArrayLike, flag: ArrayLike, fault_start: float) -> float:
    """Time from ``fault_start`` to the first raised flag at or after it (nan if never)."""
    tt = np.asarray(t, dtype=float)
    ff = np.asarray(flag, dtype=bool)
    idx = np.nonzero(ff & (tt >= fault_start))[0]
    return float(tt[idx[0]] - fault_start) if idx.size else float("nan")


def false_alarms(
    t: ArrayLike, flag: ArrayLike, fault_windows: list[tuple[float, float]], grace_s: float = 0.0
) -> int:
    """Rising edges of ``flag`` outside every fault window (plus ``grace_s`` after its end)."""
    tt = np.asarray(t, dtype=float)
    ff = np.asarray(flag, dtype=bool)
    rising = np.nonzero(ff[1:] & ~ff[:-1])[0] + 1
    if ff.size and ff[0]:
        rising = np.r_[0, rising]
    count = 0
    for i in rising:
        if not any(a <= tt[i] <= b + grace_s for a, b in fault_windows):
            count += 1
    return count


def wave_band_cutoff_hz(sea_state: int, rate_hz: float, speed_ft_s: float | None = None) -> float:
    """Where the high-frequency plane power starts: 3x the peak encounter frequency of
    ``sea_state`` (autopilot.sea_state, head seas at ``speed_ft_s``, None: the default
    vehicle's), in Hz, kept below 0.8 x the Nyquist frequency of ``rate_hz``."""
    from autopilot.sea_state import design_encounter_frequency
    from vehicles import DEFAULT_VEHICLE, load_vehicle

    speed = load_vehicle(DEFAULT_VEHICLE).speed_ft_s if speed_ft_s is None else speed_ft_s
    w = design_encounter_frequency(sea_state, speed)
    limit = 0.4 * rate_hz
    return limit if w is None else min(3.0 * w / (2 * np.pi), limit)


def depth_run_metrics(
    t: ArrayLike,
    depth_ft: ArrayLike,
    depth_ref_ft: ArrayLike,
    pitch_rad: ArrayLike,
    planes_rad: ArrayLike,
    *,
    settle_s: float,
    plane_limit_rad: float,
    hf_cutoff_hz: float,
    at_surface: ArrayLike | None = None,
) -> dict[str, float | bool]:
    """The depth-autopilot metrics of a run over its window: the samples at or after
    ``settle_s`` (the dive has settled), to the end (docs/metrics.md has every formula).

    Depth error = depth - reference (ft, positive: too deep); pitch error = pitch
    (the reference is 0, (5.10)-(5.11)), in deg. Plane metrics per plane
    (``bow_*``, ``stern_*``, ``planes_rad`` columns [bow, stern]) and for both
    (``plane_*``: the larger of the two, or for saturation the share of samples
    with either plane at its limit). ``submerged_after_settle``: the hull stayed
    deeper than 1 ft through the window; ``surfaced_after_settle``: it touched the
    surface in it. ``hf_power_ratio`` is ``plane_hf_power_ratio`` (the chapter-5 table's
    column). ``window_start_s``, ``window_end_s``: the first and last sample
    time of the window; ``hf_cutoff_hz``: the cutoff of the ``*_hf_power_ratio``.
    """
    tt = np.asarray(t, dtype=float)
    dt = float(np.median(np.diff(tt))) if tt.size > 1 else float("nan")
    window = tt >= settle_s
    depth = np.asarray(depth_ft, dtype=float)
    err = (depth - np.asarray(depth_ref_ft, dtype=float))[window]
    pitch = np.degrees(np.asarray(pitch_rad, dtype=float))[window]
    planes = np.asarray(planes_rad, dtype=float)[window]
    t_win = tt[window]
    out: dict[str, float | bool] = {
        "window_start_s": float(t_win[0]) if t_win.size else float("nan"),
        "window_end_s": float(t_win[-1]) if t_win.size else float("nan"),
        "hf_cutoff_hz": float(hf_cutoff_hz),
        "max_depth_error_ft": max_abs(err),
        "rms_depth_error_ft": rms(err),
        "mean_depth_offset_ft": float(np.mean(err)) if err.size else float("nan"),
        "max_pitch_error_deg": max_abs(pitch),
        "rms_pitch_error_deg": rms(pitch),
        # Submerged: below 1 ft of depth through the whole settled window.
        "submerged_after_settle": bool(window.any() and np.all(depth[window] > 1.0)),
    }
    if at_surface is not None:
        out["surfaced_after_settle"] = bool(np.any(np.asarray(at_surface, dtype=bool)[window]))
    per_plane = [
        plane_activity(planes[:, i], dt, plane_limit_rad, hf_cutoff_hz, 180.0 / np.pi, name)
        for i, name in enumerate(("bow", "stern"))
    ]
    for activity in per_plane:
        out.update(activity)
    at_limit = np.abs(planes) >= plane_limit_rad * (1.0 - 1e-3)
    out["plane_saturation_pct"] = (
        float(100.0 * np.mean(np.any(at_limit, axis=1))) if planes.size else float("nan")
    )
    for metric in ("rate_rms_deg_s", "tv_deg_per_min", "reversals_per_min", "hf_power_ratio"):
        out[f"plane_{metric}"] = max(
            a[f"{n}_{metric}"] for a, n in zip(per_plane, ("bow", "stern"), strict=True)
        )
    # The chapter-5 table's name for it.
    out["hf_power_ratio"] = out["plane_hf_power_ratio"]
    return out
