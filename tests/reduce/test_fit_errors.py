"""The automatic FDNE build (identify_auto over the configured orders) never hands on an unstable or non-passive fit:
when no order gives a stable, passive one it raises FdneFitError with every order's figures and the fix (issue 16
item 6); before, it silently kept the last order's fit."""
import dataclasses
import re

import numpy as np
import pytest

from hil.reduce import fdne as F
from hil.reduce import fit


def _admittance(f_hz):
    """A passive one-port: R = 0.1 pu in series with L (X = 0.5 pu at 60 Hz), in parallel with a 0.05 pu shunt C."""
    w = 2 * np.pi * np.atleast_1d(np.asarray(f_hz, dtype=float))
    y = 1.0 / (0.1 + 1j * w * 0.5 / (2 * np.pi * 60)) + 1j * w * 0.05 / (2 * np.pi * 60)
    return y[:, None, None]


OPTS = F.FitOptions(dt_s=50e-6, sweep_s=0.5, f_lo_hz=5.0, f_hi_hz=2000.0)


def _bad(kind):
    """identify() stand-in returning a real fit made unstable (a pole moved outside the unit circle) or not passive
    (a negative conductance added: min eig Re Y < 0 everywhere)."""
    real = fit.identify

    def fake(admittance, ports, opts, f0_hz=60.0, progress=None, data=None):
        ft = real(admittance, ports, opts, f0_hz, progress, data)
        if kind == "unstable":
            return dataclasses.replace(ft, stable=False, max_pole_radius=1.0003)
        b = ft.b.copy()
        a = ft.a
        b -= 0.5 * np.r_[1.0, a][:, None, None]             # Y - 0.5 pu
        mn, f_mn = F.min_passivity_eig(a, b, ft.dt_s)
        return dataclasses.replace(ft, b=b, passive=mn >= -1e-9, min_re_eig_pu=mn, min_re_eig_hz=f_mn)
    return fake


def test_a_good_fit_is_kept_with_its_figures():
    ft = fit.identify_auto(_admittance, [1], OPTS, [6, 8])
    assert ft.stable and ft.passive and ft.min_re_eig_pu >= -1e-9
    assert ft.tried and {"max_pole_radius", "min_re_eig_pu", "min_re_eig_hz"} <= set(ft.tried[0])


@pytest.mark.parametrize("kind", ["unstable", "not_passive"])
def test_no_stable_passive_order_is_an_error_with_the_figures_and_the_fix(monkeypatch, kind):
    monkeypatch.setattr(fit, "identify", _bad(kind))
    with pytest.raises(fit.FdneFitError) as e:
        fit.identify_auto(_admittance, [1], OPTS, [6, 8])
    text = str(e.value)
    assert "orders [6, 8]" in text and "order 6:" in text and "order 8:" in text
    if kind == "unstable":
        assert "unstable: max pole radius 1.000300" in text
    else:
        assert re.search(r"not passive: min eig Re Y = -0\.\d+ pu at \d+\.\d Hz", text), text
    for fix in ("[fdne]", "order = [", "passivity_margin", "band_hz", "r_max", "form = 'sections'"):
        assert fix in text, fix


def test_the_build_stops_and_caches_nothing(monkeypatch, tmp_path):
    """Through the nodes' build-on-first-use (nodes/equivalent_cache.py): the error reaches the caller (hil run, the
    TSA and FDNE nodes) and no equivalent is cached."""
    from hil.reduce.config import ReduceConfig
    from hil.reduce.equivalent import build_equivalent

    monkeypatch.setattr(fit, "identify", _bad("not_passive"))
    cfg = ReduceConfig.load("configs/reduce/kundur.toml")
    with pytest.raises(fit.FdneFitError, match="no stable, passive fit among orders"):
        build_equivalent(cfg)

    from hil.nodes import equivalent_cache
    params = {"equivalent": "", "reduce_config": "configs/reduce/kundur.toml", "cache_dir": str(tmp_path)}
    with pytest.raises(fit.FdneFitError):
        equivalent_cache.load(params, lambda m: None)
    assert not list(tmp_path.glob("*.equivalent.json"))
