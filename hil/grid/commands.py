"""CLI commands of hil.grid: `register(sub)` adds top-level commands, `register_bench(sub)` adds `hil bench ...` targets.

  hil powerflow CASE [--wind on|off] [--no-q-limits] [--json]
  hil modes CASE [--excitation manual|case] [--pss on|off] [--governor case|off|NAME] [--wind on|off] [--json]
  hil simulate CASE --events FILE --duration S --out FILE [--dt S] [--governor case|off|NAME] [--json]
  hil bench tsa [--case kundur|ieee39|all] [--dt S] [--duration S] [--json]
"""
from __future__ import annotations

import json
import sys
import time


def _case_args(p):
    p.add_argument("case", help="built-in case name (kundur, ieee39) or path to a JSON case file (docs/grid.md)")
    p.add_argument("--wind", choices=("on", "off"), default="on", help="include the case's wind farms (default on)")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _load(args):
    from .case import load_case, with_governors
    case = load_case(args.case, wind=args.wind == "on")
    if getattr(args, "governor", "case") != "case":
        case = with_governors(case, args.governor, "--governor")
    return case


def cmd_powerflow(args) -> int:
    from .powerflow import solve_powerflow
    from .case import CaseError
    try:
        case = _load(args)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    pf = solve_powerflow(case, enforce_q_limits=not args.no_q_limits)
    if args.json:
        print(json.dumps(dict(case=case.name, base_mva=case.base_mva, **pf.to_dict())))
        return 0 if pf.converged else 1
    print(f"{case.name}: {'converged' if pf.converged else 'NOT converged'} in {pf.iterations} iterations, "
          f"mismatch {pf.mismatch_pu:.2e} pu" + (f", PV->PQ at buses {pf.pv_to_pq}" if pf.pv_to_pq else ""))
    print(f"{'bus':>5} {'vm_pu':>8} {'va_deg':>9} {'p_inj_mw':>10} {'q_inj_mvar':>11}")
    for b, m, a, p, q in zip(pf.bus_ids, pf.vm_pu, pf.va_deg, pf.p_inj_mw, pf.q_inj_mvar):
        print(f"{b:>5} {m:8.4f} {a:9.3f} {p:10.2f} {q:11.2f}")
    print(f"{'gen':>5} {'bus':>5} {'p_mw':>9} {'q_mvar':>9}")
    for n, b, p, q in zip(pf.gen_names, pf.gen_bus, pf.gen_p_mw, pf.gen_q_mvar):
        print(f"{n:>5} {b:>5} {p:9.2f} {q:9.2f}")
    return 0 if pf.converged else 1


def cmd_modes(args) -> int:
    from .smallsignal import analyse
    from .tsa import TransientSimulator
    from .case import CaseError
    try:
        case = _load(args)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    sim = TransientSimulator.from_case(case, excitation=args.excitation, pss=args.pss)
    lam, modes = analyse(sim)
    out = {"case": case.name, "excitation": args.excitation, "pss": args.pss, "governor": args.governor,
           "wind": args.wind, "n_states": int(lam.size), "max_real_part_per_s": float(max(lam.real)),
           "electromechanical_modes": [m.to_dict() for m in modes]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{case.name}: excitation {args.excitation}, PSS {args.pss}, governors {args.governor}, wind {args.wind}; "
          f"{lam.size} states")
    print(f"{'freq_hz':>8} {'damping':>8} {'real_1/s':>9} {'imag_rad/s':>10}  dominant machines")
    for m in modes:
        print(f"{m.freq_hz:8.3f} {m.damping_ratio:8.4f} {m.eigenvalue.real:9.4f} {m.eigenvalue.imag:10.4f}  "
              f"{', '.join(m.dominant_machines)}")
    return 0


def load_events(path: str) -> list:
    """Events file: JSON list or {"events": [...]}; each event has t_s and type (fault, clear_fault, trip_line,
    load_step); a fault may carry clear_after_s (adds the clearing event) and trip_on_clear [{from, to, circuit}]."""
    with open(path) as fh:
        raw = json.load(fh)
    evs = raw["events"] if isinstance(raw, dict) else raw
    out = []
    for i, e in enumerate(evs):
        if "t_s" not in e or "type" not in e:
            raise ValueError(f"{path}: events[{i}] needs t_s and type")
        e = dict(e)
        clear = e.pop("clear_after_s", None)
        trips = e.pop("trip_on_clear", [])
        out.append(e)
        if clear is not None and e["type"] == "fault":
            out.append({"t_s": e["t_s"] + clear, "type": "clear_fault", "bus": e["bus"]})
            for t in trips:
                out.append(dict(t, t_s=e["t_s"] + clear, type="trip_line"))
    return out


