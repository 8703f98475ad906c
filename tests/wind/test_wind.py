"""Wind model: IEC 61400-1 NTM with Kaimal spectrum, events, CSV input."""

import numpy as np
import pytest
from scipy.signal import welch

from hil.wind import WindSource, eog_gust_mps, integral_scale_m, kaimal_psd, sigma1_mps


def turb(seed=1, v=15.0, cat="A", dur=3600.0, dt=0.1, scale=False):
    return WindSource.from_config({"mean_mps": v, "turbulence": {"category": cat, "seed": seed, "duration_s": dur,
                                                                 "dt_s": dt, "scale_to_sigma": scale}})


@pytest.mark.reference
def test_iec_constants():
    # IEC 61400-1 ed. 3: sigma1 = I_ref (0.75 V + 5.6); Lambda1 = 42 m above 60 m hub, L_u = 8.1 Lambda1.
    assert sigma1_mps(15.0, 0.16) == pytest.approx(2.696, abs=1e-12)
    assert sigma1_mps(10.0, 0.12) == pytest.approx(1.572, abs=1e-12)
    assert integral_scale_m(80.0) == pytest.approx(340.2)
    assert integral_scale_m(50.0) == pytest.approx(8.1 * 35.0)
    # Kaimal one-sided PSD integrates to sigma^2 (analytic: 4/6 * 3/2 = 1)
    f = np.logspace(-7, 5, 200001)
    assert np.trapezoid(kaimal_psd(f, 15.0, 2.0, 340.2), f) == pytest.approx(4.0, rel=1e-3)


@pytest.mark.reference
def test_spectrum_matches_kaimal_band_averaged_within_20pct():
    # 1 h at 10 Hz, Welch (8192-point segments); log-spaced bands 0.006-4 Hz, band mean PSD / Kaimal in [0.8, 1.2].
    v, cat = 15.0, "A"
    t, u = turb(seed=3).series(3600.0, 0.1)
    f, p = welch(u - u.mean(), fs=10.0, nperseg=8192)
    k = kaimal_psd(f, v, sigma1_mps(v, 0.16), integral_scale_m(80.0))
    edges = np.logspace(np.log10(0.006), np.log10(4.0), 10)
    ratios = []
    for a, b in zip(edges[:-1], edges[1:]):
        s = (f >= a) & (f < b)
        ratios.append(p[s].mean() / k[s].mean())
    assert all(0.8 < r < 1.2 for r in ratios), ratios


@pytest.mark.reference
@pytest.mark.parametrize("cat,i_ref", [("A", 0.16), ("B", 0.14), ("C", 0.12)])
@pytest.mark.parametrize("v", [8.0, 15.0, 22.0])
def test_sigma_matches_sigma1_within_5pct(cat, i_ref, v):
    # Unscaled spectrum synthesis over 1 h: sigma within 5 % of IEC sigma1 (the missing < 1/3600 Hz part
    # of the Kaimal spectrum costs ~1-2 %).
    t, u = turb(seed=11, v=v, cat=cat).series(3600.0, 0.1)
    assert np.std(u) == pytest.approx(sigma1_mps(v, i_ref), rel=0.05)
    assert np.mean(u) == pytest.approx(v, abs=1e-9)


def test_scale_to_sigma_gives_sigma1_on_10_minutes():
    src = turb(seed=2, dur=600.0, scale=True)
    _, u = src.series(600.0, 0.1)
    assert np.std(u) == pytest.approx(2.696, rel=1e-9)
    unscaled = turb(seed=2, dur=600.0, scale=False)
    assert unscaled.turbulence.record_sigma_mps < 0.97 * 2.696  # why the option exists


