"""The chattering metrics (cpsmc.core.metrics.chattering_metrics) on signals whose
answer is known: a pure sine, two sines, a relay's square-wave limit cycle."""

import math

import numpy as np
from numpy.testing import assert_allclose

from cpsmc.core.metrics import chattering_metrics, welch_psd

FS = 1000.0  # Hz


def series(duration=10.0):
    return np.arange(0.0, duration, 1.0 / FS)


def test_a_pure_sine_gives_its_frequency_and_amplitude():
    t = series()
    for f0, amp in ((12.5, 3.0), (137.0, 0.4)):
        u = 1.7 + amp * np.sin(2 * math.pi * f0 * t + 0.3)  # an offset the spectrum ignores
        sigma = 0.01 * np.sin(2 * math.pi * f0 * t)
        m = chattering_metrics(t, u, sigma)
        assert abs(m["chatter_freq_hz"] - f0) <= FS / 1024  # within one frequency bin
        assert_allclose(m["chatter_amp_N"], amp, rtol=0.03)
        assert_allclose(m["sigma_ss"], 0.01, rtol=1e-3)
        # max |Δσ/Δt| of a sampled sine: a · 2 sin(ω dt / 2) / dt (→ a ω as dt → 0)
        w = 2 * math.pi * f0
        assert_allclose(m["dsigma_ss"], 0.01 * 2 * math.sin(w / FS / 2) * FS, rtol=0.01)
        assert_allclose(m["sigma_crossings_per_s"], 2 * f0, rtol=0.02)
        assert_allclose(m["chatter_sample_hz"], FS)


def test_high_frequency_fraction_is_the_share_of_variance_above_the_cutoff():
    t = series()
    a, b = 2.0, 0.5
    u = a * np.sin(2 * math.pi * 5 * t) + b * np.sin(2 * math.pi * 200 * t)
    m = chattering_metrics(t, u, np.sin(t))
    assert_allclose(m["hf_power_fraction"], b * b / (a * a + b * b), atol=0.01)
    assert m["chatter_freq_hz"] < 10


def test_a_relay_limit_cycle_gives_its_fundamental():
    # A relay (±h) around an integrator and two lags 1/(s (τs+1)²) oscillates
    # where the plant's phase is -180°, ω = 1/τ (the describing function's
    # prediction); the relay's output is a square wave, fundamental 4h/π.
    h, tau, dt = 2.0, 0.01, 1e-5
    x = np.array([0.01, 0.0, 0.0])  # integrator, two lag states
    us, ts, sig = [], [], []
    for k in range(int(4.0 / dt)):
        u = -h * math.copysign(1.0, x[0])
        x[2] += dt * (u - x[2]) / tau
        x[1] += dt * (x[2] - x[1]) / tau
        x[0] += dt * x[1]
        if k % 100 == 0:  # logged at 1 kHz
            ts.append(k * dt)
            us.append(u)
            sig.append(x[0])
    m = chattering_metrics(np.array(ts), np.array(us), np.array(sig))
    f = m["chatter_freq_hz"]
    assert_allclose(f, 1 / (2 * math.pi * tau), rtol=0.1)
    assert_allclose(m["chatter_amp_N"], 4 * h / math.pi, rtol=0.05)
    assert_allclose(m["sigma_crossings_per_s"], 2 * f, rtol=0.1)


def test_a_constant_command_does_not_chatter_and_bad_input_gives_nulls():
    t = series(2.0)
    m = chattering_metrics(t, np.full_like(t, 3.0), np.zeros_like(t))
    assert m["chatter_amp_N"] == 0.0 and m["hf_power_fraction"] == 0.0 and m["sigma_ss"] == 0.0
    assert all(v is None for v in chattering_metrics(t[:5], t[:5], t[:5]).values())
    assert all(v is None for v in chattering_metrics(t, np.full_like(t, np.nan), t).values())


def test_our_welch_spectrum_is_scipys():
    from scipy.signal import welch

    rng = np.random.default_rng(3)
    for n, nperseg in ((5000, 1024), (1023, 1023), (3001, 257), (64, 16)):
        x = rng.standard_normal(n)
        x -= x.mean()
        f_ref, psd_ref = welch(x, fs=200.0, window="hann", nperseg=nperseg, detrend=False)
        f, psd = welch_psd(x, 200.0, nperseg)
        assert_allclose(f, f_ref, rtol=1e-12)
        assert_allclose(psd, psd_ref, rtol=1e-10, atol=1e-15)