def write_mcap(tr, path: str, case_name: str, events: list, options: dict) -> None:
    """A TSA trajectory as a recording like any co-simulation's (tsa_machines, tsa_buses and event messages on
    hil/simulate/tsa/...), so `hil view`, `hil metrics` and `hil replay` read it. CLI glue: the engine stays pure."""
    import numpy as np

    from hil.runtime import wire
    from hil.runtime import messages  # noqa: F401
    from hil.runtime.recorder import McapRecorder, versions

    run = "simulate"
    rec = McapRecorder(path, {"run_id": run, "mode": "tsa", "case": case_name,
                              "config_json": json.dumps({"simulate": {k: str(v) for k, v in options.items()}}),
                              "versions_json": json.dumps(versions())})
    t_wall = time.time_ns()
    names = ",".join(tr.machine_names)
    buses = ",".join(map(str, tr.bus_ids))
    evs = sorted(events, key=lambda e: e.get("t_s", 0.0))
    for k, t in enumerate(tr.t_s):
        ns = t_wall + int(t * 1e9)
        while evs and evs[0].get("t_s", 0.0) <= t:
            ev = evs.pop(0)
            code = {"fault": "fault_applied", "clear_fault": "fault_cleared"}.get(ev.get("type"), str(ev.get("type")))
            m = wire.Message("event", {"level": "info", "code": code, "text": json.dumps(ev)}, run=run, src="tsa",
                             k=k, t_s=float(t), wall_ns=ns, seq=k + 1)
            rec.write(f"hil/{run}/tsa/event", wire.encode(m), ns)
        body = {"names": names, "speed_pu": tr.x[k, :, 1], "delta_rad": tr.x[k, :, 0],
                "p_e_pu": np.zeros(len(tr.machine_names))}
        rec.write(f"hil/{run}/tsa/machines", wire.encode(wire.Message("tsa_machines", body, run=run, src="tsa", k=k,
                                                                      t_s=float(t), wall_ns=ns, seq=k + 1)), ns)
        v = tr.v_bus[k]
        body = {"names": buses, "v_mag_pu": np.abs(v), "v_ang_rad": np.angle(v)}
        rec.write(f"hil/{run}/tsa/buses", wire.encode(wire.Message("tsa_buses", body, run=run, src="tsa", k=k,
                                                                   t_s=float(t), wall_ns=ns, seq=k + 1)), ns)
    rec.close()


def cmd_simulate(args) -> int:
    from .tsa import TransientSimulator
    from .case import CaseError
    try:
        case = _load(args)
    except CaseError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    events = load_events(args.events) if args.events else []
    sim = TransientSimulator.from_case(case, dt_s=args.dt, excitation=args.excitation, pss=args.pss)
    t0 = time.perf_counter()
    tr = sim.simulate(args.duration, events)
    wall = time.perf_counter() - t0
    fmt = "csv"
    if args.out:
        if args.out.endswith(".mcap"):
            fmt = "mcap"
            write_mcap(tr, args.out, case.name, events, vars(args))
        else:
            tr.to_csv(args.out)
    out = {"case": case.name, "duration_s": args.duration, "dt_s": args.dt, "events": len(events), "out": args.out,
           "format": fmt, "wall_s": wall, "speedup_x_realtime": args.duration / wall,
           "newton_iterations": sim.newton_iterations, "failed_steps": sim.failed_steps,
           "final_omega_pu": {n: float(tr.x[-1, k, 1]) for k, n in enumerate(tr.machine_names)}}
    if args.json:
        print(json.dumps(out))
    else:
        print(f"{case.name}: simulated {args.duration} s at dt {args.dt} s in {wall:.2f} s "
              f"({out['speedup_x_realtime']:.1f}x real time), {len(events)} events, failed steps {sim.failed_steps}"
              + (f"; wrote {args.out}" if args.out else ""))
    return 0 if sim.failed_steps == 0 else 1


