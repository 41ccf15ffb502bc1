"""Run metrics: integrals accumulated at every integration step, then summarised.

=====================  ====================================================  ========
key                    definition                                            unit
=====================  ====================================================  ========
ise / iae              ∫θ² dt, ∫|θ| dt over the run (34), θ reference 0      rad²·s, rad·s
ise_y / iae_y          the same on the cart position y                       m²·s, m·s
energy                 ∫u² dt of the applied force u (35)                    N²·s
energy_normalized      ∫(u/u_ref)² dt, u_ref = M_design·g (the force that     s
                       accelerates the design cart at 1 g); stated in
                       ``energy_normalization``
settling_time_s        first t after which |θ| < settle band (0.005 rad)      s
chattering             total variation of u per second, Σ|Δu| / T            N/s
u_peak                 max |u|                                               N
status                 ok | fell (|θ| > limit, or the pendulum hit the ground) |
                       diverged (non-finite) | aborted (track limit, a wheel
                       left the ground, or stopped from outside; the reason
                       is in ``abort_reason``)
fell_at_s              time of the fall or divergence, else null             s
=====================  ====================================================  ========

Chattering and steady-state accuracy, from the run's log over its steady
state: the last ``STEADY_FRACTION`` (20 %) of a run that stayed up, sampled
at the log rate (``chatter_sample_hz``; every control period unless
``log.rate_hz`` or the 1 kHz cap decimates it, when ``u_avg``, the mean
command per log interval, stands in for u). Null for a run that did not stay up.

======================  ===================================================  ======  ====================
key                     definition                                           unit    basis
======================  ===================================================  ======  ====================
sigma_ss                max |σ| over the steady state (sliding accuracy)     m/s     O(Ts^r) for a sampled
                                                                                     r-th order sliding
                                                                                     mode (Levant 1993,
                                                                                     2003)
dsigma_ss               max |Δσ/Δt| over the steady state                    m/s²    O(Ts^(r-1)), idem
chatter_freq_hz         frequency of the largest peak of u's Welch power     Hz      what a describing-
                        spectrum (mean removed; Hann window)                         function analysis
chatter_amp_N           amplitude of that harmonic: √(2 ∫ PSD df) over the   N       of the limit cycle
                        peak's main lobe (±3 bins)                                   predicts
hf_power_fraction       share of u's variance above ``HF_CUTOFF_HZ`` (50 Hz,   —       spectral: insensitive
                        ten times the sliding poles' bandwidth)                      to sampling noise
                                                                                     that du/dt amplifies
sigma_crossings_per_s   zero crossings of σ per second                       1/s     count
chattering              (above) total variation of u per second              N/s     count
======================  ===================================================  ======  ====================
"""

from __future__ import annotations

import math

import numpy as np

from cpsmc.numerics import kernels

END_REASONS = {
    kernels.ST_OFF_TRACK: "track limit",
    kernels.ST_HIT_GROUND: "pendulum hit the ground",
    kernels.ST_WHEEL_LIFTED: "a wheel left the ground",
}
STATUS_NAMES = {
    kernels.ST_RUNNING: "ok",
    kernels.ST_FELL: "fell",
    kernels.ST_DIVERGED: "diverged",
    kernels.ST_OFF_TRACK: "aborted",
    kernels.ST_HIT_GROUND: "fell",
    kernels.ST_WHEEL_LIFTED: "aborted",
}


STEADY_FRACTION = 0.2  # the last part of a run that counts as its steady state
HF_CUTOFF_HZ = 50.0    # "high frequency" for u: ten times the sliding poles' bandwidth (|s| <= 13 rad/s)
CHATTER_KEYS = ("sigma_ss", "dsigma_ss", "chatter_freq_hz", "chatter_amp_N", "hf_power_fraction",
                "sigma_crossings_per_s", "chatter_sample_hz")


def welch_psd(x: np.ndarray, fs: float, nperseg: int) -> tuple[np.ndarray, np.ndarray]:
    """One-sided power spectral density of x (unit²/Hz) by Welch's method:
    periodic Hann window of ``nperseg`` samples, half overlap, no detrending
    (x is centred by the caller), the mean of the segments' periodograms.
    Equal to ``scipy.signal.welch(x, fs, "hann", nperseg, detrend=False)``
    (tested); written here because importing scipy.signal in every run
    process would cost more than a Table 1 simulation."""
    x = np.asarray(x, dtype=float)
    step = nperseg - nperseg // 2
    starts = np.arange(0, len(x) - nperseg + 1, step)
    window = 0.5 - 0.5 * np.cos(2.0 * np.pi * np.arange(nperseg) / nperseg)
    segments = x[starts[:, None] + np.arange(nperseg)] * window
    psd = np.mean(np.abs(np.fft.rfft(segments, axis=1)) ** 2, axis=0) / (fs * np.sum(window ** 2))
    psd[1:-1 if nperseg % 2 == 0 else None] *= 2.0  # one-sided: all but DC (and Nyquist)
    return np.fft.rfftfreq(nperseg, 1.0 / fs), psd


