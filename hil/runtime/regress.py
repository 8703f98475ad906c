"""`hil regress`: replay a recording's turbine measurements into a controller under test and compare its commands
with the recorded ones (open loop, lockstep, so the comparison is exact and repeatable).

Flow: the recording's embedded config -> a run with a `replay` clock node in place of the EMT node and the
controller under test (the recorded one by default, or --controller / --set) -> its own recording -> per-turbine
difference statistics and a figure.
"""
from __future__ import annotations

import copy
import json
import sys
from pathlib import Path

import numpy as np

from hil.runtime import config, integrity, launcher, mcapio


def regress_config(recording, controller: str | None = None, overrides: list[str] | None = None,
                   out_dir: str | Path = "recordings/regress") -> dict:
    meta = mcapio.run_metadata(recording)
    rec_cfg = meta["config"]
    clock = rec_cfg["clock"]
    ctrl_names = [n for n, p in rec_cfg["nodes"].items() if p["kind"] in ("controller", "external")]
    if not ctrl_names:
        raise config.ConfigError(f"{recording}: the recorded run had no controller node to compare")
    cname = ctrl_names[0]
    ctrl = copy.deepcopy(rec_cfg["nodes"][cname])
    if ctrl["kind"] == "external" and not controller:
        raise config.ConfigError(f"{recording}: the recorded controller was external; choose one with --controller")
    if controller:
        ctrl = {"kind": "controller", "controller": controller,
                "turbines": ctrl.get("turbines", ["wt1"]), "emt": clock}
        if rec_cfg["nodes"][cname].get("controller") == controller:
            ctrl["params"] = rec_cfg["nodes"][cname].get("params", {})
        if rec_cfg["nodes"][cname].get("params_by_controller"):     # per-algorithm options apply to whichever runs
            ctrl["params_by_controller"] = rec_cfg["nodes"][cname]["params_by_controller"]
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    run = {k: v for k, v in rec_cfg["run"].items()}
    run.update(id=f"{run['id']}-regress", mode="lockstep", record=str(out_dir / "regress.mcap"))
    raw = {"run": run, "bus": {k: v for k, v in rec_cfg["bus"].items() if k != "connect"},
           "nodes": {clock: {"kind": "replay", "path": str(recording), "source": clock, "controller": cname},
                     cname: ctrl}}
    raw = config.apply_overrides(raw, overrides or [])
    return config.validate(raw, f"regress of {recording}")


def commands(path, node: str = "controller") -> dict[str, dict[int, float]]:
    """{wtg: {k: pitch_cmd_deg}} of a recording."""
    out: dict[str, dict[int, float]] = {}
    for topic, _, msg in mcapio.iter_messages(path, topics=f"hil/*/{node}/pitch/*"):
        out.setdefault(topic.rsplit("/", 1)[-1], {})[msg.k] = msg.body["pitch_cmd_deg"]
    return out


def compare(recorded: dict, new: dict) -> dict:
    res = {}
    for wtg, rec in recorded.items():
        got = new.get(wtg, {})
        ks = sorted(set(rec) & set(got))
        if not ks:
            res[wtg] = {"n": 0, "missing": len(rec)}
            continue
        d = np.array([got[k] - rec[k] for k in ks])
        res[wtg] = {"n": len(ks), "missing": len(set(rec) - set(got)), "rms_diff_deg": float(np.sqrt(np.mean(d * d))),
                    "max_abs_diff_deg": float(np.max(np.abs(d))), "mean_diff_deg": float(np.mean(d))}
    return res


def figure(recorded: dict, new: dict, dt_s: float, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    wtgs = sorted(recorded)
    fig, axes = plt.subplots(2, len(wtgs), figsize=(6 * len(wtgs), 6), squeeze=False, sharex=True)
    for j, w in enumerate(wtgs):
        ks = sorted(set(recorded[w]) & set(new.get(w, {})))
        t = np.array(ks) * dt_s
        r = np.array([recorded[w][k] for k in ks])
        n = np.array([new[w][k] for k in ks])
        axes[0][j].plot(t, r, label="recorded")
        axes[0][j].plot(t, n, "--", label="under test")
        axes[0][j].set_ylabel("pitch command [deg]")
        axes[0][j].set_title(w)
        axes[0][j].legend()
        axes[1][j].plot(t, n - r)
        axes[1][j].set_ylabel("difference [deg]")
        axes[1][j].set_xlabel("simulated time [s]")
    fig.tight_layout()
    fig.savefig(path, dpi=90)
    plt.close(fig)


def cmd_regress(args) -> int:
    try:
        # a truncated or gapped recording would leave the controller under test waiting for measurements that are
        # not in it
        integrity.require(args.file, force=getattr(args, "force", False), what="hil regress")
        cfg = regress_config(args.file, args.controller, args.set, args.out)
    except (config.ConfigError, mcapio.RecordingError) as e:
        print(f"hil regress: {e}", file=sys.stderr)
        return 2
    rc = launcher.launch(cfg)
    if rc != 0:
        return rc
    cname = next(n for n, p in cfg["nodes"].items() if p["kind"] == "controller")
    rec_name = [n for n, p in mcapio.run_metadata(args.file)["config"]["nodes"].items()
                if p["kind"] in ("controller", "external")][0]
    recorded, new = commands(args.file, rec_name), commands(cfg["run"]["record"], cname)
    res = compare(recorded, new)
    fig = Path(args.out) / "regress.png"
    figure(recorded, new, cfg["run"]["exchange_period_s"], fig)
    summary = {"recording": str(args.file), "under_test": cfg["nodes"][cname], "turbines": res,
               "figure": str(fig), "new_recording": cfg["run"]["record"]}
    if args.json:
        print(json.dumps(summary, default=str))
    else:
        for w, r in res.items():
            if r["n"]:
                print(f"{w}: {r['n']} commands compared, rms diff {r['rms_diff_deg']:.4f} deg, "
                      f"max |diff| {r['max_abs_diff_deg']:.4f} deg, missing {r['missing']}")
            else:
                print(f"{w}: no commands compared ({r['missing']} missing)")
        print(f"figure: {fig}")
    return 0