def bench_tsa(args) -> int:
    """Wall-clock figures: full-system TSA at the given step with a bus fault (Kundur bus 8, IEEE 39 bus 16, 50 ms),
    and the cost of one co-simulation advance() call."""
    from .tsa import TransientSimulator
    cases = ("kundur", "ieee39") if args.case == "all" else (args.case,)
    fault_bus = {"kundur": 8, "ieee39": 16}
    res = {"dt_s": args.dt, "duration_s": args.duration}
    for c in cases:
        sim = TransientSimulator.from_case(c, dt_s=args.dt)
        sim.simulate(0.05)   # warm up (compiled kernels, first Jacobian)
        b = fault_bus.get(c, sim.net.bus_ids[len(sim.net.bus_ids) // 2])
        ev = [{"t_s": 1.0, "type": "fault", "bus": b}, {"t_s": 1.05 if c != "kundur" else 1.1, "type": "clear_fault", "bus": b}]
        sim = TransientSimulator.from_case(c, dt_s=args.dt)
        t0 = time.perf_counter()
        sim.simulate(args.duration, ev)
        wall = time.perf_counter() - t0
        n_adv = 2000
        t1 = time.perf_counter()
        for _ in range(n_adv):
            sim.advance(dt_s=args.dt, injections=None)
        adv = (time.perf_counter() - t1) / n_adv
        res[c] = {"wall_s": wall, "speedup_x_realtime": args.duration / wall, "steps": int(round(args.duration / args.dt)),
                  "us_per_step": wall / (args.duration / args.dt) * 1e6, "advance_call_us": adv * 1e6,
                  "newton_iterations_per_step": sim.newton_iterations / (args.duration / args.dt + n_adv),
                  "jacobian_refreshes": int(sim.jac_state[1]), "n_unknowns": int(sim.act.size + 2 * sim.nb),
                  "failed_steps": sim.failed_steps}
    if args.json:
        print(json.dumps(res))
        return 0
    for c in cases:
        r = res[c]
        print(f"{c:8s} dt {args.dt * 1e3:.1f} ms: {r['speedup_x_realtime']:7.1f}x real time "
              f"({r['us_per_step']:.1f} us/step, {r['n_unknowns']} unknowns, {r['jacobian_refreshes']} Jacobian "
              f"refreshes), advance() {r['advance_call_us']:.1f} us/call")
    return 0


def register(sub):
    """Add this package's top-level commands to the argparse subparsers `sub`."""
    p = sub.add_parser("powerflow", help="Newton-Raphson power flow of a grid case")
    _case_args(p)
    p.add_argument("--no-q-limits", action="store_true", help="do not switch PV buses to PQ at reactive limits")
    p.set_defaults(func=cmd_powerflow)

    p = sub.add_parser("modes", help="electromechanical modes (small-signal analysis) of a grid case")
    _case_args(p)
    p.add_argument("--excitation", choices=("manual", "case"), default="case")
    p.add_argument("--pss", choices=("on", "off"), default="off")
    p.add_argument("--governor", default="case", help="governors: 'case' (as the case gives them), 'off', or the "
                   "name of a governor_types entry put on every machine (e.g. tgov1_typical for kundur)")
    p.set_defaults(func=cmd_modes)

    p = sub.add_parser("simulate", help="full-system phasor transient-stability run of a grid case")
    _case_args(p)
    p.add_argument("--events", help="JSON events file (docs/grid.md)")
    p.add_argument("--duration", type=float, required=True, help="simulated time, s")
    p.add_argument("--out", help="output file (.csv)")
    p.add_argument("--dt", type=float, default=0.001, help="integration step, s (default 0.001)")
    p.add_argument("--excitation", choices=("manual", "case"), default="case")
    p.add_argument("--pss", choices=("case", "on", "off"), default="case")
    p.add_argument("--governor", default="case", help="governors: 'case' (as the case gives them), 'off', or the "
                   "name of a governor_types entry put on every machine (e.g. tgov1_typical for kundur)")
    p.set_defaults(func=cmd_simulate)


def register_bench(sub):
    """Add this package's benchmark targets to the `hil bench` subparsers `sub`."""
    p = sub.add_parser("tsa", help="transient-stability engine speed versus real time")
    p.add_argument("--case", default="all", help="kundur, ieee39, all or a case file")
    p.add_argument("--dt", type=float, default=0.001, help="step, s")
    p.add_argument("--duration", type=float, default=10.0, help="simulated time, s")
    p.add_argument("--json", action="store_true")
    p.set_defaults(func=bench_tsa)
