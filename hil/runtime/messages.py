"""Message types of the runtime and the public turbine/pitch interface (see docs/protocol.md).

Physics packages register their own types next to their nodes; every type lives in `hil.runtime.wire.MESSAGE_TYPES`.
"""
from __future__ import annotations

import numpy as np

from hil.runtime.wire import Field, MessageType, register


def phasor_rows(z) -> np.ndarray:
    """Complex phasors -> the wire's (N, 2) rows [re, im] (a complex128 array is pairs of float64 in memory: a view,
    copied once)."""
    return np.array(z, dtype=np.complex128).reshape(-1).view(np.float64).reshape(-1, 2)


def rows_phasor(r) -> np.ndarray:
    """The wire's (N, 2) rows [re, im] -> complex phasors."""
    r = np.asarray(r, dtype=np.float64)
    if r.ndim != 2 or r.shape[1] != 2:
        raise ValueError(f"phasor rows must have shape (N, 2), got {r.shape}")
    return np.ascontiguousarray(r).view(np.complex128).reshape(-1)

STATS = register(MessageType("stats", {
    "state": Field("str", "", "lifecycle state: configure | ready | run | stop"),
    "mode": Field("str", "", "realtime | lockstep"),
    "final": Field("bool", "", "true on the last stats message of a node, whose figures cover the whole run"),
    "steps": Field("i64", "", "steps computed (clock node) or requests handled (other nodes)"),
    "compute_us_p50": Field("f64", "us", "compute time per step, median"),
    "compute_us_p99": Field("f64", "us", "compute time per step, 99th percentile"),
    "compute_us_max": Field("f64", "us", "compute time per step, maximum"),
    "latency_us_p50": Field("f64", "us", "input latency (receive wall time - publisher wall_ns), median"),
    "latency_us_p99": Field("f64", "us", "input latency, 99th percentile"),
    "lateness_us_p50": Field("f64", "us", "pacer wake-up after the step deadline, median (realtime clock node)"),
    "lateness_us_p99": Field("f64", "us", "pacer lateness, 99th percentile"),
    "lateness_us_max": Field("f64", "us", "pacer lateness, maximum"),
    "deadline_misses": Field("i64", "", "steps whose compute ended after the next step's deadline"),
    "stale_inputs": Field("i64", "", "inputs due at a step that had not arrived (held last value)"),
    "rejected": Field("map", "", "dropped messages per reason (see wire.REASONS)"),
    "published": Field("map", "", "messages published per signal"),
    "received": Field("map", "", "messages accepted per signal key"),
    "impaired": Field("map", "", "robustness tests: received samples dropped / delayed / duplicated / reordered",
                      optional=True),
    "run_wall_s": Field("f64", "s", "clock node: wall time from the first to the last step", optional=True),
    "waiting_for": Field("str", "", "lockstep clock: the input it is waiting for now, '<node>/<signal>@<step>' "
                         "('' = none)", optional=True),
    "waiting_s": Field("f64", "s", "lockstep clock: how long that wait has lasted", optional=True, lo=0.0),
    "nondeterministic_from_k": Field("i64", "", "lockstep clock: a node was lost and the run went on (run.keep_going) "
                                     "from this step; results are not deterministic from here (-1: none)",
                                     optional=True, lo=-1),
    "lost": Field("str", "", "clock: comma-separated nodes lost during the run (process gone or link closed)",
                  optional=True),
    "physics_us_total": Field("f64", "us", "time spent in the physics object's calls (study area, TSA equivalent, "
                              "FDNE monitor, controller law), summed over the run: the physics share of the CPU",
                              optional=True, lo=0.0),
    "physics_calls": Field("i64", "", "number of those calls", optional=True, lo=0),
    "finals_recorded": Field("str", "", "recorder: comma-separated nodes whose final stats are in its file (a node "
                             "closes its session once its recorders say so)", optional=True),
}, "per-node timing and health, about 10 Hz, on hil/<run>/<node>/stats"))

CONTROL = register(MessageType("control", {
    "cmd": Field("str", "", "stop: the run is over, nodes drain and exit"),
    "reason": Field("str", "", "why (e.g. 'duration reached', 'interrupted')"),
}, "run control from the clock node or the launcher, on hil/<run>/<node>/control"))

EVENT = register(MessageType("event", {
    "level": Field("str", "", "info | warning | error"),
    "code": Field("str", "", "short machine-readable code, e.g. 'fault_applied', 'fallback'"),
    "text": Field("str", "", "human-readable description"),
}, "discrete events worth recording, on hil/<run>/<node>/event"))

