"""`hil metrics FILE.mcap`: the paper's comparison figures per wind turbine, plus the run's timing figures.

Per turbine (from hil/<run>/emt/turbine/<wtg>, the controller's telemetry and the run's events):
  omega_r_max_pu            maximum rotor speed [pu]
  s_above_1_25_pu           time with omega_r > 1.25 pu [s]
  p_e_max_mw                maximum active power [MW]
  p_e_max_mw_outside_fault  maximum active power outside the fault windows [MW] (window = fault on .. clear + 1 s)
  s_above_rated             time with p_e > rated [s]
  pitch_rate_max_deg_s      maximum |d pitch / dt| of the applied pitch [deg/s]
  pitch_travel_deg          total pitch movement sum |d pitch| [deg] (actuator wear)
  t_mech_max_pu             maximum mechanical (aerodynamic) torque [pu]
  v_pcc_min_pu/v_pcc_max_pu PCC voltage range [pu]
  speed_error_rms_pu        RMS of omega_r - omega_ref (the controller's reference; 1.2 pu rated if none recorded)
  shaft_del_pu              shaft-torque damage-equivalent load, rainflow counted, Wöhler exponent m = 4,
                            equivalent to N_eq = duration [s] cycles (1 Hz) [pu]
Fault ride-through, per clearing and (the figures) the worst over the run's clearings (none: 0; see fault_recovery):
  p_recovery_s              from clearing until p_e is back within 10 % of its pre-fault value (mean over the 1 s
                            before the fault) and stays there for 1 s [s] (inf: never, before the next fault or
                            the end)
  post_fault_osc_pct        half the peak-to-peak of p_e in any 1 s window from clearing + 2 s to clearing + 10 s
                            (or the next fault, or the end), in % of the rating
  v_pcc_recovery_s          from clearing until |V_pcc| is >= 0.9 pu and stays there for 1 s [s] (inf: never)
Timing (from the nodes' final stats): per node deadline_misses, stale_inputs, latency_us_p50/p99.
Synchronous machines (from hil/<run>/tsa/machines, when present): damping ratio of the relative speeds after the
last fault is cleared (a damped-sinusoid fit).
"""
from __future__ import annotations

import json
import math
import sys

import numpy as np

from hil.runtime import integrity, mcapio

OMEGA_LIMIT_PU = 1.25
RATED_OMEGA_PU = 1.2
WOEHLER_M = 4.0
FAULT_TAIL_S = 1.0
# fault ride-through figures (issue 27): the recovery band, how long a recovery must hold, the oscillation windows
P_BAND = 0.10
HOLD_S = 1.0
OSC_FROM_S, OSC_TO_S, OSC_WINDOW_S = 2.0, 10.0, 1.0
V_RECOVERED_PU = 0.9


def time_above(t_s: np.ndarray, y: np.ndarray, limit: float) -> float:
    """Seconds with y > limit (sample-and-hold over the sample intervals)."""
    if len(t_s) < 2:
        return 0.0
    dt = np.diff(t_s)
    return float(np.sum(dt[y[:-1] > limit]))


def damage_equivalent_load(y: np.ndarray, duration_s: float, m: float = WOEHLER_M) -> float:
    """DEL = (sum n_i S_i^m / N_eq)^(1/m), ranges S_i rainflow-counted (ASTM E1049), N_eq = duration [s] (1 Hz)."""
    import rainflow

    if len(y) < 3 or duration_s <= 0:
        return 0.0
    s = sum(n * rng ** m for rng, n in rainflow.count_cycles(np.asarray(y, dtype=float)))
    return float((s / duration_s) ** (1.0 / m))


