"""`hil report`: the paper's comparison of pitch controllers (str, pi, none) for one scenario, from recordings.

Figures (PNG, one per quantity, the controllers overlaid as in the paper's figures): active power, rotor speed (with
the 1.25 pu limit), pitch angle, pitch rate, mechanical torque, PCC voltage, relative speed of the synchronous
generators (the last TSA machine against the first), and the STR gains over time; a Markdown table of `hil metrics`.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np

from hil import metrics as metmod
from hil.runtime import integrity, mcapio

QUANTITIES = [  # (file stem, y label, series key)
    ("active_power", "active power [MW]", "p_e_mw"),
    ("rotor_speed", "rotor speed [pu]", "omega_r_pu"),
    ("pitch_angle", "pitch angle [deg]", "pitch_deg"),
    ("pitch_rate", "pitch rate [deg/s]", "pitch_rate_deg_s"),
    ("mech_torque", "mechanical torque [pu]", "t_mech_pu"),
    ("pcc_voltage", "PCC voltage [pu]", "v_pcc_pu"),
    ("sync_rel_speed", "relative speed [pu]", "rel_speed_pu"),
]
TABLE_FIELDS = ("omega_r_max_pu", "s_above_1_25_pu", "p_e_max_mw", "p_e_max_mw_outside_fault", "s_above_rated",
                "pitch_rate_max_deg_s", "pitch_travel_deg", "t_mech_max_pu", "v_pcc_min_pu", "v_pcc_max_pu",
                "speed_error_rms_pu", "shaft_del_pu", "p_recovery_s", "post_fault_osc_pct", "v_pcc_recovery_s")


def series(path) -> dict:
    """Time series of one recording: per turbine the turbine fields and pitch rate; the TSA relative speed; gains."""
    turb: dict[str, dict[str, list]] = {}
    gains: dict[str, dict[str, list]] = {}
    rel: dict[str, list] = {"t_s": [], "rel_speed_pu": []}
    names = ""
    for topic, _, msg in mcapio.iter_messages(path):
        if msg.type == "turbine":
            d = turb.setdefault(topic.rsplit("/", 1)[-1], {"t_s": []})
            d["t_s"].append(msg.t_s)
            for f in ("p_e_mw", "omega_r_pu", "pitch_deg", "t_mech_pu", "v_pcc_pu"):
                d.setdefault(f, []).append(msg.body[f])
        elif msg.type == "controller_telemetry":
            g = gains.setdefault(topic.rsplit("/", 1)[-1], {"t_s": []})
            g["t_s"].append(msg.t_s)
            for f in ("kp", "ki", "kd"):
                g.setdefault(f, []).append(msg.body[f])
        elif msg.type == "tsa_machines" and len(msg.body["speed_pu"]) >= 2:
            rel["t_s"].append(msg.t_s)
            rel["rel_speed_pu"].append(msg.body["speed_pu"][-1] - msg.body["speed_pu"][0])
            names = msg.body["names"]
    out = {"turbines": {}, "gains": {}, "rel": {k: np.asarray(v) for k, v in rel.items()}, "machines": names}
    for w, d in turb.items():
        a = {k: np.asarray(v, float) for k, v in d.items()}
        t, p = a["t_s"], a["pitch_deg"]
        a["pitch_rate_deg_s"] = np.concatenate([[0.0], np.diff(p) / np.maximum(np.diff(t), 1e-12)]) if len(t) > 1 \
            else np.zeros(len(t))
        out["turbines"][w] = a
    out["gains"] = {w: {k: np.asarray(v, float) for k, v in g.items()} for w, g in gains.items()}
    return out


def figures(runs: dict[str, dict], out_dir: Path) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    files = []
    wtgs = sorted({w for r in runs.values() for w in r["turbines"]})
    for stem, label, key in QUANTITIES:
        fig, ax = plt.subplots(figsize=(9, 3.6))
        for ctrl, r in runs.items():
            if key == "rel_speed_pu":
                if len(r["rel"]["t_s"]):
                    ax.plot(r["rel"]["t_s"], r["rel"]["rel_speed_pu"], label=ctrl, lw=0.9)
                continue
            for w in wtgs:
                d = r["turbines"].get(w)
                if d is not None:
                    ax.plot(d["t_s"], d[key], label=f"{ctrl} {w}" if len(wtgs) > 1 else ctrl, lw=0.9)
        if key == "omega_r_pu":
            ax.axhline(1.25, color="k", ls="--", lw=0.8, label="1.25 pu limit")
        if key == "pitch_rate_deg_s":
            for s in (-10, 10):
                ax.axhline(s, color="k", ls="--", lw=0.8)
        if key == "rel_speed_pu":
            machines = next((r["machines"] for r in runs.values() if r["machines"]), "")
            if "," in machines:
                ax.set_title(f"relative speed of the synchronous generators: {machines.split(',')[-1]} - "
                             f"{machines.split(',')[0]}", fontsize=9)
        ax.set_xlabel("time [s]")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8, loc="best")
        fig.tight_layout()
        f = out_dir / f"{stem}.png"
        fig.savefig(f, dpi=100)
        plt.close(fig)
        files.append(f.name)
    str_runs = {c: r for c, r in runs.items() if r["gains"] and c == "str"}
    if str_runs:
        r = str_runs["str"]
        fig, axes = plt.subplots(3, 1, figsize=(9, 6), sharex=True)
        for w, g in r["gains"].items():
            for ax, k in zip(axes, ("kp", "ki", "kd")):
                ax.plot(g["t_s"], g[k], label=w, lw=0.9)
                ax.set_ylabel(k)
                ax.grid(alpha=0.3)
        axes[-1].set_xlabel("time [s]")
        axes[0].set_title("STR gains (deg/pu, deg/(pu s), deg s/pu)")
        fig.tight_layout()
        fig.savefig(out_dir / "str_gains.png", dpi=100)
        plt.close(fig)
        files.append("str_gains.png")
    return files


def table(mets: dict[str, dict]) -> str:
    rows = ["| controller | turbine | " + " | ".join(TABLE_FIELDS) + " |",
            "|---|---|" + "---|" * len(TABLE_FIELDS)]
    for ctrl, m in mets.items():
        for w, tm in m["turbines"].items():
            vals = [tm.get(f) for f in TABLE_FIELDS]
            rows.append(f"| {ctrl} | {w} | " + " | ".join("" if v is None or (isinstance(v, float) and math.isnan(v))
                                                        else f"{v:.4g}" for v in vals) + " |")
    timing = ["", "| controller | node | deadline misses | stale inputs | latency p50 us | latency p99 us |",
              "|---|---|---|---|---|---|"]
    for ctrl, m in mets.items():
        for n, st in m["timing"].items():
            timing.append(f"| {ctrl} | {n} | {st['deadline_misses']} | {st['stale_inputs']} | "
                          f"{st['latency_us_p50']:.0f} | {st['latency_us_p99']:.0f} |")
    sync = ["", "| controller | synchronous machines after the fault | damping ratio | frequency Hz |", "|---|---|---|---|"]
    for ctrl, m in mets.items():
        for k, v in m.get("sync_machines", {}).items():
            sync.append(f"| {ctrl} | {k} | {v['zeta']:.3f} | {v['f_hz']:.3f} |")
    return "\n".join(rows + timing + (sync if len(sync) > 3 else [])) + "\n"


def report(paths: list[str], out_dir) -> dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    mets, runs = {}, {}
    for p in paths:
        m = metmod.metrics(p)
        name = m["controller"]
        while name in mets:
            name += "'"
        mets[name], runs[name] = m, series(p)
    files = figures(runs, out_dir)
    md = ["# Pitch-controller comparison", "", "Recordings: " + ", ".join(f"`{p}`" for p in paths), "",
          "## Metrics (`hil metrics`)", "", table(mets), "## Figures", ""] + [f"![{f}]({f})" for f in files]
    (out_dir / "report.md").write_text("\n".join(md) + "\n")
    (out_dir / "metrics.json").write_text(json.dumps(mets, default=lambda x: None if isinstance(x, float) else str(x)))
    return {"out_dir": str(out_dir), "figures": files, "controllers": list(mets), "metrics": mets}


def cmd_report(args) -> int:
    paths = list(args.files or [])
    if args.config:
        from hil.runtime import config, launcher

        out = Path(args.out)
        out.mkdir(parents=True, exist_ok=True)
        for ctrl in args.controllers.split(","):
            rec = out / f"{ctrl}.mcap"
            over = [f"nodes.controller.controller={json.dumps(ctrl)}", f"run.record={json.dumps(str(rec))}"] + \
                   (args.set or [])
            if args.duration:
                over.append(f"run.duration_s={args.duration}")
            if args.mode:
                over.append(f"run.mode={json.dumps(args.mode)}")
            try:
                cfg = config.load(args.config, over)
            except config.ConfigError as e:
                print(f"hil report: {e}", file=sys.stderr)
                return 2
            print(f"hil report: running {args.config} with controller {ctrl}", file=sys.stderr)
            if launcher.launch(cfg) != 0:
                print(f"hil report: the {ctrl} run failed", file=sys.stderr)
                return 1
            paths.append(str(rec))
    if not paths:
        print("hil report: give recordings, or --config CONFIG to run the controllers", file=sys.stderr)
        return 2
    try:
        for path in paths:
            integrity.require(path, force=getattr(args, "force", False), what="hil report")
        res = report(paths, args.out)
    except mcapio.RecordingError as e:
        print(f"hil report: {e}", file=sys.stderr)
        return 2
    print(f"wrote {res['out_dir']}/report.md and {len(res['figures'])} figures for {', '.join(res['controllers'])}")
    return 0