TURBINE = register(MessageType("turbine", {
    "omega_r_pu": Field("f64", "pu", "generator rotor speed (1 pu = synchronous)", lo=0.0, hi=20.0),
    "p_e_mw": Field("f64", "MW", "electrical active power delivered at the PCC"),
    "q_mvar": Field("f64", "Mvar", "reactive power delivered at the PCC", optional=True),
    "rated_mw": Field("f64", "MW", "rated active power of the (aggregated) turbine", lo=0.0),
    "pitch_deg": Field("f64", "deg", "applied blade pitch angle (servo output)", lo=-10.0, hi=95.0),
    "t_mech_pu": Field("f64", "pu", "aerodynamic (mechanical) torque on the turbine base"),
    "t_shaft_pu": Field("f64", "pu", "low-speed shaft torque of the two-mass drive train", optional=True),
    "v_pcc_pu": Field("f64", "pu", "PCC positive-sequence voltage magnitude", lo=0.0),
    "v_pcc_ang_rad": Field("f64", "rad", "PCC positive-sequence voltage angle"),
    "v_b_mag_pu": Field("f64", "pu", "boundary-bus positive-sequence voltage magnitude", lo=0.0),
    "v_b_ang_rad": Field("f64", "rad", "boundary-bus positive-sequence voltage angle"),
    "x_pu": Field("f64", "pu", "reactance between PCC and boundary bus, on x_base_mva", lo=0.0),
    "x_base_mva": Field("f64", "MVA", "MVA base of x_pu (the EMT study area's system base)", lo=0.0,
                        optional=True),
}, "turbine measurements at the controller rate, on hil/<run>/emt/turbine/<wtg>"))

PITCH_CMD = register(MessageType("pitch_cmd", {
    "pitch_cmd_deg": Field("f64", "deg", "pitch angle command; the turbine servo clamps to its limits and 10 deg/s"),
}, "pitch command, one per turbine, on hil/<run>/controller/pitch/<wtg>"))

# --- co-simulation exchange (EMT <-> TSA, EMT <-> FDNE); N = number of boundary buses, in the scenario's order
BOUNDARY = register(MessageType("boundary", {
    "v_pu": Field("f64[]", "pu", "positive-sequence boundary voltage phasors, rows [re, im] (RMS, phase a, "
                  "synchronous frame), one row per boundary bus", shape=(None, 2)),
    "i_pu": Field("f64[]", "pu", "positive-sequence current from the study area into the external network, rows "
                  "[re, im]", shape=(None, 2)),
    "y_fdne_pu": Field("f64[]", "pu", "after an FDNE update: the admittance Y_fdne(f0) of the FDNE the EMT uses in "
                       "this exchange, N x N row-major as N*N rows [re, im]; the TSA returns I_N = i_b - Y_fdne(f0) "
                       "V_b with it (absent: the equivalent's own FDNE, as before any update)", shape=(None, 2),
                       optional=True),
}, "boundary phasors every exchange, on hil/<run>/emt/@x/boundary (request to the TSA node; recorded as "
   "hil/<run>/emt/boundary)", exchange=True))

NORTON = register(MessageType("norton", {
    "i_norton_pu": Field("f64[]", "pu", "Norton source current phasors I_N of the external equivalent, rows [re, im]; "
                         "i_b = Y_fdne V_b + I_N", shape=(None, 2)),
}, "reply of the TSA node to each boundary message, on hil/<run>/tsa/@x/norton (recorded as hil/<run>/tsa/norton)",
   exchange=True))

TAP = register(MessageType("tap", {
    "signals": Field("str", "", "comma-separated signal names, one per payload (e.g. 'boundary,boundary,...')"),
    "payloads": Field("bin[]", "", "the exchange messages this node published since its last tap, as sent"),
}, "copies of a node's exchange messages (types with exchange = true) in batches, for the recorder, on "
   "hil/<run>/<node>/tap; the recorder writes each payload on hil/<run>/<node>/<signal>"))