def chattering_metrics(t: np.ndarray, u: np.ndarray, sigma: np.ndarray,
                       steady_fraction: float = STEADY_FRACTION, hf_cutoff_hz: float = HF_CUTOFF_HZ) -> dict:
    """The chattering metrics of the table above from uniformly sampled
    series t (s), u (N) and σ (m/s), over the last ``steady_fraction`` of t."""
    t, u, sigma = (np.asarray(a, dtype=float) for a in (t, u, sigma))
    out = dict.fromkeys(CHATTER_KEYS)
    if len(t) < 16 or not (np.all(np.isfinite(u)) and np.all(np.isfinite(sigma))):
        return out
    start = t[0] + (1.0 - steady_fraction) * (t[-1] - t[0])
    w = t >= start - 1e-12
    ts, us, ss = t[w], u[w], sigma[w]
    if len(ts) < 16:
        return out
    dt = float(np.median(np.diff(ts)))
    fs = 1.0 / dt
    span = ts[-1] - ts[0] + dt
    out["chatter_sample_hz"] = fs
    out["sigma_ss"] = float(np.max(np.abs(ss)))
    out["dsigma_ss"] = float(np.max(np.abs(np.diff(ss)))) / dt
    signs = np.sign(ss)
    signs = signs[signs != 0]
    out["sigma_crossings_per_s"] = float(np.count_nonzero(signs[1:] != signs[:-1]) / span)
    centred = us - us.mean()
    if not np.any(centred):
        out.update(chatter_freq_hz=0.0, chatter_amp_N=0.0, hf_power_fraction=0.0)
        return out
    line = spectral_line(centred, fs)
    out["chatter_freq_hz"], out["chatter_amp_N"] = line["peak_hz"], line["amplitude"]
    f, psd = line["f"], line["psd"]
    total = float(np.sum(psd[1:]))
    out["hf_power_fraction"] = float(np.sum(psd[f > hf_cutoff_hz]) / total) if total > 0 else 0.0
    return out


def spectral_line(centred: np.ndarray, fs: float, nperseg: int = 1024) -> dict:
    """The strongest line of a centred signal's Welch spectrum: ``peak_hz``
    (its bin), ``centroid_hz`` (the power-weighted mean frequency of its
    main lobe, finer than a bin), ``amplitude`` (of the sine with the lobe's
    power), and the spectrum itself (``f``, ``psd``)."""
    f, psd = welch_psd(centred, fs, nperseg=min(len(centred), nperseg))
    df = f[1] - f[0]
    peak = int(np.argmax(psd[1:])) + 1  # not the DC bin
    lobe = slice(max(1, peak - 3), peak + 4)
    power = float(np.sum(psd[lobe]))
    centroid = float(np.sum(f[lobe] * psd[lobe]) / power) if power > 0 else float(f[peak])
    return {"peak_hz": float(f[peak]), "centroid_hz": centroid,
            "amplitude": float(np.sqrt(2.0 * power * df)), "f": f, "psd": psd}


def log_chattering(log: np.ndarray, status: str) -> dict:
    """:func:`chattering_metrics` of a run's log rows (``kernels.L_*``): u_avg
    (the period's command when every period is logged) and σ; nulls for a
    run that did not stay up or logged too little."""
    if status != "ok" or log is None or len(log) < 16:
        return dict.fromkeys(CHATTER_KEYS)
    return chattering_metrics(log[:, kernels.L_T], log[:, kernels.L_UAVG], log[:, kernels.L_SIGMA])


class MetricsAccumulator:
    """The accumulator array plus the limits that end a run.

    dt: integration step (s); settle_band: |θ| band for the settling time (rad); theta_limit: |θ| past
    which the pendulum has fallen (rad); y_limit: track half-length (m).
    """

    def __init__(self, dt: float, settle_band: float = 0.005, theta_limit: float = math.pi / 2,
                 y_limit: float = math.inf):
        self.dt = float(dt)
        self.acc = np.zeros(kernels.N_ACC)
        self.settle_band = float(settle_band)
        self.theta_limit = float(theta_limit)
        self.y_limit = float(y_limit)

    def summary(self, status_code: int, u_ref: float, reason: str | None = None) -> dict:
        """The metrics dict (keys in the module table)."""
        a = self.acc
        t_end = float(a[kernels.A_K]) * self.dt
        status = STATUS_NAMES[status_code] if reason is None else "aborted"
        ended_early = status_code in (kernels.ST_FELL, kernels.ST_DIVERGED, kernels.ST_HIT_GROUND)
        finite = status_code != kernels.ST_DIVERGED
        settled = status == "ok" and a[kernels.A_K_UNSETTLED] < a[kernels.A_K]

        def value(idx):
            v = float(a[idx])
            return v if (finite and math.isfinite(v)) else None

        energy = value(kernels.A_ENERGY)
        out = {
            "status": status,
            "duration_s": t_end,
            "ise": value(kernels.A_ISE_THETA),
            "iae": value(kernels.A_IAE_THETA),
            "ise_y": value(kernels.A_ISE_Y),
            "iae_y": value(kernels.A_IAE_Y),
            "energy": energy,
            "energy_normalized": None if energy is None else energy / (u_ref * u_ref),
            "energy_normalization": f"u / u_ref with u_ref = M_design * g = {u_ref:.6g} N",
            "u_ref_N": u_ref,
            "settling_time_s": float(a[kernels.A_K_UNSETTLED]) * self.dt if settled else None,
            "chattering": (float(a[kernels.A_TV_U]) / t_end) if (finite and t_end > 0) else None,
            "u_peak": value(kernels.A_U_PEAK),
            "fell_at_s": t_end if ended_early else None,
        }
        if reason is not None or status_code in END_REASONS:
            out["abort_reason"] = reason or END_REASONS[status_code]
        return out
