"""The drive's filters and current loop against answers computed elsewhere: the notch's
analytic response, python-control's c2d (``sample_system``) for the discrete
realisations, and the LPV model's own poles for the notch schedule."""

from __future__ import annotations

import math

import control
import numpy as np
import pytest

from cddopt.drive import (
    Drive,
    LowPass,
    Notch,
    current_loop_section,
    current_loop_ss,
    delay_ss,
    discretise_section,
    filter_chain_ss,
    first_mode_hz,
    frequency_response,
    lowpass_section,
    notch_coefficients,
    notch_section,
    series,
)
from cddopt.errors import ParameterError

TS = 1.0 / 8000.0


@pytest.fixture(scope="module")
def paper_lpv():
    from cddopt.chain import build_lpv, length_grid, reduced_models
    from cddopt.lpv import Basis

    return build_lpv(reduced_models(0.012, length_grid(8), n_elements=40),
                     Basis.parse("power:-2"))
FREQ = np.geomspace(1.0, 3900.0, 400)


def _ctrl(ss):
    n = ss.A.shape[0]
    return control.ss(ss.A, ss.B.reshape(n, 1), ss.C.reshape(1, n), [[ss.D]],
                      *(() if ss.dt is None else (ss.dt,)))


def _resp(sys, freq_hz):
    return np.asarray(sys(np.exp(2j * math.pi * freq_hz * sys.dt) if sys.dt else
                          2j * math.pi * freq_hz)).ravel()


def test_notch_matches_its_analytic_form():
    n = Notch(freq_hz=50.0, depth_db=26.0, width_damping=0.15)
    w0 = 2 * math.pi * 50.0
    zz = 0.15 * 10 ** (-26.0 / 20)
    s = 2j * math.pi * FREQ
    analytic = (s**2 + 2 * zz * w0 * s + w0**2) / (s**2 + 2 * 0.15 * w0 * s + w0**2)
    ss = filter_chain_ss(Drive(notches=(n,)))
    np.testing.assert_allclose(frequency_response(ss, FREQ), analytic, rtol=1e-9, atol=1e-12)
    np.testing.assert_allclose(notch_section(n).response(FREQ), analytic, rtol=1e-12)
    # centre: −depth_db; the −3 dB band of a deep notch is f_n (sqrt(1 + ζ²) ± ζ)
    assert 20 * np.log10(abs(notch_section(n).response(50.0))) == pytest.approx(-26.0)
    deep = notch_section(Notch(freq_hz=50.0, depth_db=200.0, width_damping=0.15))
    for edge in (math.sqrt(1 + 0.15**2) + 0.15, math.sqrt(1 + 0.15**2) - 0.15):
        assert abs(deep.response(50.0 * edge)) == pytest.approx(1 / math.sqrt(2), rel=1e-9)


@pytest.mark.parametrize("method", ["zoh", "tustin"])
@pytest.mark.parametrize("section", [
    lowpass_section(LowPass(freq_hz=900.0, damping=0.5)),
    notch_section(Notch(freq_hz=62.0, depth_db=20.0, width_damping=0.2)),
    current_loop_section(Drive(current_loop_bandwidth_hz=1500.0, current_loop_order=1)),
    current_loop_section(Drive(current_loop_bandwidth_hz=1500.0, current_loop_order=2)),
], ids=["lowpass", "notch", "current1", "current2"])
def test_discrete_sections_match_control_c2d(section, method):
    sysc = control.tf(list(section.num), list(section.den))
    kw = {"prewarp_frequency": section.prewarp_omega} if method == "tustin" else {}
    sysd = control.sample_system(sysc, TS, method=method, **kw)
    ours = frequency_response(discretise_section(section, TS, method), FREQ)
    np.testing.assert_allclose(ours, _resp(sysd, FREQ), rtol=1e-8, atol=1e-10)
    # the same poles (python-control's own realisation)
    np.testing.assert_allclose(np.sort_complex(np.linalg.eigvals(
        discretise_section(section, TS, method).A)), np.sort_complex(sysd.poles()),
        rtol=1e-9)


def test_tustin_prewarp_keeps_the_notch_centre_exact():
    n = Notch(freq_hz=1200.0, depth_db=30.0, width_damping=0.1)
    ss = filter_chain_ss(Drive(sample_period=TS, notches=(n,)))
    assert ss.dt == TS
    assert 20 * np.log10(abs(frequency_response(ss, 1200.0)[0])) == pytest.approx(-30.0,
                                                                                   abs=1e-9)
    # vectorised coefficients (a scheduled notch along a trajectory) = the one-off ones
    b, a = notch_coefficients(n, np.array([1200.0, 600.0]), TS)
    ref = discretise_section(notch_section(n), TS, "tustin")
    s2 = discretise_section(notch_section(Notch(freq_hz=600.0, depth_db=30.0,
                                                width_damping=0.1)), TS)
    for k, ss_k in enumerate((ref, s2)):
        z = np.exp(2j * math.pi * FREQ * TS)
        h = np.polyval(b[k], z) / np.polyval(a[k], z)
        np.testing.assert_allclose(h, frequency_response(ss_k, FREQ), rtol=1e-9)


