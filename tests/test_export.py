"""`cddopt export`: the discrete 2-DOF PID against python-control's sampling of the same
continuous law, the frozen L/S/T against python-control's loop, and the files."""

from __future__ import annotations

import csv
import json
import math

import _smoke_report
import control
import numpy as np
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.export import PidLaw, continuous_tf, discrete_tf, frozen_lst, gain_schedule

runner = CliRunner()
#: the paper run's r = 12 mm LTI gains, a 1 kHz derivative corner, b = 1, c = 0; and a
#: law with every weight fractional
LAWS = [PidLaw(6.85e5, 1.9e7, 1.4e4, 2 * math.pi * 1000.0, 1.0, 0.0),
        PidLaw(2.0e5, 3.0e5, 8.0e2, 2 * math.pi * 300.0, 0.4, 0.7)]


@pytest.mark.parametrize("law", LAWS)
@pytest.mark.parametrize("method, pc_method", [("tustin", "tustin"), ("zoh", "zoh")])
@pytest.mark.parametrize("path", ["r", "y"])
@pytest.mark.parametrize("T", [1e-4, 5e-4])
def test_discrete_law_is_python_controls_c2d_of_the_continuous_law(law, method, pc_method,
                                                                   path, T):
    num_s, den_s = continuous_tf(law, path)
    ref = control.sample_system(control.tf(num_s, den_s), T, method=pc_method)
    num, den = discrete_tf(law, path, T, method)
    z = np.exp(1j * 2 * np.pi * np.logspace(0, math.log10(0.45 / T), 50) * T)
    ours = np.polyval(num, z) / np.polyval(den, z)  # z^-1 coefficients, degree 2: same values
    theirs = ref(z)
    # python-control's ZOH goes tf -> ss -> expm -> tf: ~1e-8 relative round-off near the
    # integrator's pole z = 1; a wrong term (T/2 for T, a missing weight) is O(1)
    rtol = 1e-6
    np.testing.assert_allclose(ours, theirs, rtol=rtol)
    # and the coefficients themselves (monic denominators)
    rn, rd = (np.atleast_1d(np.squeeze(x)) for x in (ref.num[0][0], ref.den[0][0]))
    rn, rd = np.pad(rn, (len(rd) - len(rn), 0)) / rd[0], rd / rd[0]
    np.testing.assert_allclose(den, rd, rtol=rtol, atol=1e-12)
    np.testing.assert_allclose(num, rn, rtol=rtol, atol=rtol * np.max(np.abs(rn)))


def test_continuous_law_is_the_sum_of_its_terms():
    law = LAWS[1]
    s = 2j * math.pi * np.array([0.3, 10.0, 400.0])
    d = s / (1 + s / law.derivative_omega)
    for path, (wp, wd) in (("r", (law.b, law.c)), ("y", (1.0, 1.0))):
        num, den = continuous_tf(law, path)
        expect = wp * law.kp + law.ki / s + wd * law.kd * d
        np.testing.assert_allclose(np.polyval(num, s) / np.polyval(den, s), expect, rtol=1e-12)


def test_frozen_lst_is_python_controls_loop(tmp_path):
    from cddopt.closed_loop import ClosedLoopModel
    from cddopt.study.figures import loop_transfer
    from cddopt.study.physics import frame_params
    from cddopt.study.results import study_of_results
    from cddopt.study.serialize import lpv_from_payload

    results = _smoke_report.smoke_results()
    lpv = lpv_from_payload(results["models"]["r0.012"]["lpv"])
    frame = frame_params(study_of_results(results))
    law = PidLaw(1e5, 6e5, 2.3e3, 2 * math.pi * 1000.0)
    f = np.logspace(0, 3, 40)
    ours = frozen_lst(ClosedLoopModel(lpv, frame).plant_to_encoder(0.43), law, f)
    L = loop_transfer(lpv, frame, 0.43, [law.kp, law.ki, law.kd], "lti", law.derivative_omega)
    ref = np.squeeze(control.frequency_response(L, 2 * np.pi * f).complex)
    np.testing.assert_allclose(ours["L"], ref, rtol=1e-7)
    np.testing.assert_allclose(ours["S"] + ours["T"], 1.0, atol=1e-12)


def test_schedule_is_k0_plus_l_k1():
    g = np.array([1.0, 10.0, 2.0, 20.0, 3.0, 30.0])
    np.testing.assert_allclose(gain_schedule(g, [0.5]).ravel(), [6.0, 12.0, 18.0])


def test_cli_export_json_and_csv(tmp_path):
    run = _smoke_report.smoke_run_dir()
    res = runner.invoke(app, ["export", str(run), "r0.012/lpv_opt", "--sample-period",
                              "2e-4", "--method", "zoh"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.stdout)
    assert out["discrete_method"] == "zoh" and out["sample_period"] == 2e-4
    assert out["units"]["KP"] == "N/m" and len(out["at"]) == 3  # grid min, middle, max
    sched = out["schedule"]
    assert sched["length"][0] == 0.33 and sched["length"][-1] == 0.53
    res = runner.invoke(app, ["export", str(run), "r0.012/lti_sweep", "--format", "csv",
                              "--out", str(tmp_path)])
    assert res.exit_code == 0, res.output
    rows = list(csv.DictReader((tmp_path / "schedule.csv").open()))
    assert len({r["kp_N_per_m"] for r in rows}) == 1  # an LTI design: one K at every l
    lst = list(csv.DictReader((tmp_path / "lst.csv").open()))
    assert {"L_mag", "S_mag", "T_phase_deg"} <= set(lst[0]) and len(lst) == 3 * 400
    gains = {r["name"]: r for r in csv.DictReader((tmp_path / "gains.csv").open())}
    assert gains["sample_period"]["form"] == "tustin" and gains["KP@l=0.33"]["unit"] == "N/m"


@pytest.mark.parametrize("args, message", [
    (["r0.012/nope"], "not in this run"),
    (["r0.012/lti_sweep", "--format", "xml"], "--format"),
    (["r0.012/lti_sweep", "--method", "foh"], "--method"),
    (["r0.012/lti_sweep", "--sample-period", "0"], "--sample-period"),
])
def test_cli_export_bad_input_exit_2(args, message):
    res = runner.invoke(app, ["export", str(_smoke_report.smoke_run_dir()), *args])
    assert res.exit_code == 2 and message in res.stderr