VI_BLOCK = register(MessageType("vi_block", {
    "v_pu": Field("f64[]", "pu", "instantaneous phase-to-ground boundary voltages of the exchange, shape "
                  "(steps, N, 3) (pu of the phase base voltage kV/sqrt3)", shape=(None, None, 3)),
    "i_pu": Field("f64[]", "pu", "instantaneous boundary currents into the external network, (steps, N, 3)",
                  shape=(None, None, 3)),
    "dt_s": Field("f64", "s", "EMT time step", lo=1e-7, hi=1e-2),
}, "per-step boundary samples of the exchanges since the last block, every fdne_reply_every exchanges (10), on "
   "hil/<run>/emt/vi (request to the FDNE node)"))

FDNE_STATUS = register(MessageType("fdne_status", {
    "err_rms_pu": Field("f64", "pu", "RMS of (measured - FDNE-predicted) boundary current over the block, its "
                        "fundamental-frequency part (the TSA's Norton current) removed"),
    "i_rms_pu": Field("f64", "pu", "RMS of the measured boundary current over the block"),
    "model": Field("str", "", "name of the FDNE model in use"),
    "updated": Field("bool", "", "true: a new model follows in a and b (FDNE `index`); apply it from step k + delay"),
    "index": Field("i64", "", "FDNE index the update is for", lo=0, optional=True),
    "a": Field("f64[]", "", "denominators a[s, 1..M] of the S sections (common to all ports), shape (S, M)",
               shape=(None, None), optional=True),
    "b": Field("f64[]", "pu", "numerators b[s, 0..M], shape (S, M+1, N, N); I(k) = sum over sections s of "
               "(-sum_i a[s,i] I_s(k-i) + sum_i b[s,i] V(k-i)); a direct-form model is S = 1",
               shape=(None, None, None, None), optional=True),
}, "reply of the FDNE node to each vi_block, on hil/<run>/fdne/status", requires={"updated": ("index", "a", "b")}))

FDNE_MODEL = register(MessageType("fdne_model", {
    "model": Field("str", "", "model name"),
    "index": Field("i64", "", "index of this FDNE among the equivalent's FDNEs (one per group of coupled ports)", lo=0),
    "count": Field("i64", "", "number of FDNEs of the equivalent", lo=1),
    "dt_s": Field("f64", "s", "time step the coefficients are for", lo=1e-7, hi=1e-2),
    "ports": Field("str", "", "comma-separated boundary bus names, the order of the port index"),
    "a": Field("f64[]", "", "denominators of the S sections, shape (S, M) (direct form: S = 1, M = n)",
               shape=(None, None)),
    "b": Field("f64[]", "pu", "numerators of the sections, shape (S, M+1, N, N); the model is their sum",
               shape=(None, None, None, None)),
}, "the FDNE model, one reply per FDNE, answered by the FDNE node's queryable hil/<run>/fdne/model"))

TSA_MACHINES = register(MessageType("tsa_machines", {
    "names": Field("str", "", "comma-separated machine names (aggregates of coherent groups)"),
    "speed_pu": Field("f64[]", "pu", "rotor speeds", shape=(None,)),
    "delta_rad": Field("f64[]", "rad", "rotor angles", shape=(None,)),
    "p_e_pu": Field("f64[]", "pu", "electrical power on the system base", shape=(None,)),
    "efd_pu": Field("f64[]", "pu", "field voltage (exciter output; 0 for a classical machine)", shape=(None,),
                    optional=True),
}, "TSA machine states at the controller rate, on hil/<run>/tsa/machines"))

TSA_BUSES = register(MessageType("tsa_buses", {
    "names": Field("str", "", "comma-separated retained bus names"),
    "v_mag_pu": Field("f64[]", "pu", "bus voltage magnitudes", shape=(None,)),
    "v_ang_rad": Field("f64[]", "rad", "bus voltage angles", shape=(None,)),
}, "retained-bus voltages of the TSA equivalent at the controller rate, on hil/<run>/tsa/buses"))

WIND = register(MessageType("wind", {
    "wind_mps": Field("f64", "m/s", "hub-height wind speed applied to the turbine", lo=0.0, hi=100.0),
}, "wind input at the controller rate, on hil/<run>/emt/wind/<wtg> (never sent to controllers)"))

NORTON_INITIAL = register(MessageType("norton_initial", {
    "i_norton_pu": Field("f64[]", "pu", "Norton currents at the power-flow point, rows [re, im]", shape=(None, 2)),
    "v_pu": Field("f64[]", "pu", "boundary voltages at the power-flow point, rows [re, im]", shape=(None, 2)),
    "ports": Field("str", "", "comma-separated boundary bus names (the row order)"),
}, "the TSA equivalent's initial operating point, answered by the queryable hil/<run>/tsa/initial"))
