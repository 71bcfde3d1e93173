"""Known answers of the Eq. 16 input design and the TRAIN / OOD presets."""

import dataclasses

import numpy as np
import pytest

from anchortools.data.inputs import (
    OOD,
    P2_PEAK,
    TRAIN,
    U_MAX,
    WaveformDistribution,
    WaveformParams,
    command,
    lowpass,
    p1,
    p2,
    p3,
    ramp,
    sample_constant_inputs,
    saturate,
    waveform,
)

DT = 0.03


def test_p3_is_an_exact_triangle_wave():
    tau = np.linspace(-2, 3, 100001)
    # Piecewise-linear triangle: 0 at tau = 0, +1 at 1/4, -1 at 3/4, slope +-4.
    triangle = 4 * np.abs(np.mod(tau - 0.25, 1.0) - 0.5) - 1
    # arcsin is ill-conditioned at +-1, where rounding in sin gives errors of order sqrt(eps).
    np.testing.assert_allclose(p3(tau), triangle, atol=3e-8)
    assert p3(0.25) == pytest.approx(1.0, abs=1e-12) and p3(0.75) == pytest.approx(-1.0, abs=1e-12)
    assert p3(0.125) == pytest.approx(0.5, abs=1e-14)


def test_p1_p2_values_and_p2_peak():
    assert p1(0.25) == pytest.approx(1.0)
    assert p2(0.125) == pytest.approx(np.sqrt(0.5) + 0.4)
    tau = np.linspace(0, 1, 400001)
    assert np.max(np.abs(p2(tau))) == pytest.approx(P2_PEAK, abs=1e-7)
    c = (-1 + np.sqrt(6.12)) / 3.2  # cos(2 pi tau*) at the peak
    assert P2_PEAK == pytest.approx(np.sqrt(1 - c**2) * (1 + 0.8 * c), abs=1e-7)
    assert waveform(2, 0.3) == p2(0.3)
    with pytest.raises(ValueError, match="waveform index"):
        waveform(4, 0.0)


def test_ramp_values():
    np.testing.assert_allclose(ramp([-1.0, 0.0, 0.1, 0.25, 0.5, 2.0]), [0, 0, 0.2, 0.5, 1, 1])
    np.testing.assert_allclose(ramp([0.0, 1.0], t_ramp=0.0), [1, 1])
    with pytest.raises(ValueError):
        ramp([0.0], t_ramp=-1)


def test_command_is_ramped_waveform():
    t = np.arange(100) * DT
    a, f, phi, m = [0.01, 0.02, 0.005], [0.5, 1.0, 2.0], [0.1, 0.0, 0.7], [1, 2, 3]
    u = command(t, a, f, phi, m, t_ramp=0.5)
    assert u.shape == (100, 3)
    for i in range(3):
        expect = np.minimum(1, t / 0.5) * a[i] * waveform(m[i], f[i] * t + phi[i])
        np.testing.assert_allclose(u[:, i], expect, atol=1e-15)
    np.testing.assert_array_equal(u[0], 0.0)
    with pytest.raises(ValueError, match="equal length"):
        command(t, [1, 2], [1], [0], [1])


def test_lowpass_step_response_is_exact():
    tau_f = 0.08
    k = np.arange(200)
    y = lowpass(np.ones((200, 2)), DT, tau_f)
    expect = 1 - np.exp(-k * DT / tau_f)
    np.testing.assert_allclose(y[:, 0], expect, rtol=0, atol=1e-14)
    np.testing.assert_allclose(y[:, 1], expect, rtol=0, atol=1e-14)
    # Starting from a non-zero state, and linearity.
    y0 = lowpass(np.zeros(50), DT, tau_f, y0=2.0)
    np.testing.assert_allclose(y0, 2 * np.exp(-np.arange(50) * DT / tau_f), atol=1e-14)
    with pytest.raises(ValueError):
        lowpass(np.ones(3), DT, 0.0)


def test_lowpass_sine_gain_matches_discrete_transfer_function():
    tau_f, f = 0.08, 1.6
    t = np.arange(4000) * DT
    y = lowpass(np.sin(2 * np.pi * f * t), DT, tau_f)
    a = np.exp(-DT / tau_f)
    gain = abs((1 - a) / (np.exp(1j * 2 * np.pi * f * DT) - a))
    assert np.max(np.abs(y[2000:])) == pytest.approx(gain, rel=2e-3)
    assert gain == pytest.approx(0.782, abs=1e-3)  # the figure quoted in the OOD docstring


def test_saturation_bounds():
    u = np.linspace(-1, 1, 11)
    s = saturate(u, 0.025)
    assert s.min() == -0.025 and s.max() == 0.025
    np.testing.assert_array_equal(s[4:7], u[4:7].clip(-0.025, 0.025))
    big = dataclasses.replace(OOD, amplitude=(0.05, 0.06))
    rng = np.random.default_rng(0)
    u, _ = big.sample_inputs(rng, 200, DT)
    assert np.max(np.abs(u)) == U_MAX  # clipped exactly at the limit
    with pytest.raises(ValueError):
        saturate(u, 0.0)


