"""IEEE 39 with the study area at the wind-farm PCCs (boundary buses 17 and 26: two ports)."""
import numpy as np
import pytest

from hil.reduce.fdne import fit_errors, min_passivity_eig, model_poles
from hil.reduce.tsa_equivalent import TsaEquivalent
from tests.conftest import require_oracle

from .test_validation import _full_boundary_current


@pytest.mark.reference
def test_ieee39_decomposition_two_ports(ieee39_built):
    """Y_fdne(60 Hz) V_b + I_N equals the full network's boundary currents at the power-flow point (0.5 %), per port."""
    cfg, eq, ex = ieee39_built
    assert eq.boundary == [17, 26]
    te = TsaEquivalent(eq)
    V = dict(zip(ex["pf"].bus_ids, ex["pf"].v))
    vb = np.array([V[b] for b in eq.boundary])
    for _ in range(20):
        r = te.advance(vb, 0.01)
    i_full = _full_boundary_current(ex["case"], ex["pf"], ex["partition"])
    y60 = eq.fdnes[0].response([eq.f_hz])[0]
    total = y60 @ vb + np.array([r.i_norton_pu[b] for b in eq.boundary])
    assert np.max(np.abs(total - i_full) / np.abs(i_full)) < 5e-3
    assert max(abs(w - 1.0) for w in r.speed_pu.values()) < 1e-6


@pytest.mark.reference
def test_ieee39_fdne_stable_passive_and_60hz(ieee39_built):
    """Two-port FDNE (parallel form): |Y| within 1 % at 60 Hz (matrix 2-norm relative error), every section's poles
    inside the unit circle, passive on the unit circle (40 000 points plus refinement)."""
    _, eq, ex = ieee39_built
    ft = ex["fits"][0]
    assert ft.a.ndim == 2 and ft.b.shape == (ft.a.shape[0], ft.a.shape[1] + 1, 2, 2)
    y60 = ex["passive"].admittance([60.0])
    r, _ = fit_errors(ft.response([60.0]), y60)
    assert r[0] <= 0.01
    assert np.max(np.abs(model_poles(ft.a))) < 1.0
    assert min_passivity_eig(ft.a, ft.b, ft.dt_s, 40000)[0] >= 0.0


@pytest.mark.reference
def test_ieee39_fdne_band_target(ieee39_built):
    """Issue 4: RMS relative error <= 5 % from 5 Hz to 2 kHz against the exact distributed-line admittance
    (300 log-spaced points, independent of the 200 used during the fit); measured 1.0 % with 62 poles."""
    _, eq, ex = ieee39_built
    ft = ex["fits"][0]
    f = np.logspace(np.log10(5), np.log10(2000), 300)
    _, rms = fit_errors(ft.response(f), ex["passive"].admittance(f))
    assert rms <= 0.05
    assert ft.order == 62


@pytest.mark.reference
def test_ieee39_fdne_agrees_with_vector_fitting(ieee39_built):
    """Independent method on the same exact response: scikit-rf's continuous-domain vector fit (62 poles) of the
    two-port over 2 Hz - 3 kHz; the RLS-identified discrete FDNE and it agree within 5 % RMS over 5 Hz - 2 kHz."""
    skrf = require_oracle("skrf")
    import warnings
    from skrf.vectorFitting import VectorFitting
    _, eq, ex = ieee39_built
    pe, ft = ex["passive"], ex["fits"][0]
    f = np.logspace(np.log10(2), np.log10(3000), 800)
    nw = skrf.Network(frequency=skrf.Frequency.from_f(f, unit="hz"), y=pe.admittance(f), z0=1.0)
    vf = VectorFitting(nw)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vf.vector_fit(n_poles_real=2, n_poles_cmplx=30, init_pole_spacing="log", parameter_type="y",
                      fit_constant=True, fit_proportional=False)
    fb = np.logspace(np.log10(5), np.log10(2000), 300)
    y_vf = np.stack([[vf.get_model_response(i, j, freqs=fb) for j in range(2)] for i in range(2)]).transpose(2, 0, 1)
    assert fit_errors(y_vf, pe.admittance(fb))[1] <= 0.02
    assert fit_errors(ft.response(fb), y_vf)[1] <= 0.05


