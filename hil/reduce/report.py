"""Fit report of a reduction: |Y| and angle(Y) exact vs FDNE per port (PNG), relative error vs frequency, the
coherent groups and the error figures (report.json, report.md). matplotlib is optional (PNG files are skipped
with a note if it is missing)."""
from __future__ import annotations

import json
import os

import numpy as np

from .fdne import fdne_response, fit_errors


def summary(eq, extras) -> dict:
    """The figures `hil reduce --json` prints: groups, FDNE order per port, fit errors."""
    fd = []
    for f in eq.fdnes:
        i = f.info
        fd.append({"ports": f.ports, "order": f.order, "order_per_port": {str(p): f.order for p in f.ports},
                   "form": "sections" if f.a.ndim == 2 else "direct", "sections": int(f.sections[0].shape[0]),
                   "dt_s": f.dt_s, "err_60hz": i.get("err_60hz"), "err_band_rms": i.get("err_band_rms"),
                   "band_hz": i.get("band_hz"), "stable": i.get("stable"), "passive": i.get("passive"),
                   "max_pole_radius": i.get("max_pole_radius"), "passivity_added_pu": i.get("passivity_added_pu")})
    coh = eq.meta["coherency"]
    return {"case": eq.meta["case"], "study_area": eq.study, "boundary_buses": eq.boundary,
            "retained_buses": eq.meta["retained_buses"], "tsa_buses": eq.retained, "groups": coh["groups"], "n_groups": coh["n_groups"],
            "groups_chosen_by": coh["chosen_by"], "aggregated_machines": [m["name"] for m in eq.machines],
            "fdne": fd, "tried_orders": [ft.tried for ft in extras.get("fits", [])]}


def write_report(eq, extras, out_dir: str, progress=None) -> dict:
    """Write report.json, report.md and (with matplotlib) fdne_<ports>_y.png, fdne_<ports>_error.png."""
    os.makedirs(out_dir, exist_ok=True)
    summ = summary(eq, extras)
    pe = extras["passive"]
    f = np.logspace(0, np.log10(0.45 / eq.fdnes[0].dt_s), 600) if eq.fdnes else np.logspace(0, 4, 600)
    Yex = pe.admittance(f)
    files = []
    try:
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
    except ImportError:
        plt = None
        summ["plots"] = "matplotlib not installed: no PNG figures (pip install matplotlib)"
    for fd in eq.fdnes:
        Yf = fdne_response(fd.a, fd.b, f, fd.dt_s)
        tag = "_".join(str(p) for p in fd.ports)
        band = fd.info.get("band_hz", (5.0, 2000.0))
        if plt is not None:
            N = len(fd.ports)
            pairs = [(i, j) for i in range(N) for j in range(i, N)]
            fig, ax = plt.subplots(2, len(pairs), figsize=(max(7.5, 5 * len(pairs)), 6.5), squeeze=False, sharex=True)
            for c, (i, j) in enumerate(pairs):
                ax[0, c].loglog(f, np.abs(Yex[:, i, j]), "k-", lw=1.2, label="exact (distributed lines)")
                ax[0, c].loglog(f, np.abs(Yf[:, i, j]), "r--", lw=1.0, label=f"FDNE (RLS, n = {fd.order})")
                ax[1, c].semilogx(f, np.rad2deg(np.angle(Yex[:, i, j])), "k-", lw=1.2)
                ax[1, c].semilogx(f, np.rad2deg(np.angle(Yf[:, i, j])), "r--", lw=1.0)
                ax[0, c].set_title(f"Y[{fd.ports[i]},{fd.ports[j]}]")
                ax[0, c].set_ylabel("|Y| (pu)")
                ax[1, c].set_ylabel("angle(Y) (deg)")
                ax[1, c].set_xlabel("frequency (Hz)")
                for a_ in ax[:, c]:
                    a_.axvspan(band[0], band[1], color="0.92", zorder=0)
                    a_.grid(True, which="both", lw=0.3)
            ax[0, 0].legend(fontsize=8)
            fig.suptitle(f"{eq.meta['case']}: external admittance at boundary {fd.ports}, exact vs FDNE\n"
                         f"(60 Hz error {fd.info.get('err_60hz', float('nan')):.2%}, band RMS "
                         f"{fd.info.get('err_band_rms', float('nan')):.2%})", fontsize=10)
            fig.tight_layout()
            p = os.path.join(out_dir, f"fdne_{tag}_y.png")
            fig.savefig(p, dpi=110)
            plt.close(fig)
            files.append(p)
            r, _ = fit_errors(Yf, Yex)
            fig, ax = plt.subplots(figsize=(7, 3.5))
            ax.loglog(f, r, "b-", lw=1.0)
            ax.axvspan(band[0], band[1], color="0.92", zorder=0)
            ax.axhline(0.05, color="r", lw=0.6, ls=":")
            ax.set_xlabel("frequency (Hz)")
            ax.set_ylabel("||Y_fdne - Y|| / ||Y||")
            ax.set_title(f"FDNE relative error, boundary {fd.ports}")
            ax.grid(True, which="both", lw=0.3)
            fig.tight_layout()
            p = os.path.join(out_dir, f"fdne_{tag}_error.png")
            fig.savefig(p, dpi=110)
            plt.close(fig)
            files.append(p)
    summ["files"] = [os.path.basename(x) for x in files]
    with open(os.path.join(out_dir, "report.json"), "w") as fh:
        json.dump(summ, fh, indent=1, default=float)
    lines = [f"# Reduction report: {eq.meta['case']}", "",
             f"- study area {eq.study}, boundary {eq.boundary}, retained {eq.retained}",
             f"- coherent groups ({summ['groups_chosen_by']}): {summ['groups']}",
             f"- classical-model mode frequencies (Hz): {eq.meta['coherency']['mode_freq_hz']}", ""]
    for fd in summ["fdne"]:
        lines.append(f"- FDNE ports {fd['ports']}: order {fd['order']}, 60 Hz error {fd['err_60hz']:.3%}, band "
                     f"{fd['band_hz']} Hz RMS error {fd['err_band_rms']:.3%}, stable {fd['stable']} (max |pole| "
                     f"{fd['max_pole_radius']:.6f}), passive {fd['passive']} (added {fd['passivity_added_pu']:.3g} pu)")
    lines += [""] + [f"![{x}]({x})" for x in summ["files"]]
    with open(os.path.join(out_dir, "report.md"), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    if progress:
        progress(f"report written to {out_dir}")
    return summ