def test_determinism_and_seed_dependence():
    a = turb(seed=5, dur=600.0).series(600.0, 0.1)[1]
    b = turb(seed=5, dur=600.0).series(600.0, 0.1)[1]
    c = turb(seed=6, dur=600.0).series(600.0, 0.1)[1]
    assert np.array_equal(a, b) and not np.allclose(a, c)
    src = turb(seed=5, dur=600.0)
    pts = [src.speed_mps(t) for t in (7.3, 0.0, 599.9, 123.45)]
    assert pts == [src.speed_mps(t) for t in (7.3, 0.0, 599.9, 123.45)]
    t, s = src.series(10.0, 0.1)
    assert np.allclose([src.speed_mps(x) for x in t], s, atol=1e-12)
    # record is periodic: seamless wrap
    assert src.speed_mps(600.0 + 7.3) == pytest.approx(src.speed_mps(7.3), abs=1e-9)


@pytest.mark.reference
def test_eog_shape_and_magnitude():
    # IEC 61400-1 6.3.2.2, class I, category A, V_hub 15, D 80 m, Lambda1 42 m:
    # V_gust = min(1.35 (0.8*1.4*50 - 15), 3.3*2.696 / (1 + 0.1*80/42)) = 7.4733 m/s.
    vg = eog_gust_mps(15.0, 2.696, 80.0, 42.0, "I")
    assert vg == pytest.approx(3.3 * 2.696 / (1 + 8 / 42), rel=1e-12)
    assert vg == pytest.approx(7.4733, abs=1e-4)
    src = WindSource.from_config({"mean_mps": 15.0, "events": [{"type": "eog", "t_start_s": 10.0}]})
    assert src.speed_mps(5.0) == 15.0 and src.speed_mps(30.0) == 15.0
    assert src.speed_mps(10.0 + 5.25) == pytest.approx(15.0 + 0.74 * vg, rel=1e-9)  # peak at T/2
    t, s = src.series(25.0, 0.01)
    assert s.min() < 15.0 - 0.1 * vg  # the characteristic dips before and after the rise


def test_ramp_step_and_1mcos_superpose():
    src = WindSource.from_config({"mean_mps": 10.0, "events": [
        {"type": "ramp", "t_start_s": 10.0, "duration_s": 10.0, "delta_mps": 4.0},
        {"type": "step", "t_s": 30.0, "delta_mps": -2.0},
        {"type": "gust_1mcos", "t_start_s": 40.0, "duration_s": 4.0, "amplitude_mps": 3.0}]})
    assert src.speed_mps(5.0) == 10.0
    assert src.speed_mps(15.0) == pytest.approx(12.0)
    assert src.speed_mps(25.0) == pytest.approx(14.0)
    assert src.speed_mps(35.0) == pytest.approx(12.0)
    assert src.speed_mps(42.0) == pytest.approx(15.0)
    clipped = WindSource.from_config({"mean_mps": 1.0, "events": [{"type": "step", "t_s": 0.0, "delta_mps": -5.0}]})
    assert clipped.speed_mps(1.0) == 0.0  # non-negative


def write(tmp_path, text, name="w.csv"):
    p = tmp_path / name
    p.write_text(text)
    return str(p)


def test_csv_interpolation_and_turbulence_on_top(tmp_path):
    path = write(tmp_path, "# ERCOT-like record\ntime_s,wind_mps,other\n0,10,x\n10,14,y\n20,12,z\n")
    src = WindSource.from_config({"csv": path})
    assert src.speed_mps(5.0) == pytest.approx(12.0)
    assert src.speed_mps(15.0) == pytest.approx(13.0)
    assert src.speed_mps(-1.0) == 10.0 and src.speed_mps(99.0) == 12.0
    src2 = WindSource.from_config({"csv": path, "turbulence": {"seed": 1, "duration_s": 60.0, "dt_s": 0.1}})
    assert src2.turbulence.v_hub_mps == pytest.approx(src.csv.mean_mps)