@pytest.mark.reference
def test_ieee39_direct_form_is_the_documented_shortfall(ieee39_built):
    """Why the parallel form: the paper's direct form (one polynomial denominator, same sweep, same RLS) at 48 poles
    stays above 10 % band RMS for this two-port (measured 16.5 % in session 1). Kept as a measured comparison: if
    it ever fits, the parallel form is no longer needed here."""
    import dataclasses
    from hil.reduce.fdne import FitOptions
    from hil.reduce.fit import identify
    cfg, eq, ex = ieee39_built
    o = {k: v for k, v in cfg.fdne_options.items() if k not in ("form", "vf_iters", "weight_hz", "vf_stride")}
    opts = dataclasses.replace(FitOptions(**o), order=48, form="direct", prefilter_hz=2.0, match_f0=False)
    ft = identify(ex["passive"].admittance, [17, 26], opts)
    f = np.logspace(np.log10(5), np.log10(2000), 300)
    _, rms = fit_errors(ft.response(f), ex["passive"].admittance(f))
    assert rms > 0.10


@pytest.mark.reference
def test_ieee39_fdne_in_the_emt_engine(ieee39_built):
    """The EMT engine evaluates the 62-pole two-port parallel-form FDNE (mutual terms, 36 sections per row): with
    loads at both boundary buses and Norton currents I_N, the 60 Hz state after 0.3 s matches the phasor solution
    (Y_fdne(60 Hz) + Y_load) V = -I_N within 0.5 %, and a hot swap to the same model changes nothing visible
    (0.1 %). Source: phasor nodal solution; hil.emt StudyArea."""
    from hil.emt.study_area import StudyArea
    _, eq, ex = ieee39_built
    fd = eq.fdnes[0]
    Y = fd.response([60.0])[0]
    i_n = np.array([-Y[0, 0] * 1.0 - Y[0, 1] * 0.98 * np.exp(-0.1j), -Y[1, 0] - Y[1, 1] * 0.98 * np.exp(-0.1j)])
    rows = []
    for p, bus in enumerate(fd.ports):
        c = fd.emt_port_coeffs(bus)
        c["b_mutual"] = {f"B{q}": v for q, v in c["b_mutual"].items()}
        c["b0_mutual"] = {f"B{q}": v for q, v in c["b0_mutual"].items()}
        rows.append({"name": f"B{bus}", "kv": 345.0, "equivalent": "fdne", "fdne": c,
                     "i_norton_pu": [i_n[p].real, i_n[p].imag]})
    cfg = {"initialise": "flat", "s_base_mva": 100.0, "boundaries": rows, "fdne_max_order": 2,
           "loads": [{"name": "L1", "bus": "B17", "p_mw": 300.0, "q_mvar": 100.0},
                     {"name": "L2", "bus": "B26", "p_mw": 150.0, "q_mvar": 50.0}]}
    yl = np.diag([3.0 - 1.0j, 1.5 - 0.5j])
    V = np.linalg.solve(Y + yl, -i_n)
    sa = StudyArea(cfg)
    assert sa.sim.maxs == fd.sections[0].shape[0]
    for k in range(300):
        m = sa.advance_exchange({})
    for p, bus in enumerate(fd.ports):
        assert abs(m["boundaries"][f"B{bus}"]["v_pu"] - V[p]) / abs(V[p]) < 5e-3
    for bus in fd.ports:
        sa.set_fdne(f"B{bus}", {k: v for k, v in cfg["boundaries"][fd.ports.index(bus)]["fdne"].items()})
    for k in range(20):
        m = sa.advance_exchange({})
    for p, bus in enumerate(fd.ports):
        assert abs(m["boundaries"][f"B{bus}"]["v_pu"] - V[p]) / abs(V[p]) < 1e-3