@pytest.mark.parametrize("dist", [TRAIN, OOD])
def test_presets_stay_inside_saturation_without_clipping(dist):
    unclipped = dataclasses.replace(dist, u_max=1.0)
    for s in range(200):
        u, _ = unclipped.sample_inputs(np.random.default_rng(s), 200, DT)
        assert np.max(np.abs(u)) < U_MAX
        clipped, _ = dist.sample_inputs(np.random.default_rng(s), 200, DT)
        np.testing.assert_array_equal(u, clipped)


def test_sampling_is_seeded_and_in_bounds():
    a = TRAIN.sample(np.random.default_rng(7))
    b = TRAIN.sample(np.random.default_rng(7))
    c = TRAIN.sample(np.random.default_rng(8))
    assert a == b and a != c
    for s in range(100):
        p = OOD.sample(np.random.default_rng(s))
        assert all(OOD.amplitude[0] <= v <= OOD.amplitude[1] for v in p.amplitude)
        assert all(OOD.frequency[0] <= v <= OOD.frequency[1] for v in p.frequency)
        assert all(0 <= v <= 1 for v in p.phase) and set(p.waveform) <= {1, 2, 3}
    assert WaveformParams.from_dict(a.to_dict()) == a
    assert WaveformDistribution.from_dict(OOD.to_dict()) == OOD


def _dominant_frequency(u, dt):
    spec = np.abs(np.fft.rfft(u - u.mean(axis=0), axis=0))
    freqs = np.fft.rfftfreq(u.shape[0], dt)
    return freqs[np.argmax(spec, axis=0)]


def test_ood_is_strictly_more_aggressive_than_train():
    # Disjoint parameter ranges.
    assert OOD.amplitude[0] > TRAIN.amplitude[1] and OOD.frequency[0] > TRAIN.frequency[1]
    # The amplitude shift survives the low-pass: smallest filtered OOD fundamental > largest train amplitude.
    a = np.exp(-DT / OOD.tau_f)
    gain_fmax = abs((1 - a) / (np.exp(2j * np.pi * OOD.frequency[1] * DT) - a))
    assert OOD.amplitude[0] * gain_fmax > TRAIN.amplitude[1]
    # Sampled signals: every OOD tendon's dominant frequency exceeds every training one, and the
    # amplitude statistics are larger.
    n, T = 150, 2000  # 60 s: frequency resolution 1/60 Hz
    stats = {}
    for name, dist in (("train", TRAIN), ("ood", OOD)):
        dom, rms, peak = [], [], []
        for s in range(n):
            u, _ = dist.sample_inputs(np.random.default_rng(1000 + s), T, DT)
            dom.append(_dominant_frequency(u[100:], DT))
            rms.append(np.sqrt(np.mean(u[100:] ** 2, axis=0)))
            peak.append(np.max(np.abs(u[100:]), axis=0))
        stats[name] = {k: np.concatenate(v) for k, v in (("dom", dom), ("rms", rms), ("peak", peak))}
    tr, ood = stats["train"], stats["ood"]
    assert ood["dom"].min() > tr["dom"].max()
    assert np.median(ood["rms"]) > 1.3 * np.median(tr["rms"])
    assert ood["rms"].mean() > tr["rms"].mean() and ood["peak"].mean() > tr["peak"].mean()
    assert np.percentile(ood["peak"], 10) > np.percentile(tr["peak"], 90)


def test_distribution_validation():
    with pytest.raises(ValueError, match="amplitude"):
        WaveformDistribution(amplitude=(0.0, 0.01), frequency=(0.1, 1))
    with pytest.raises(ValueError, match="frequency"):
        WaveformDistribution(amplitude=(0.01, 0.02), frequency=(1.0, 0.5))
    with pytest.raises(ValueError, match="waveforms"):
        WaveformDistribution(amplitude=(0.01, 0.02), frequency=(0.1, 1), waveforms=(4,))
    with pytest.raises(ValueError, match="tau_f"):
        WaveformDistribution(amplitude=(0.01, 0.02), frequency=(0.1, 1), tau_f=0.0)


def test_ramp_and_rest_at_start_of_preset_commands():
    u, p = TRAIN.sample_inputs(np.random.default_rng(3), 200, DT)
    np.testing.assert_array_equal(u[0], 0.0)  # r(0) = 0 and the filter starts at rest
    assert u.shape == (200, 3) and len(p.amplitude) == 3


def test_constant_inputs_cover_the_box():
    rng = np.random.default_rng(0)
    u = sample_constant_inputs(rng, 4000)
    assert u.shape == (4000, 3)
    assert u.min() >= -U_MAX and u.max() <= U_MAX
    assert (u.min(axis=0) < -0.99 * U_MAX).all() and (u.max(axis=0) > 0.99 * U_MAX).all()
    np.testing.assert_allclose(u.mean(axis=0), 0, atol=0.002)
    np.testing.assert_array_equal(sample_constant_inputs(np.random.default_rng(0), 10), u[:10])
    with pytest.raises(ValueError):
        sample_constant_inputs(rng, 5, u_max=-1)