def damping_ratio(t_s: np.ndarray, y: np.ndarray) -> dict:
    """Fit y = c + A e^(-sigma t) cos(w t + phi) (least squares); return zeta = sigma / sqrt(sigma^2 + w^2), f [Hz]."""
    from scipy.optimize import curve_fit

    t = np.asarray(t_s, float) - t_s[0]
    y = np.asarray(y, float)
    if len(t) < 20 or np.ptp(y) == 0:
        return {"zeta": math.nan, "f_hz": math.nan}
    yc = y - np.mean(y)
    spec = np.abs(np.fft.rfft(yc * np.hanning(len(yc))))
    freqs = np.fft.rfftfreq(len(yc), d=np.median(np.diff(t)))
    f0 = freqs[1 + np.argmax(spec[1:])] if len(spec) > 1 else 1.0

    def model(tt, c, a, sigma, w, phi):
        return c + a * np.exp(-sigma * tt) * np.cos(w * tt + phi)

    try:
        p, _ = curve_fit(model, t, y, p0=[np.mean(y), np.ptp(y) / 2, 0.3, 2 * math.pi * max(f0, 0.05), 0.0],
                         maxfev=20000)
    except (RuntimeError, ValueError):
        return {"zeta": math.nan, "f_hz": math.nan}
    sigma, w = p[2], abs(p[3])
    return {"zeta": float(sigma / math.hypot(sigma, w)), "f_hz": float(w / (2 * math.pi))}


def fault_windows(events: list[tuple[float, str]]) -> list[tuple[float, float]]:
    """[(t_on, t_clear + FAULT_TAIL_S)] from 'fault_applied' / 'fault_cleared' events."""
    wins, on = [], None
    for t, code in sorted(events):
        if code == "fault_applied":
            on = t
        elif code == "fault_cleared" and on is not None:
            wins.append((on, t + FAULT_TAIL_S))
            on = None
    if on is not None:
        wins.append((on, math.inf))
    return wins


def fault_clearings(events: list[tuple[float, str]]) -> list[tuple[float, float]]:
    """[(t_on, t_clear)] of every fault that was cleared, from 'fault_applied' / 'fault_cleared' events."""
    return [(a, z - FAULT_TAIL_S) for a, z in fault_windows(events) if math.isfinite(z)]


def settle_time(t: np.ndarray, ok: np.ndarray, t0: float, t1: float, dwell_s: float = HOLD_S) -> float:
    """Seconds from t0 to the first sample from which `ok` holds at every sample for dwell_s, within [t0, t1]
    (inf: it never does before t1)."""
    sel = t >= t0
    ts, good = t[sel], ok[sel]
    run_end = np.full(len(ts), -np.inf)     # time of the last sample of the run of good samples each sample starts
    last = -np.inf
    for i in range(len(ts) - 1, -1, -1):
        if not good[i]:
            last = -np.inf
        elif last == -np.inf:
            last = ts[i]
        run_end[i] = last
    for i in range(len(ts)):
        if ts[i] + dwell_s > t1 + 1e-9:
            break
        if run_end[i] >= ts[i] + dwell_s - 1e-9:
            return float(ts[i] - t0)
    return math.inf


def max_half_ptp(t: np.ndarray, y: np.ndarray, t0: float, t1: float, window_s: float = OSC_WINDOW_S) -> float:
    """Largest half peak-to-peak of y over the 1 s windows [a, a + window_s] in [t0, t1], windows started at every
    sample (0 when no window fits)."""
    sel = (t >= t0) & (t <= t1)
    ts, ys = t[sel], y[sel]
    worst = 0.0
    for i in range(len(ts)):
        if ts[i] + window_s > t1 + 1e-9:
            break
        w = ys[i:np.searchsorted(ts, ts[i] + window_s + 1e-9)]
        worst = max(worst, 0.5 * float(np.ptp(w)))
    return worst


def ride_through(t: np.ndarray, pe_mw: np.ndarray, v_pcc_pu: np.ndarray, rated_mw: float,
                 clearings: list[tuple[float, float]]) -> list[dict]:
    """Per cleared fault (t_on, t_clear): the pre-fault power, the power and PCC-voltage recovery times and the
    post-fault oscillation (module docstring; issue 27's acceptance: recovery <= 1 s, oscillation <= 5 % of rating,
    voltage <= 0.5 s)."""
    out = []
    for i, (t_on, t_clear) in enumerate(clearings):
        pre = (t >= t_on - 1.0) & (t < t_on)
        p_pre = float(np.mean(pe_mw[pre])) if pre.any() else math.nan
        t_last = float(t[-1]) if len(t) else t_clear
        end = min(clearings[i + 1][0] if i + 1 < len(clearings) else math.inf, t_last)
        p_ok = np.abs(pe_mw - p_pre) <= P_BAND * abs(p_pre)      # NaN (no pre-fault samples): never
        osc_to = min(t_clear + OSC_TO_S, end)
        out.append({"t_on_s": t_on, "t_clear_s": t_clear, "p_pre_mw": p_pre,
                    "p_recovery_s": settle_time(t, p_ok, t_clear, end),
                    "v_pcc_recovery_s": settle_time(t, v_pcc_pu >= V_RECOVERED_PU, t_clear, end),
                    "post_fault_osc_pct": (100.0 * max_half_ptp(t, pe_mw, t_clear + OSC_FROM_S, osc_to) / rated_mw
                                           if osc_to >= t_clear + OSC_FROM_S + OSC_WINDOW_S else math.nan)})
    return out


