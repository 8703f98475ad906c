"""FDNE fit quality (reference) and an independent cross-check by vector fitting (scikit-rf, test oracle only)."""
import warnings

import numpy as np
import pytest

from hil.reduce.fdne import fit_errors, min_passivity_eig
from tests.conftest import require_oracle


@pytest.mark.reference
def test_kundur_fdne_fit_targets(kundur_built):
    """Issue 4: |Y| within 1 % at 60 Hz, RMS relative error <= 5 % over 5 Hz - 2 kHz, stable, passive (one port)."""
    _, eq, ex = kundur_built
    ft = ex["fits"][0]
    pe = ex["passive"]
    y60 = pe.admittance([60.0])[0, 0, 0]
    assert abs(abs(ft.response([60.0])[0, 0, 0]) - abs(y60)) / abs(y60) <= 0.01
    f = np.logspace(np.log10(5), np.log10(2000), 300)
    _, rms = fit_errors(ft.response(f), pe.admittance(f))
    assert rms <= 0.05
    assert np.max(np.abs(np.roots(np.r_[1.0, ft.a]))) < 1.0
    assert min_passivity_eig(ft.a, ft.b, ft.dt_s, 40000)[0] >= 0.0
    assert ft.b.shape == (ft.a.size + 1, 1, 1) and abs(ft.b[0, 0, 0]) > 0   # direct term used


def _vf_model(f, Y):
    skrf = require_oracle("skrf")
    from skrf.vectorFitting import VectorFitting
    nw = skrf.Network(frequency=skrf.Frequency.from_f(f, unit="hz"), y=Y, z0=1.0)
    vf = VectorFitting(nw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vf.vector_fit(n_poles_real=2, n_poles_cmplx=8, init_pole_spacing="log", parameter_type="y",
                      fit_constant=True, fit_proportional=False)
    return vf


@pytest.mark.reference
def test_kundur_fdne_agrees_with_vector_fitting(kundur_built):
    """Independent method on the same exact response: a continuous-domain vector fit (scikit-rf, 18 poles) of the
    exact admittance over 2 Hz - 3 kHz reproduces it within 2 % RMS in band; the RLS-identified discrete FDNE and
    the vector-fitted model agree within 5 % RMS over 5 Hz - 2 kHz and within 1 % at 60 Hz."""
    _, eq, ex = kundur_built
    pe = ex["passive"]
    ft = ex["fits"][0]
    f = np.logspace(np.log10(2), np.log10(3000), 400)
    vf = _vf_model(f, pe.admittance(f))
    fb = np.logspace(np.log10(5), np.log10(2000), 300)
    y_vf = vf.get_model_response(0, 0, freqs=fb)[:, None, None]
    _, rms_vf = fit_errors(y_vf, pe.admittance(fb))
    assert rms_vf <= 0.02
    _, rms_cross = fit_errors(ft.response(fb), y_vf)
    assert rms_cross <= 0.05
    y60_vf = vf.get_model_response(0, 0, freqs=np.array([60.0]))[0]
    assert abs(ft.response([60.0])[0, 0, 0] - y60_vf) / abs(y60_vf) <= 0.01