@pytest.mark.parametrize("text,match", [
    ("time_s,wind_mps\n0,10\n5,11\n5,12\n", r"w.csv:4: time_s = 5.0 is not after"),
    ("time_s,wind_mps\n0,10\n5,nan\n", r"w.csv:3: wind_mps = nan is not finite"),
    ("time_s,wind_mps\n0,10\n5,-1\n", r"w.csv:3: wind_mps = -1.0 is negative"),
    ("time_s,speed\n0,10\n", r"w.csv:1: header .* lacks column\(s\) \['wind_mps'\]"),
    ("time_s,wind_mps\n0,10\n5,abc\n", r"w.csv:3: wind_mps = 'abc' is not a number"),
    ("time_s,wind_mps\n0,10\n5\n", r"w.csv:3: wind_mps = '<missing>' is not a number"),
    ("", r"w.csv: empty wind CSV"),
    ("time_s,wind_mps\n0,10\n", r"w.csv:2: only 1 data row"),
])
def test_csv_errors_name_file_and_line(tmp_path, text, match):
    with pytest.raises(ValueError, match=match):
        WindSource.from_config({"csv": write(tmp_path, text)})


def test_csv_missing_file():
    with pytest.raises(ValueError, match="nope.csv: cannot read wind CSV"):
        WindSource.from_config({"csv": "/nonexistent/nope.csv"})


@pytest.mark.parametrize("cfg,match", [
    ({"mean_mps": 10, "turbulance": {}}, r"turbulance = \{\} is an unknown key \(allowed: keys csv, events, .*fix: remove wind.turbulance"),
    ({}, r"mean_mps is missing"),
    ({"mean_mps": -1}, r"mean_mps = -1.0 is out of range \(allowed: float in \[0.0, 100.0\].*fix: set wind.mean_mps"),
    ({"mean_mps": 10, "turbulence": {"category": "D"}}, r"category = 'D' is not allowed \(allowed: one of 'A\+', 'A', 'B', 'C'"),
    ({"mean_mps": 10, "turbulence": {"seed": -3}}, r"seed = -3"),
    ({"mean_mps": 10, "events": [{"type": "gust"}]}, r"type = 'gust' is not allowed"),
    ({"mean_mps": 10, "events": [{"type": "ramp", "t_start_s": 1, "duration_s": 1}]}, r"delta_mps is missing"),
    ({"mean_mps": 0, "turbulence": {}}, r"positive hub speed"),
    ({"mean_mps": 10, "turbulence": {"rotor_diameter_m": 0.0}}, r"rotor_diameter_m = 0.0 is out of range \(allowed: float in \[1.0, 500.0\]"),
    ({"mean_mps": 10, "turbulence": {"rotor_diameter_m": "71"}}, r"rotor_diameter_m = '71' has type str, expected float"),
])
def test_config_errors(cfg, match):
    with pytest.raises(ValueError, match=match):
        WindSource.from_config(cfg)


# ---- rotor-effective wind (disc average with the IEC 61400-1 ed. 3 Annex B coherence) -------------------------
def _iec_coh(r, f, v, l_c=340.2):
    return np.exp(-12.0 * np.sqrt((f * r / v) ** 2 + (0.12 * r / l_c) ** 2))


@pytest.mark.reference
def test_rotor_admittance_equals_monte_carlo_disc_average():
    # chi^2(f) = (1/A^2) int int Coh(|x1 - x2|, f): the quadrature over the disc-distance density against a direct
    # Monte Carlo average over 400k random point pairs of the disc (independent method), V 15 m/s, D 71 m.
    # Tolerance 1 % (Monte Carlo error ~0.2 %). Limits: D -> 0 gives 1; high frequency -> 0.
    from hil.wind.turbulence import rotor_admittance_sq

    rng = np.random.default_rng(5)
    n, rad = 400_000, 35.5

    def pts():
        r = rad * np.sqrt(rng.uniform(size=n))
        a = rng.uniform(0, 2 * np.pi, size=n)
        return r * np.cos(a), r * np.sin(a)

    (x1, y1), (x2, y2) = pts(), pts()
    d = np.hypot(x1 - x2, y1 - y2)
    for f in (0.0, 0.005, 0.02, 0.1, 0.3):
        mc = float(np.mean(_iec_coh(d, f, 15.0)))
        assert rotor_admittance_sq(f, 15.0, 71.0) == pytest.approx(mc, rel=0.01), f
    assert rotor_admittance_sq(0.1, 15.0, 0.01) == pytest.approx(1.0, abs=1e-3)
    assert rotor_admittance_sq(5.0, 15.0, 71.0) < 1e-3