def turbine_metrics(t: np.ndarray, b: dict[str, np.ndarray], rated_mw: float, omega_ref: np.ndarray | None,
                    windows: list[tuple[float, float]], clearings: list[tuple[float, float]] | None = None) -> dict:
    """The per-turbine figures (module docstring) of one turbine's samples t (s) and fields b; clearings: the cleared
    faults (t_on, t_clear) for the ride-through figures."""
    om, pe, pitch = b["omega_r_pu"], b["p_e_mw"], b["pitch_deg"]
    dt = np.diff(t)
    rate = np.abs(np.diff(pitch)) / np.where(dt > 0, dt, np.inf) if len(t) > 1 else np.zeros(1)
    outside = np.ones(len(t), bool)
    for a, z in windows:
        outside &= ~((t >= a) & (t <= z))
    err = om - (omega_ref if omega_ref is not None and len(omega_ref) == len(om) else RATED_OMEGA_PU)
    torque = b.get("t_shaft_pu", b["t_mech_pu"])
    duration = float(t[-1] - t[0]) if len(t) > 1 else 0.0
    out = {
        "omega_r_max_pu": float(om.max()), "s_above_1_25_pu": time_above(t, om, OMEGA_LIMIT_PU),
        "p_e_max_mw": float(pe.max()),
        "p_e_max_mw_outside_fault": float(pe[outside].max()) if outside.any() else math.nan,
        "s_above_rated": time_above(t, pe, rated_mw),
        "pitch_rate_max_deg_s": float(rate.max()) if len(rate) else 0.0,
        "pitch_travel_deg": float(np.sum(np.abs(np.diff(pitch)))),
        "t_mech_max_pu": float(b["t_mech_pu"].max()),
        "v_pcc_min_pu": float(b["v_pcc_pu"].min()), "v_pcc_max_pu": float(b["v_pcc_pu"].max()),
        "speed_error_rms_pu": float(np.sqrt(np.mean(err ** 2))),
        "shaft_del_pu": damage_equivalent_load(torque, duration),
        "rated_mw": rated_mw, "samples": int(len(t)), "duration_s": duration,
    }
    frt = ride_through(t, pe, b["v_pcc_pu"], rated_mw, clearings or [])
    for k in ("p_recovery_s", "post_fault_osc_pct", "v_pcc_recovery_s"):
        vals = [f[k] for f in frt if not math.isnan(f[k])]
        out[k] = max(vals) if vals else 0.0
    out["fault_recovery"] = frt
    return out


