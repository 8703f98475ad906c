"""The FDNE identification's entry points: one form (direct: weighted RLS, hil.reduce.fdne; sections: vector fitting,
hil.reduce.vfit), or the automatic build over the configured orders, which never hands on an unstable or non-passive
fit (FdneFitError with every order's figures and the fix)."""
from __future__ import annotations

import dataclasses

from .fdne import FdneFit, FitOptions, identify_direct, sweep_data
from .partition import ReductionError
from .vfit import identify_sections


def identify(admittance, ports, opts: FitOptions, f0_hz: float = 60.0, progress=None, data=None) -> FdneFit:
    """Identify the FDNE of `admittance(f_hz) -> (F, N, N)` (exact response) from a simulated sweep, in the form of
    opts.form ('direct' or 'sections')."""
    if opts.form == "sections":
        return identify_sections(admittance, ports, opts, f0_hz, progress, data)
    if opts.form != "direct":
        raise ValueError(f"FDNE form={opts.form!r}; allowed 'direct', 'sections'")
    return identify_direct(admittance, ports, opts, f0_hz, progress, data)


def identify_auto(admittance, ports, opts: FitOptions, orders, f0_hz: float = 60.0, progress=None) -> FdneFit:
    """Try the orders in turn (one shared sweep); keep the first stable, passive fit meeting both targets, else the
    stable, passive one with the lowest band error; none stable and passive: FdneFitError with every order's figures
    and the fix (never an unstable or non-passive fit). `tried` lists the figures of every attempt."""
    data = sweep_data(admittance, len(ports), opts)
    best, tried = None, []
    for n in orders:
        o = dataclasses.replace(opts, order=int(n))
        ft = identify(admittance, ports, o, f0_hz, progress, data)
        tried.append({"order": int(n), "err_60hz": ft.err_60hz, "err_band_rms": ft.err_band_rms,
                      "stable": ft.stable, "passive": ft.passive, "max_pole_radius": ft.max_pole_radius,
                      "min_re_eig_pu": ft.min_re_eig_pu, "min_re_eig_hz": ft.min_re_eig_hz})
        if progress:
            progress(f"FDNE: order {n}: 60 Hz error {ft.err_60hz:.2%}, band RMS {ft.err_band_rms:.2%}")
        ok = ft.stable and ft.passive
        if ok and (best is None or ft.err_band_rms < best.err_band_rms):
            best = ft
        if ok and ft.err_60hz <= opts.target_60hz and ft.err_band_rms <= opts.target_band_rms:
            best = ft
            break
    if best is None:
        raise _fit_error(tried, opts)
    best.tried = tried
    return best


class FdneFitError(ReductionError):
    """No order of the automatic build gave a stable, passive FDNE: the message has every order's figures and the
    settings of the reduction config to change."""


def _fit_error(tried, opts: FitOptions) -> FdneFitError:
    lines = []
    for t in tried:
        why = []
        if not t["stable"]:
            why.append(f"unstable: max pole radius {t['max_pole_radius']:.6f} >= 1")
        if not t["passive"]:
            why.append(f"not passive: min eig Re Y = {t['min_re_eig_pu']:.3g} pu at {t['min_re_eig_hz']:.1f} Hz "
                       "(< 0 after the passivity enforcement)")
        lines.append(f"  order {t['order']}: {'; '.join(why)} (60 Hz error {t['err_60hz']:.2%}, band RMS "
                     f"{t['err_band_rms']:.2%})")
    tried_orders = [t["order"] for t in tried]
    return FdneFitError(
        f"FDNE: no stable, passive fit among orders {tried_orders}; an FDNE that is unstable or not passive makes "
        "the EMT run unstable, so the build stops here instead of using one:\n" + "\n".join(lines) + "\n"
        "fix, in the [fdne] table of the reduction config: try other orders (order = [...], e.g. lower ones, "
        f"{sorted({max(2, o - 4) for o in tried_orders})}); raise passivity_margin (now {opts.passivity_margin:g} "
        f"pu); widen band_hz (now {list(opts.band_hz)}) to cover the violation's frequency; lower r_max (now "
        f"{opts.r_max:g}) for an unstable fit; or use form = 'sections' (parallel form, vector fitting)")