@pytest.mark.reference
def test_rotor_effective_spectrum_is_kaimal_times_admittance():
    # 1 h at 10 Hz, seed 3, D 71 m: band-averaged Welch PSD within 20 % of S_Kaimal(f) chi^2(f) in log bands
    # 0.006-0.5 Hz; the point record (same seed) keeps sigma1 while the rotor wind is below it.
    from hil.wind.turbulence import rotor_admittance_sq

    v = 15.0
    src = WindSource.from_config({"mean_mps": v, "turbulence": {"category": "A", "seed": 3, "duration_s": 3600.0,
                                                                "dt_s": 0.1, "scale_to_sigma": False,
                                                                "rotor_diameter_m": 71.0}})
    t, u = src.series(3600.0, 0.1)
    f, p = welch(u - u.mean(), fs=10.0, nperseg=8192)
    k = kaimal_psd(f, v, sigma1_mps(v, 0.16), integral_scale_m(80.0)) * rotor_admittance_sq(f, v, 71.0)
    edges = np.logspace(np.log10(0.006), np.log10(0.5), 8)
    ratios = []
    for a, b in zip(edges[:-1], edges[1:]):
        s = (f >= a) & (f < b)
        ratios.append(p[s].mean() / k[s].mean())
    assert all(0.8 < r < 1.2 for r in ratios), ratios


@pytest.mark.reference
def test_rotor_effective_sigma_follows_the_filtered_spectrum_exactly():
    # 10 min, category A, 15 m/s, scale_to_sigma: the point record has sigma1 = 2.696 m/s; the rotor record (D 71 m)
    # has sigma1 sqrt(sum S_k chi^2_k / sum S_k) exactly (deterministic amplitudes; to 1e-9), about 2.0 m/s.
    from hil.wind.turbulence import rotor_admittance_sq

    src = WindSource.from_config({"mean_mps": 15.0, "turbulence": {"category": "A", "seed": 1000, "duration_s": 600.0,
                                                                   "dt_s": 0.05, "rotor_diameter_m": 71.0}})
    tb = src.turbulence
    assert tb.point_sigma_mps == pytest.approx(2.696, rel=1e-9)
    fk = np.arange(1, tb.n // 2) / tb.duration_s
    s = kaimal_psd(fk, 15.0, 2.696, 340.2)
    expect = 2.696 * np.sqrt(np.sum(s * rotor_admittance_sq(fk, 15.0, 71.0)) / np.sum(s))
    assert tb.record_sigma_mps == pytest.approx(expect, rel=1e-9)
    assert 1.9 < tb.record_sigma_mps < 2.1   # 2.01 m/s over 10 min (1.84 m/s on the 120 s record of Kundur)


def test_scalar_and_array_interpolation_are_bit_identical():
    # the EMT node calls fluctuation_mps with one float per exchange (a float fast path); it must give exactly the
    # values of the array path, or lockstep runs would depend on how the wind was sampled
    from hil.wind.turbulence import KaimalTurbulence

    k = KaimalTurbulence(14.0, seed=3, duration_s=120.0, dt_s=0.05, rotor_diameter_m=82.0)
    rng = np.random.default_rng(1)
    t = np.concatenate([np.arange(0.0, 130.0, 0.001), rng.uniform(0.0, 1e4, 5000), [0.0, 119.99999, 120.0]])
    scalar = np.array([k.fluctuation_mps(float(x)) for x in t])
    assert np.array_equal(scalar, k.fluctuation_mps(t))
    assert isinstance(k.fluctuation_mps(3.2), float)