def metrics(path) -> dict:
    """All metrics of one recording (see the module docstring for each field)."""
    turb: dict[str, dict[str, list]] = {}
    ref: dict[str, dict[int, float]] = {}
    events: list[tuple[float, str]] = []
    final: dict[str, dict] = {}
    machines: list[tuple[float, np.ndarray]] = []
    controller = None
    try:
        run_id = mcapio.run_metadata(path).get("run_id")
    except mcapio.RecordingError:
        run_id = None
    for topic, _, msg in mcapio.iter_messages(path):
        parts = topic.split("/")
        if (run_id and msg.run != run_id) or (len(parts) > 2 and msg.src != parts[2]):
            continue   # another run's or a rogue sender's message (recorded as it came): not this run's figures
        if msg.type == "turbine":
            d = turb.setdefault(parts[-1], {"k": [], "t_s": []})
            d["k"].append(msg.k)
            d["t_s"].append(msg.t_s)
            for f, v in msg.body.items():
                d.setdefault(f, []).append(v)
        elif msg.type == "controller_telemetry":
            ref.setdefault(parts[-1], {})[msg.k] = msg.body["omega_ref_pu"]
        elif msg.type == "event":
            events.append((msg.t_s, msg.body["code"]))
        elif msg.type == "stats" and msg.body["final"]:
            final[parts[2]] = msg.body
        elif msg.type == "tsa_machines":
            machines.append((msg.t_s, np.asarray(msg.body["speed_pu"])))
    try:
        cfg = mcapio.run_metadata(path)["config"]
        controller = next((p.get("controller", p["kind"]) for p in cfg["nodes"].values()
                           if p["kind"] in ("controller", "external")), "none")
    except (mcapio.RecordingError, KeyError):
        cfg = {}
    windows = fault_windows(events)
    chk = integrity.check(path)
    out: dict = {"recording": str(path), "controller": controller, "turbines": {}, "fault_windows_s": windows,
                 "timing": {}, "integrity": {"ok": chk.ok, "problems": chk.problems,
                                             "timing": (chk.verdict or {}).get("timing", {})}}
    for w, d in sorted(turb.items()):
        t = np.asarray(d["t_s"])
        b = {f: np.asarray(v, float) for f, v in d.items() if f not in ("k", "t_s")}
        r = ref.get(w)
        om_ref = np.array([r.get(k, math.nan) for k in d["k"]]) if r else None
        if om_ref is not None and np.isnan(om_ref).any():
            om_ref = None
        out["turbines"][w] = turbine_metrics(t, b, float(b["rated_mw"][0]), om_ref, windows, fault_clearings(events))
    for n, st in sorted(final.items()):
        out["timing"][n] = {k: st[k] for k in ("steps", "deadline_misses", "stale_inputs", "latency_us_p50",
                                                "latency_us_p99", "compute_us_p99", "lateness_us_p99")}
        out["timing"][n]["rejected"] = sum(st["rejected"].values())
    if machines and windows and math.isfinite(windows[-1][1]):
        t_clear = windows[-1][1] - FAULT_TAIL_S
        tm = np.array([t for t, _ in machines])
        sp = np.array([s for _, s in machines])
        sel = tm > t_clear
        if sel.sum() > 20 and sp.shape[1] >= 2:
            rel = sp[sel] - sp[sel][:, :1]
            out["sync_machines"] = {f"rel_speed_{i}_to_0": damping_ratio(tm[sel], rel[:, i]) for i in range(1, sp.shape[1])}
    return out


def cmd_metrics(args) -> int:
    try:
        integrity.require(args.file, force=getattr(args, "force", False), what="hil metrics")
        res = metrics(args.file)
    except mcapio.RecordingError as e:
        print(f"hil metrics: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res, default=lambda x: None if isinstance(x, float) and not math.isfinite(x) else str(x)))
        return 0
    print(f"{res['recording']} (controller {res['controller']})")
    for w, m in res["turbines"].items():
        print(f"  {w}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in m.items()
                                     if k != "fault_recovery"))
        for f in m["fault_recovery"]:
            print(f"  {w} fault {f['t_on_s']:.3f}-{f['t_clear_s']:.3f} s: pre-fault {f['p_pre_mw']:.1f} MW, power back "
                  f"within {100 * P_BAND:.0f} % after {f['p_recovery_s']:.3f} s, |V_pcc| >= {V_RECOVERED_PU} pu after "
                  f"{f['v_pcc_recovery_s']:.3f} s, oscillation from +{OSC_FROM_S:g} s "
                  + (f"{f['post_fault_osc_pct']:.2f} % of rating" if math.isfinite(f['post_fault_osc_pct']) else
                     f"not measured (the run ends less than {OSC_FROM_S + OSC_WINDOW_S:g} s after clearing)"))
    for n, st in res["timing"].items():
        print(f"  timing {n}: " + ", ".join(f"{k} {v:.4g}" if isinstance(v, float) else f"{k} {v}" for k, v in st.items()))
    for k, v in res.get("sync_machines", {}).items():
        print(f"  {k}: zeta {v['zeta']:.3f} at {v['f_hz']:.3f} Hz")
    tv = res["integrity"]["timing"]
    if tv and not tv.get("within_bounds", True):
        print(f"  OUTSIDE ITS TIMING BOUNDS: {tv['deadline_miss_pct']:.3f} % deadline misses (bound "
              f"{tv['max_deadline_miss_pct']} %), {tv['stale_pct']:.3f} % stale inputs (bound {tv['max_stale_pct']} %)")
    for p in res["integrity"]["problems"]:
        print(f"  FLAGGED: {p}")
    return 0