def test_filter_chain_is_the_product_of_its_sections_and_c2d():
    d = Drive(sample_period=TS, lowpass=LowPass(freq_hz=800.0),
              notches=(Notch(freq_hz=45.0), Notch(freq_hz=135.0, depth_db=12.0)))
    secs = [lowpass_section(d.lowpass)] + [notch_section(n) for n in d.notches]
    cont = np.prod([s.response(FREQ) for s in secs], axis=0)
    np.testing.assert_allclose(frequency_response(filter_chain_ss(d, discrete=False), FREQ),
                               cont, rtol=1e-8)
    ref = 1
    for s in secs:
        ref = ref * control.sample_system(control.tf(list(s.num), list(s.den)), TS,
                                          "tustin", prewarp_frequency=s.prewarp_omega)
    np.testing.assert_allclose(frequency_response(filter_chain_ss(d), FREQ), _resp(ref, FREQ),
                               rtol=1e-7)


def test_current_loop_bandwidth_is_its_minus_3db_frequency_and_zoh_matches_c2d():
    for order in (1, 2):
        d = Drive(sample_period=TS, current_loop_bandwidth_hz=1000.0, current_loop_order=order)
        assert abs(frequency_response(current_loop_ss(d), 1000.0)[0]) == pytest.approx(
            1 / math.sqrt(2), rel=1e-12)
        c = current_loop_ss(d)
        sysd = control.sample_system(_ctrl(c), TS, "zoh")
        np.testing.assert_allclose(frequency_response(current_loop_ss(d, discrete=True), FREQ),
                                   _resp(sysd, FREQ), rtol=1e-9)
    ideal = current_loop_ss(Drive())
    assert ideal.A.shape == (0, 0) and ideal.D == 1.0


def test_delay_is_z_to_the_minus_d():
    for dsamp in (0, 1, 3):
        h = frequency_response(delay_ss(dsamp, TS), FREQ)
        np.testing.assert_allclose(h, np.exp(-2j * math.pi * FREQ * TS * dsamp), rtol=1e-12)
    chained = series(delay_ss(2, TS), discretise_section(lowpass_section(LowPass(500.0)), TS))
    ref = control.sample_system(control.tf(*[list(x) for x in (
        lowpass_section(LowPass(500.0)).num, lowpass_section(LowPass(500.0)).den)]), TS,
        "tustin", prewarp_frequency=2 * math.pi * 500.0) * control.tf([1], [1, 0, 0], TS)
    np.testing.assert_allclose(frequency_response(chained, FREQ), _resp(ref, FREQ), rtol=1e-8)


def test_scheduled_notch_follows_the_lpv_first_mode(paper_lpv):
    lengths = np.linspace(0.33, 0.53, 5)
    f1 = first_mode_hz(paper_lpv, lengths)
    for l, f in zip(lengths, f1, strict=True):
        poles = paper_lpv.am.pole_zero_gain(float(l)).poles
        flex = poles[np.abs(poles.imag) > 0]
        assert f == pytest.approx(np.min(np.abs(flex)) / (2 * math.pi), rel=1e-9)
    assert np.all(np.diff(f1) < 0)  # the beam grows: the mode falls (34–73 Hz, docs/model.md)
    assert 30.0 < f1[-1] < 40.0 and 65.0 < f1[0] < 80.0
    n = Notch(scheduled=True)
    sec = notch_section(n, f1[0])
    assert abs(sec.response(f1[0])) == pytest.approx(10 ** (-20 / 20))


@pytest.mark.parametrize("kwargs, field", [
    ({"sample_period": 0.0}, "sample_period"),
    ({"delay_samples": -1}, "delay_samples"),
    ({"delay_samples": 1.5}, "delay_samples"),
    ({"current_loop_bandwidth_hz": -5.0}, "current_loop_bandwidth_hz"),
    ({"current_loop_order": 3}, "current_loop_order"),
    ({"noise_std_m": -1e-6}, "noise_std_m"),
    ({"sample_period": 1e-3, "notches": (Notch(freq_hz=600.0),)}, "Nyquist"),
])
def test_bad_drive_names_the_field(kwargs, field):
    with pytest.raises(ParameterError, match=field):
        Drive(**kwargs)


def test_bad_notch_names_the_field():
    with pytest.raises(ParameterError, match="freq_hz"):
        Notch()
    with pytest.raises(ParameterError, match="scheduled"):
        Notch(freq_hz=50.0, scheduled=True)
    with pytest.raises(ParameterError, match="width_damping"):
        Notch(freq_hz=50.0, width_damping=2.0)
    with pytest.raises(ParameterError, match="first_mode_hz"):
        notch_section(Notch(scheduled=True))
