"""Pitch controllers with one interface: ``ctrl.step(meas: dict, t_now_s=None) -> dict`` every ``ts_s``.

``meas`` keys (units in the names): ``t_s``, ``omega_r_pu``, ``p_e_mw``, ``rated_mw``, ``pitch_deg`` (applied, i.e.
the servo's measured angle), ``v_pcc_pu``, ``t_mech_pu``, ``v_pcc_mag_pu``, ``v_pcc_ang_rad``, ``v_b_mag_pu``,
``v_b_ang_rad``, ``x_pu``, optionally ``x_base_mva`` (MVA base of x_pu; default: the turbine rating). Each controller needs a subset (``required_keys()``); extra keys are ignored.
No wind-speed input exists anywhere.

Output: ``pitch_cmd_deg`` plus telemetry (always the same keys, always finite; see ``TELEMETRY_KEYS``).
Bad input (missing / non-finite / out-of-range field, timestamp not advancing or older than ``max_age_s``)
never yields a NaN or out-of-range command: the last valid command is held and flagged (``held`` True).
Every command respects [pitch_min_deg, pitch_max_deg] and the rate limit pitch_rate_max_deg_s * ts_s per step.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from hil.validate import ValidationError

from .params import Param, validate
from .pole_placement import design, resample_arx, rs_to_pid
from .rls import RLS
from .speed_ref import omega_ref_closed_form, omega_ref_ge, omega_ref_iterative, pe_from_phasors

# Plausibility ranges of measurement fields (outside -> invalid sample, command held).
MEAS_RANGES = {
    "t_s": (-1e12, 1e12),
    "omega_r_pu": (0.0, 3.0),
    "pitch_deg": (-10.0, 100.0),
    "p_e_mw": (-1e5, 1e5),
    "rated_mw": (1e-6, 1e5),
    "v_pcc_pu": (0.0, 3.0),
    "t_mech_pu": (-10.0, 10.0),
    "v_pcc_mag_pu": (0.0, 3.0),
    "v_pcc_ang_rad": (-1e3, 1e3),
    "v_b_mag_pu": (0.0, 3.0),
    "v_b_ang_rad": (-1e3, 1e3),
    "x_pu": (1e-6, 100.0),
    "x_base_mva": (1e-6, 1e6),
}
PHASOR_KEYS = ("v_pcc_mag_pu", "v_pcc_ang_rad", "v_b_mag_pu", "v_b_ang_rad", "x_pu")

TELEMETRY_KEYS = ("pitch_cmd_deg", "omega_ref_pu", "speed_error_pu", "p_e_pu", "a1", "a2", "b1", "b2",
                  "kp", "ki", "kd", "r1", "alpha", "rel_std_b", "n_updates", "dither_deg", "mode", "held", "clamped", "rate_limited", "flags",
                  "n_invalid", "n_stale", "t_s")

COMMON_PARAMS = {
    "ts_s": Param(0.01, "controller period [s]", lo=1e-4, hi=1.0),
    "pitch_min_deg": Param(0.0, "lower pitch limit [deg]", lo=-5.0, hi=90.0),
    "pitch_max_deg": Param(27.0, "upper pitch limit [deg] (GE 1.5 MW with GE's Cp: 27; the shipped configs give "
                                           "the EMT servo's 45, docs/control.md 5)", lo=0.0, hi=90.0),
    "pitch_rate_max_deg_s": Param(10.0, "pitch rate limit [deg/s]", lo=0.0, hi=100.0, lo_open=True),
    "max_age_s": Param(0.05, "measurements older than this (t_now_s - t_s) are stale [s]", lo=0.0, lo_open=True),
    "max_jump_s": Param(1.0, "a t_s more than this (or 10 ts_s) after the last accepted one is held as a jump, unless "
                        "the next sample confirms the new time [s]", lo=0.0, lo_open=True),
    "initial_pitch_deg": Param(0.0, "command before the first valid measurement [deg]", lo=-5.0, hi=90.0),
}


def _check_limits(p: dict, where: str):
    """Cross-checks of the pitch limits (ValidationError; the caller's `validate` places it at `where`)."""
    if p["pitch_min_deg"] >= p["pitch_max_deg"]:
        raise ValidationError(key="pitch_min_deg", value=p["pitch_min_deg"],
                              problem=f"must be < pitch_max_deg ({p['pitch_max_deg']})",
                              allowed=f"float in [-5.0, {p['pitch_max_deg']}) (below pitch_max_deg)",
                              fix="swap or widen the limits")
    if not p["pitch_min_deg"] <= p["initial_pitch_deg"] <= p["pitch_max_deg"]:
        raise ValidationError(key="initial_pitch_deg", value=p["initial_pitch_deg"],
                              problem="must lie in [pitch_min_deg, pitch_max_deg]",
                              allowed=f"float in [{p['pitch_min_deg']}, {p['pitch_max_deg']}]",
                              fix="set it inside the pitch limits")


class Notch:
    """Second-order notch ``(s^2 + w0^2) / (s^2 + 2 zeta w0 s + w0^2)`` discretised by the bilinear transform prewarped
    at w0 (zero gain exactly at f0_hz, unit gain at DC): one sample in, one out. ``reset`` starts it in steady state."""

    def __init__(self, f0_hz: float, zeta: float, ts_s: float):
        w0 = 2.0 * math.pi * f0_hz
        if not 0.0 < w0 * ts_s < math.pi:
            raise ValueError(f"notch at {f0_hz} Hz is not below the Nyquist frequency {0.5 / ts_s} Hz")
        k = w0 / math.tan(0.5 * w0 * ts_s)
        a0 = k * k + 2.0 * zeta * w0 * k + w0 * w0
        self.b = ((k * k + w0 * w0) / a0, 2.0 * (w0 * w0 - k * k) / a0, (k * k + w0 * w0) / a0)
        self.a = (2.0 * (w0 * w0 - k * k) / a0, (k * k - 2.0 * zeta * w0 * k + w0 * w0) / a0)
        self.x = self.y = (0.0, 0.0)

    def step(self, x: float, reset: bool = False) -> float:
        if reset:
            self.x = self.y = (x, x)
        b, a = self.b, self.a
        y = b[0] * x + b[1] * self.x[0] + b[2] * self.x[1] - a[0] * self.y[0] - a[1] * self.y[1]
        self.x, self.y = (x, self.x[0]), (y, self.y[0])
        return y


class PitchController:
    """Common machinery: parameter validation, measurement checks, hold, limits, telemetry."""

    NAME = "base"
    PARAMS: dict[str, Param] = dict(COMMON_PARAMS)
    REQUIRED: tuple[str, ...] = ()

    def __init__(self, params: dict | None = None):
        where = f"controller {self.NAME!r}"
        self.params = validate(self.PARAMS, params, where, cross=lambda p: self._cross_check(p, where))
        self.ts_s = self.params["ts_s"]
        self.reset()

    # -- subclass hooks ------------------------------------------------------------------------------------------
    def _cross_check(self, p: dict, where: str):
        _check_limits(p, where)

    def required_keys(self) -> tuple[str, ...]:
        return ("t_s",) + self.REQUIRED

    def _compute(self, m: dict, flags: set) -> tuple[float, dict]:
        raise NotImplementedError

    def _applied(self, cmd_deg: float, m: dict, flags: set):
        """Called with the limited command that was sent (anti-windup, identification)."""

    def _on_invalid(self):
        """Called when a sample is rejected (break histories)."""

    # -- common ----------------------------------------------------------------------------------------------------
    def reset(self):
        p = self.params
        self.last_cmd_deg = p["initial_pitch_deg"]
        self.last_t_s = -math.inf
        self.jump_t_s = None       # t_s of the last sample held as a jump ahead (the candidate new time base)
        self.initialised = False
        self.n_invalid = 0
        self.n_stale = 0
        self.emitted = False
        self.telemetry = self._blank_telemetry()

    def _blank_telemetry(self) -> dict:
        return {"omega_ref_pu": 0.0, "speed_error_pu": 0.0, "p_e_pu": 0.0, "a1": 0.0, "a2": 0.0, "b1": 0.0,
                "b2": 0.0, "kp": 0.0, "ki": 0.0, "kd": 0.0, "r1": 0.0, "alpha": 0.0, "mode": self.NAME,
                "rel_std_b": 0.0, "n_updates": 0, "dither_deg": 0.0}

    def _read(self, meas) -> tuple[dict, list[str]]:
        problems, m = [], {}
        if not isinstance(meas, dict):
            return m, ["meas_not_dict"]
        for key, val in meas.items():
            if key in MEAS_RANGES:
                if isinstance(val, bool) or not isinstance(val, (int, float, np.floating, np.integer)):
                    m[key] = None
                    continue
                v = float(val)
                lo, hi = MEAS_RANGES[key]
                m[key] = v if (math.isfinite(v) and lo <= v <= hi) else None
        for key in self.required_keys():
            if m.get(key) is None:
                problems.append(f"bad_{key}" if key in meas else f"missing_{key}")
        problems += self._extra_problems(m)
        return m, problems

    def _extra_problems(self, m: dict) -> list[str]:
        return []

    def limit(self, raw_deg: float, flags: set) -> float:
        p = self.params
        d = p["pitch_rate_max_deg_s"] * self.ts_s
        lo = max(p["pitch_min_deg"], self.last_cmd_deg - d)
        hi = min(p["pitch_max_deg"], self.last_cmd_deg + d)
        if lo > hi:  # last command outside the position limits (cannot happen after init): move towards them
            lo = hi = min(max(self.last_cmd_deg, p["pitch_min_deg"]), p["pitch_max_deg"])
        cmd = min(max(raw_deg, lo), hi)
        if cmd != raw_deg:
            flags.add("clamped")
            if (cmd == self.last_cmd_deg - d and raw_deg < cmd) or (cmd == self.last_cmd_deg + d and raw_deg > cmd):
                flags.add("rate_limited")
            if cmd in (p["pitch_min_deg"], p["pitch_max_deg"]):
                flags.add("pos_limited")
        return cmd

    def step(self, meas: dict, t_now_s: float | None = None) -> dict:
        flags: set = set()
        m, problems = self._read(meas)
        t = m.get("t_s")
        if not problems:
            if t <= self.last_t_s:
                problems.append("stale_timestamp")
            elif t_now_s is not None and math.isfinite(t_now_s) and t_now_s - t > self.params["max_age_s"]:
                problems.append("stale_age")
            elif t_now_s is not None and math.isfinite(t_now_s) and t - t_now_s > self.params["max_age_s"]:
                problems.append("stale_future")      # from after the caller's now
            elif t - self.last_t_s > max(self.params["max_jump_s"], 10.0 * self.ts_s):
                # far ahead of the last accepted sample (one bad timestamp would otherwise make every later sample
                # stale: a frozen controller); a real jump (a long outage) is accepted at the next sample that
                # follows it within the bound
                cand, self.jump_t_s = self.jump_t_s, t
                if math.isfinite(self.last_t_s) and not (
                        cand is not None and 0.0 < t - cand <= max(self.params["max_jump_s"], 10.0 * self.ts_s)):
                    problems.append("stale_jump")
        if problems:
            if any(pr.startswith("stale") for pr in problems):
                self.n_stale += 1
            else:
                self.n_invalid += 1
            flags.update(problems)
            flags.add("held")
            self._on_invalid()
            return self._output(self.last_cmd_deg, flags, held=True, mode="hold")
        if self.initialised and t - self.last_t_s > 1.5 * self.ts_s:
            flags.add("gap")
        if not self.initialised:
            pm = m.get("pitch_deg")
            if pm is not None and not self.emitted:  # bumpless start from the measured pitch
                self.last_cmd_deg = min(max(pm, self.params["pitch_min_deg"]), self.params["pitch_max_deg"])
            flags.add("init")
        self.last_t_s = t
        self.jump_t_s = None
        try:
            raw, tel = self._compute(m, flags)
        except (ArithmeticError, ValueError, np.linalg.LinAlgError):
            raw, tel = math.nan, {}
            flags.add("internal_error")
        if not math.isfinite(raw):
            flags.update({"internal_nan", "held"})
            self.telemetry.update({k: v for k, v in tel.items() if k == "mode"})
            return self._output(self.last_cmd_deg, flags, held=True, mode="hold")
        cmd = self.limit(raw, flags)
        self._applied(cmd, m, flags)
        self.initialised = True
        self.last_cmd_deg = cmd
        for k, v in tel.items():
            self.telemetry[k] = v if (isinstance(v, str) or math.isfinite(v)) else 0.0
        return self._output(cmd, flags, held=False, mode=self.telemetry["mode"])

    def _output(self, cmd: float, flags: set, held: bool, mode: str) -> dict:
        self.emitted = True
        out = dict(self.telemetry)
        out.update({"pitch_cmd_deg": float(cmd), "mode": mode, "held": held, "clamped": "clamped" in flags,
                    "rate_limited": "rate_limited" in flags, "flags": sorted(flags), "n_invalid": self.n_invalid,
                    "n_stale": self.n_stale, "t_s": float(self.last_t_s) if math.isfinite(self.last_t_s) else 0.0})
        return out

    @classmethod
    def example_config(cls) -> dict:
        return {k: p.default for k, p in cls.PARAMS.items()}


# ------------------------------------------------------------------------------------------------------------------
class NoneController(PitchController):
    """No pitch control: the command is held at ``pitch_deg`` (default 0 deg) whatever the measurements."""

    NAME = "none"
    PARAMS = dict(COMMON_PARAMS, pitch_deg=Param(0.0, "fixed pitch [deg]", lo=-5.0, hi=90.0))

    def step(self, meas: dict, t_now_s: float | None = None) -> dict:
        p = self.params
        cmd = min(max(p["pitch_deg"], p["pitch_min_deg"]), p["pitch_max_deg"])
        t = meas.get("t_s") if isinstance(meas, dict) else None
        if isinstance(t, (int, float)) and math.isfinite(t):
            self.last_t_s = float(t)
        self.last_cmd_deg = cmd
        return self._output(cmd, set(), held=False, mode="none")


# ------------------------------------------------------------------------------------------------------------------
class PIController(PitchController):
    """Conventional GE 1.5 MW pitch control (Miller et al. 2003).

    ``theta_cmd = Kpp (w - w_ref) + Kip int(w - w_ref) + Kpc (P_ord - 1) + Kic int(P_ord - 1)``, w_ref from the GE
    curve of the measured electrical power, P_ord approximated by the measured power p_e_mw / rated_mw. Each
    integrator limited to [pitch_min, pitch_max]; anti-windup: when the sent command differs from the unlimited
    one, the speed integrator is back-calculated so that the controller state matches the applied pitch.
    The servo (Tp 0.3 s) belongs to the turbine model.
    """

    NAME = "pi"
    PARAMS = dict(COMMON_PARAMS,
                  kpp_deg_per_pu=Param(150.0, "speed-loop proportional gain [deg/pu]", lo=0.0),
                  kip_deg_per_pu_s=Param(25.0, "speed-loop integral gain [deg/(pu s)]", lo=0.0),
                  kpc_deg_per_pu=Param(3.0, "pitch-compensation proportional gain on P_ord - 1 [deg/pu]", lo=0.0),
                  kic_deg_per_pu_s=Param(30.0, "pitch-compensation integral gain [deg/(pu s)]", lo=0.0),
                  omega_ref=Param("ge", "speed reference: 'ge' curve of P, or a fixed value [pu]",
                                  kind="float_or_choice", lo=0.5, hi=1.5, choices=("ge",)))
    REQUIRED = ("omega_r_pu", "p_e_mw", "rated_mw")

    def reset(self):
        super().reset()
        self.i_speed_deg = 0.0
        self.i_comp_deg = 0.0

    def _compute(self, m, flags):
        p = self.params
        p_pu = m["p_e_mw"] / m["rated_mw"]
        w_ref = omega_ref_ge(p_pu) if p["omega_ref"] == "ge" else p["omega_ref"]
        y = m["omega_r_pu"] - w_ref
        if not self.initialised:  # bumpless: put the present pitch into the speed integrator
            self.i_speed_deg = min(max(self.last_cmd_deg, p["pitch_min_deg"]), p["pitch_max_deg"])
        ts = self.ts_s
        lo, hi = p["pitch_min_deg"], p["pitch_max_deg"]
        self.i_speed_deg = min(max(self.i_speed_deg + p["kip_deg_per_pu_s"] * y * ts, lo), hi)
        perr = p_pu - 1.0
        self.i_comp_deg = min(max(self.i_comp_deg + p["kic_deg_per_pu_s"] * perr * ts, lo), hi)
        self._p_part = p["kpp_deg_per_pu"] * y + p["kpc_deg_per_pu"] * perr
        raw = self._p_part + self.i_speed_deg + self.i_comp_deg
        tel = {"omega_ref_pu": w_ref, "speed_error_pu": y, "p_e_pu": p_pu, "kp": p["kpp_deg_per_pu"],
               "ki": p["kip_deg_per_pu_s"], "kd": 0.0, "mode": "pi"}
        return raw, tel

    def _applied(self, cmd, m, flags):
        p = self.params
        excess = self._p_part + self.i_speed_deg + self.i_comp_deg - cmd
        if excess != 0.0:  # back-calculation to the applied (limited) pitch
            self.i_speed_deg = min(max(self.i_speed_deg - excess, p["pitch_min_deg"]), p["pitch_max_deg"])


# ------------------------------------------------------------------------------------------------------------------
def _str_params():
    sp = dict(COMMON_PARAMS)
    sp.update({
        "alpha": Param(0.98, "pole-shifting factor (closed-loop poles = alpha x open-loop poles)", lo=0.0, hi=1.0,
                       lo_open=True),
        "extra_pole": Param(0.98, "third closed-loop pole: 'paper' = eq. 33's (1 + alpha q^-1) (pole at -alpha), "
                                  "or p in [0, 1): (1 - p q^-1)", kind="float_or_choice", lo=0.0, hi=1.0,
                            hi_open=True, choices=("paper",)),
        "r1_max": Param(0.95, "|r1| bound of R = (1 - q^-1)(1 + r1 q^-1)", lo=0.0, hi=1.0, lo_open=True,
                        hi_open=True),
        "forgetting": Param(0.995, "RLS forgetting factor gamma (eq. 29-30)", lo=0.9, hi=1.0),
        "p0": Param(1e4, "initial / reset RLS covariance (scaled units)", lo=0.0, lo_open=True),
        "trace_max": Param(1e6, "RLS covariance trace upper bound", lo=0.0, lo_open=True),
        "trace_min": Param(1e-3, "RLS covariance trace lower bound", lo=0.0),
        "dead_zone_pu": Param(1e-10, "RLS dead zone on the a-priori error of the speed-error increment [pu]",
                              lo=0.0),
        "outlier_sigma": Param(4.0, "RLS error clipping at this many running RMS (0: off)", lo=0.0),
        "y_scale_pu": Param(1e-3, "internal scaling of the speed error for the RLS [pu]", lo=0.0, lo_open=True),
        "plant_gain_sign": Param(-1, "sign of d(speed)/d(pitch): -1 (more pitch, less speed)", kind="int",
                                 lo=-1, hi=1),
        "b_sum_min_pu_per_deg": Param(1e-8, "projection margin on |b1 + b2| [pu/deg]", lo=0.0),
        "min_updates": Param(200, "RLS updates before the adaptive law may engage", kind="int", lo=0),
        "conv_rel_std": Param(0.2, "converged when std(b1+b2)/|b1+b2| below this", lo=0.0, lo_open=True),
        "conv_exit_factor": Param(3.0, "leave adaptive mode when the relative std exceeds factor x conv_rel_std",
                                  lo=1.0),
        "loss_action": Param("keep", "when the estimate is lost (relative std above conv_exit_factor x conv_rel_std): "
                                      "'reset' the RLS covariance to p0 (re-learn from scratch), or 'keep' the "
                                      "covariance (forgetting re-opens it at the rate of the data)", kind="choice",
                             choices=("reset", "keep")),
        "design_hold_samples": Param(100, "samples a failed design may reuse the last good one", kind="int", lo=0),
        "fallback_kp_deg_per_pu": Param(150.0, "fallback PI proportional gain on w - w_ref [deg/pu]", lo=0.0),
        "fallback_ki_deg_per_pu_s": Param(25.0, "fallback PI integral gain [deg/(pu s)]", lo=0.0),
        "dither_deg": Param(0.1, "PRBS excitation amplitude added while pitching [deg] (0: off)", lo=0.0, hi=1.0),
        "dither_when": Param("always", "'needed': only while the estimate is not converged; 'always'",
                             kind="choice", choices=("needed", "always")),
        "dither_max_error_pu": Param(1.0, "dither only while |speed error| is below this (loop quiet) [pu]",
                                     lo=0.0),
        "dither_hold_samples": Param(20, "PRBS clock divider: each sign is held this many samples", kind="int",
                                     lo=1, hi=1000),
        "dither_seed": Param(0, "PRBS seed", kind="int", lo=0),
        "rls_input": Param("command", "RLS input: 'command' (limited command sent, plant includes the servo) "
                                      "or 'measured' (meas pitch_deg)", kind="choice",
                           choices=("command", "measured")),
        "rls_increments": Param(True, "identify on increments (removes the operating-point offset)", kind="bool"),
        "rls_offset": Param(True, "extra RLS parameter c: a drifting constant in the increment model that absorbs "
                                   "the unmeasured wind's speed drift (see docs/control.md)", kind="bool"),
        "b_structure": Param("free", "numerator B of eq. 31: 'free' (b1, b2 identified) or 'sampling_zero' (b2 = b1: "
                                     "the zero at q = -1 that ZOH sampling gives a plant of relative degree 2 without "
                                     "finite zeros, such as servo + rotor; one parameter fewer, no spurious zero near "
                                     "q = +1); 'design_sampling_zero': b1, b2 identified, the design uses "
                                     "b1 = b2 = (b1 + b2) / 2 (same static gain, the zero at q = -1); "
                                     "'refused_sampling_zero': that only when the design on b1, b2 is refused", kind="choice",
                             choices=("free", "sampling_zero", "design_sampling_zero", "refused_sampling_zero")),
        "rls_decimation": Param(1, "identify every N-th controller sample (Ts_id = N ts_s) on interval means of "
                                   "the prefiltered y and u; the model is mapped back to ts_s for the design "
                                   "(exact for an LTI plant: ZOH d2c/c2d); 1: identify every sample", kind="int",
                                lo=1, hi=100),
        "control_law": Param("eq34", "'eq34': R u = T y_r - S y (paper eq. 34, T = S(1): the reference only through "
                                      "the integral action); 'error': R u = S (y_r - y)", kind="choice",
                             choices=("eq34", "error")),
        "rls_prefilter_hz": Param(0.0, "low-pass (2nd order, critically damped) applied to both y and u before the "
                                       "RLS, below the drive-train mode (0: off) [Hz]", lo=0.0, hi=20.0),
        "law_speed_filter_s": Param(0.0, "first-order low-pass on the speed of eq. 34's S path only (the proportional "
                                         "and derivative action on the measured speed; the identification and the "
                                         "integral on the error see the speed unfiltered): keeps the derivative off "
                                         "the drive-train ripple [s] (0: off)", lo=0.0, hi=1.0),
        "law_speed_notch_hz": Param(0.0, "notch on the speed of eq. 34's S path at this frequency, after the low-pass: "
                                         "keeps the drive-train mode (GE 1.5 MW: 1.8 Hz) out of the command (0: off) "
                                         "[Hz]", lo=0.0, hi=20.0),
        "law_speed_notch_zeta": Param(0.5, "damping of the notch's poles (its width: the band where the gain is below "
                                           "0.7 is 2 zeta f wide)", lo=0.01, hi=2.0),
        "id_freeze_v_pu": Param(0.0, "no RLS update (and no forgetting) while |V_pcc| is below this, and for "
                                     "id_freeze_hold_s after: a grid fault moves the speed through P_e, not through "
                                     "the pitch, so its data say nothing of the plant [pu] (0: off)", lo=0.0, hi=1.0),
        "id_freeze_hold_s": Param(1.0, "identification paused this long after the voltage is back [s]", lo=0.0,
                                  hi=60.0),
        "id_freeze_at_limit": Param(False, "no RLS update (and no forgetting) while the command is held at a pitch "
                                           "position limit: a constant input carries no information on B, and "
                                           "forgetting would only inflate the covariance", kind="bool"),
        "rls_prior": Param("none", "starting estimate of the RLS: 'turbine': the ARX of the one-mass turbine model "
                                   "(servo, rotor, eq. 3 Cp, the MPPT torque law up to rom_p_max_pu) linearised at the "
                                   "first sample's speed, pitch and power (the wind read from P_m = P_e), with the "
                                   "covariance rls_prior_p0; the adaptive law runs on it from the first sample. "
                                   "'none': zero, covariance p0, fixed-gain fallback until converged", kind="choice",
                            choices=("none", "turbine")),
        "rls_prior_p0": Param(1e-2, "RLS covariance of the 'turbine' prior (scaled units; smaller: trusted longer)",
                              lo=0.0, lo_open=True),
        "rom_h_s": Param(4.95, "inertia constant of the prior's one-mass rotor, turbine + generator [s] (GE 1.5 MW "
                               "4.94 s: the EMT turbine's H_t 4.33 + H_g 0.62)", lo=0.01, hi=100.0),
        "rom_servo_tau_s": Param(0.3, "pitch servo time constant of the prior [s]", lo=0.0, lo_open=True, hi=10.0),
        "rom_v_rated_mps": Param(12.0, "rated wind speed of the prior's Cp scaling [m/s] (paper Table 1)", lo=1.0,
                                 hi=50.0),
        "rom_p_max_pu": Param(1.1, "power limit of the prior's torque law [pu of the rating] (the EMT turbine's "
                                   "p_max_over_rated)", lo=0.1, hi=2.0),
        "k_p_pu": Param(1.0, "MPPT constant k_p: P_m = k_p (w / r_gear)^3 [pu]", lo=0.0, lo_open=True),
        "r_gear": Param(1.2, "gear ratio / rated-speed scaling of the MPPT curve (paper: 1.2)", lo=0.0,
                        lo_open=True),
        "omega_rated_pu": Param(1.2, "rated rotor speed: cap of omega_ref [pu]", lo=0.5, hi=2.0),
        "omega_min_pu": Param(0.7, "floor of omega_ref [pu]", lo=0.0, hi=2.0),
        "omega_ref_method": Param("closed_form", "sensorless reference: 'closed_form' or 'iteration'",
                                  kind="choice", choices=("closed_form", "iteration", "fixed")),
        "omega_ref_fixed_pu": Param(1.2, "reference when omega_ref_method = 'fixed' [pu]", lo=0.5, hi=2.0),
        "error_mode": Param("two_sided", "regulated error y: 'paper' = w - w_ref; 'two_sided' = max(w - w_ref, 0) + "
                                         "min(w - w_rated, 0) (see docs/control.md)", kind="choice",
                            choices=("two_sided", "paper")),
        "speed_filter_s": Param(0.0, "first-order low-pass on omega_r before the error (0: off) [s]", lo=0.0,
                                hi=10.0),
        "pe_source": Param("auto", "P_e: 'phasor' (eq. 39), 'measured' (p_e_mw/rated_mw), 'auto' (phasor, "
                                   "else measured)", kind="choice", choices=("phasor", "measured", "auto")),
        "x_base_mva": Param(0.0, "MVA base of x_pu (0: turbine rating)", lo=0.0),
        "rated_mw": Param(0.0, "turbine rating if meas has no rated_mw [MW] (0: use meas)", lo=0.0),
    })
    return sp


class STRController(PitchController):
    """Self-tuning pole-shifting PID (paper section IV) with the sensorless speed reference (section V).

    Every sample: y = omega_r - omega_ref; RLS on increments (Dy, Du) of the 2nd-order ARX from the applied
    pitch to y; sign projection on b1 + b2; pole-shifting design of R, S; control law in incremental form
    ``u(k) = (1 - r1) u(k-1) + r1 u(k-2) + s0 e(k) + s1 e(k-1) + s2 e(k-2)``, e = -y, where the past u are the
    applied (limited) commands (anti-windup). Until the estimate has converged (or when the design is refused)
    a fixed-gain PI in the same form is used (bumpless switching). Telemetry gains kp, ki, kd are in
    deg per pu of (omega_r - omega_ref) (positive: more pitch when overspeed), i.e. minus DESIGN.md's e-gains.
    """

    NAME = "str"
    PARAMS = _str_params()

    def _cross_check(self, p, where):
        _check_limits(p, where)
        if p["plant_gain_sign"] == 0:
            raise ValidationError(key="plant_gain_sign", value=0, problem="is not allowed", allowed="-1 or 1",
                                  fix="set {key} = -1 for pitch control (more pitch, less speed)")
        if p["omega_min_pu"] >= p["omega_rated_pu"]:
            raise ValidationError(key="omega_min_pu", value=p["omega_min_pu"],
                                  problem=f"must be < omega_rated_pu ({p['omega_rated_pu']})",
                                  allowed=f"float in [0.0, {p['omega_rated_pu']}) (below omega_rated_pu)",
                                  fix="lower omega_min_pu")
        nyq = 0.5 / p["ts_s"]
        if p["law_speed_notch_hz"] >= nyq:
            raise ValidationError(key="law_speed_notch_hz", value=p["law_speed_notch_hz"],
                                  problem=f"must be below the controller's Nyquist frequency 0.5 / ts_s = {nyq:g} Hz",
                                  allowed=f"float in [0.0, {nyq:g}) (0: off)", fix="lower it, or shorten ts_s")

    def required_keys(self):
        keys = ["t_s", "omega_r_pu"]
        src = self.params["pe_source"]
        if src == "phasor":
            keys += list(PHASOR_KEYS)
        elif src == "measured":
            keys += ["p_e_mw"]
        if self.params["rls_input"] == "measured":
            keys.append("pitch_deg")
        return tuple(keys)

    def _extra_problems(self, m):
        if self.params["pe_source"] == "auto":
            has_ph = all(m.get(k) is not None for k in PHASOR_KEYS)
            has_meas = m.get("p_e_mw") is not None and (m.get("rated_mw") is not None or self.params["rated_mw"] > 0)
            if not (has_ph or has_meas):
                return ["no_power_measurement"]
        if self.params["pe_source"] == "measured" and m.get("rated_mw") is None and self.params["rated_mw"] <= 0:
            return ["missing_rated_mw"]
        if (self.params["x_base_mva"] > 0 or m.get("x_base_mva")) and m.get("rated_mw") is None \
                and self.params["rated_mw"] <= 0:
            return ["missing_rated_mw"]
        return []

    def reset(self):
        super().reset()
        p = self.params
        self._nb = 1 if p["b_structure"] == "sampling_zero" else 2
        self.rls = RLS(2 + self._nb + (1 if p["rls_offset"] else 0), forgetting=p["forgetting"] ** p["rls_decimation"], p0=p["p0"],
                       trace_max=p["trace_max"],
                       trace_min=p["trace_min"], dead_zone=p["dead_zone_pu"] / p["y_scale_pu"],
                       outlier_sigma=p["outlier_sigma"])
        self.y_hist: deque = deque(maxlen=4)    # y_n(k), y_n(k-1), ...  (scaled)
        self.u_hist: deque = deque(maxlen=4)    # applied u(k-1), u(k-2), ... (deg) for the RLS
        self.uc_hist: deque = deque(maxlen=2)   # controller part of applied u (dither removed) for R
        self.e_hist: deque = deque(maxlen=3)    # e(k), e(k-1), e(k-2)  [pu]
        self.w_hist: deque = deque(maxlen=3)    # regulated speed w(k), w(k-1), w(k-2) [pu] (eq. 34 form)
        self._dec = [0, 0.0, 0.0]               # decimated identification: samples, sum of y, sum of u(k-1)
        self._u_fast: deque = deque(maxlen=1)   # u(k-1) at the controller rate (decimated identification)
        self._model_key = None                  # identified model the fast (ts_s) model was computed from
        self._model_fast = None
        self.err_var = 0.0
        self.adaptive = False
        self.last_good = None
        self.bad_design_count = 0
        self.rng = np.random.default_rng(p["dither_seed"])
        self.dither = 0.0
        self._dither_count = 0
        self._dither_sign = 1.0
        self._last_clamped = False
        self.w_filt = None
        self._w_law = None
        self._notch = Notch(p["law_speed_notch_hz"], p["law_speed_notch_zeta"], self.ts_s) \
            if p["law_speed_notch_hz"] > 0.0 else None
        self._prior = None
        if p["rls_prior"] == "turbine":
            # imported here, at construction: the plant model pulls numba and scipy (~0.2-0.9 s), which neither a
            # controller without the prior nor the first control step should pay
            from .plant import TurbineParams, prior_arx
            self._prior = (prior_arx, TurbineParams(
                h_s=p["rom_h_s"], omega_rated_pu=p["r_gear"], v_base_mps=p["rom_v_rated_mps"], p_base_wind_pu=p["k_p_pu"],
                p_rated_pu=p["rom_p_max_pu"], tau_servo_s=p["rom_servo_tau_s"]))
        self._pf_y = None   # prefilter states (two first-order stages) of y and u for the RLS
        self._pf_u = None
        self._freeze_until_s = -math.inf
        self._last_pos_limited = False

    def _on_invalid(self):
        self.y_hist.clear()
        self.u_hist.clear()
        self._u_fast.clear()
        self._dec = [0, 0.0, 0.0]
        self._pf_y = self._pf_u = None

    def _lowpass(self, state, x, tau_s):
        """One step of a first-order low-pass (time constant tau_s, exact discretisation at ts_s), started at x."""
        if state is None or not self.initialised:
            return x
        return state + (1.0 - math.exp(-self.ts_s / tau_s)) * (x - state)

    def _prefilter(self, state, x):
        """Same critically damped 2nd-order low-pass on y and u (identical LTI filters keep A y = B u)."""
        fc = self.params["rls_prefilter_hz"]
        if fc <= 0.0:
            return state, x
        if state is None:
            state = [x, x]
        k = 1.0 - math.exp(-2.0 * math.pi * fc * self.ts_s)
        state[0] += k * (x - state[0])
        state[1] += k * (state[0] - state[1])
        return state, state[1]

    # sensorless reference -------------------------------------------------------------------------------------
    def p_e_pu(self, m, flags) -> float:
        p = self.params
        src = p["pe_source"]
        rated = m.get("rated_mw") or (p["rated_mw"] if p["rated_mw"] > 0 else None)
        if src in ("phasor", "auto") and all(m.get(k) is not None for k in PHASOR_KEYS):
            pe = pe_from_phasors(m["v_pcc_mag_pu"], m["v_pcc_ang_rad"], m["v_b_mag_pu"], m["v_b_ang_rad"],
                                 m["x_pu"])
            base = m.get("x_base_mva") or p["x_base_mva"]  # meas field overrides the parameter
            if base > 0:
                if rated is None:
                    raise ValueError("x_base_mva set but no rated_mw")
                pe *= base / rated
            return pe
        if src == "phasor":
            raise ValueError("phasors missing")
        if m.get("p_e_mw") is None or rated is None:
            raise ValueError("no P_e source")
        flags.add("pe_measured")
        return m["p_e_mw"] / rated

    def omega_ref(self, pe_pu: float) -> float:
        p = self.params
        meth = p["omega_ref_method"]
        if meth == "fixed":
            return p["omega_ref_fixed_pu"]
        kw = dict(k_p_pu=p["k_p_pu"], r_gear=p["r_gear"], omega_rated_pu=p["omega_rated_pu"],
                  omega_min_pu=p["omega_min_pu"])
        if meth == "iteration":
            return omega_ref_iterative(pe_pu, omega0_pu=self.telemetry.get("omega_ref_pu") or 1.0, **kw)[0]
        return omega_ref_closed_form(pe_pu, **kw)

    # identification ---------------------------------------------------------------------------------------------
    def _identify(self, y_n, flags, frozen: bool = False):
        p = self.params
        self._pf_y, y_n = self._prefilter(self._pf_y, y_n)
        n_dec = p["rls_decimation"]
        if n_dec > 1:  # interval means of y(k) and u(k-1) over n_dec samples: one slow sample
            if not self._u_fast:
                return
            d = self._dec
            d[0] += 1
            d[1] += y_n
            d[2] += self._u_fast[0]
            if d[0] < n_dec:
                return
            self.y_hist.appendleft(d[1] / n_dec)
            self.u_hist.appendleft(d[2] / n_dec)
            self._dec = [0, 0.0, 0.0]
            # u_hist[0], the mean of u(k-1) over the window of y_hist[0], is the input held over the slow interval
            # that ends at it (the role u(k-1) has at the fast rate)
            yh, uh = self.y_hist, self.u_hist
        else:
            self.y_hist.appendleft(y_n)
            yh, uh = self.y_hist, self.u_hist
        if p["rls_increments"]:
            if len(yh) < 4 or len(uh) < 3:
                return
            phi = [-(yh[1] - yh[2]), -(yh[2] - yh[3]), uh[0] - uh[1], uh[1] - uh[2]]
            target = yh[0] - yh[1]
            if self._nb == 1:
                phi = phi[:2] + [phi[2] + phi[3]]
            if p["rls_offset"]:
                phi.append(1.0)
        else:
            if len(yh) < 3 or len(uh) < 2:
                return
            phi = [-yh[1], -yh[2], uh[0], uh[1]]
            target = yh[0]
            if self._nb == 1:
                phi = phi[:2] + [phi[2] + phi[3]]
            if p["rls_offset"]:
                phi.append(1.0)
        if frozen:
            flags.add("id_frozen")
            return
        eps = self.rls.update(phi, target)
        flags.update(f"rls_{f}" for f in self.rls.flags)
        self.err_var = self.rls.err_var
        sign = p["plant_gain_sign"]
        bmin = p["b_sum_min_pu_per_deg"] / p["y_scale_pu"]
        if self.rls.project(self._bsum_vector() * sign, bmin):
            flags.add("b_sign_projected")

    def _bsum_vector(self) -> np.ndarray:
        """c with c' theta = b1 + b2 (scaled)."""
        c = np.zeros(self.rls.n)
        c[2:4] = 1.0
        if self._nb == 1:
            c[2], c[3:] = 2.0, 0.0
        return c

    def _theta_ab(self) -> tuple[float, float, float, float]:
        """(a1, a2, b1, b2) of the estimate (b scaled)."""
        th = self.rls.theta
        if self._nb == 1:
            return float(th[0]), float(th[1]), float(th[2]), float(th[2])
        return float(th[0]), float(th[1]), float(th[2]), float(th[3])

    def rel_std_bsum(self) -> float:
        c = self._bsum_vector()
        bs = float(c @ self.rls.theta)
        var = self.err_var * float(c @ self.rls.P @ c)
        if bs == 0.0:
            return math.inf
        return math.sqrt(max(var, 0.0)) / abs(bs)

    def _start_from_turbine(self, m, w, pe, flags):
        """RLS estimate and covariance from the turbine model at this operating point (rls_prior = 'turbine')."""
        p = self.params
        prior_arx, tp = self._prior
        pitch = m.get("pitch_deg")
        try:
            arx = prior_arx(tp, w, self.last_cmd_deg if pitch is None else pitch, pe, self.ts_s * p["rls_decimation"])
        except (ValueError, ArithmeticError, np.linalg.LinAlgError):
            arx = None   # no wind fits the measured power (or a rotor at standstill): start from zero as with 'none'
        if arx is None or not all(math.isfinite(x) for x in arx):
            flags.add("prior_failed")
            return
        a1, a2, b1, b2 = arx
        sc = p["y_scale_pu"]
        b = [0.5 * (b1 + b2) / sc] if self._nb == 1 else [b1 / sc, b2 / sc]
        theta = [a1, a2] + b + ([0.0] if p["rls_offset"] else [])
        self.rls.theta = np.array(theta, dtype=float)
        self.rls.P = p["rls_prior_p0"] * np.eye(self.rls.n)
        self.adaptive = True
        flags.add("prior_turbine")

    # control ----------------------------------------------------------------------------------------------------
    def _compute(self, m, flags):
        p = self.params
        ts = self.ts_s
        if "gap" in flags:
            self._on_invalid()
        pe = self.p_e_pu(m, flags)
        w_ref = self.omega_ref(pe)
        w = m["omega_r_pu"]
        if p["speed_filter_s"] > 0.0:  # first-order low-pass (drive-train mode), exact discretisation
            self.w_filt = w = self._lowpass(self.w_filt, w, p["speed_filter_s"])
        if p["error_mode"] == "paper":
            y = w - w_ref
        else:  # two-sided: overspeed w.r.t. the sensorless reference, underspeed w.r.t. rated speed
            y = max(w - w_ref, 0.0) + min(w - p["omega_rated_pu"], 0.0)
        e = -y
        if not self.initialised:
            if self._prior is not None and self.rls.n_updates == 0:
                self._start_from_turbine(m, w, pe, flags)
            self.uc_hist.clear()
            self.uc_hist.extend([self.last_cmd_deg, self.last_cmd_deg])
            self.e_hist.clear()
            self.e_hist.extend([e, e, e])
            self.w_hist.clear()
            self.w_hist.extend([w, w, w])
        self.e_hist.appendleft(e)
        w_law = w                                # the S path's speed only (eq. 34 below)
        if p["law_speed_filter_s"] > 0.0:
            self._w_law = w_law = self._lowpass(self._w_law, w, p["law_speed_filter_s"])
        if self._notch is not None:
            w_law = self._notch.step(w_law, reset=not self.initialised)
        self.w_hist.appendleft(w_law)
        v = m.get("v_pcc_mag_pu")
        if p["id_freeze_v_pu"] > 0.0 and v is not None and v < p["id_freeze_v_pu"]:
            self._freeze_until_s = m["t_s"] + p["id_freeze_hold_s"]
        frozen = m["t_s"] < self._freeze_until_s or (p["id_freeze_at_limit"] and self._last_pos_limited)
        self._identify(y / p["y_scale_pu"], flags, frozen)

        n_dec = p["rls_decimation"]
        sc = p["y_scale_pu"]
        rel = self.rel_std_bsum()
        converged = self.rls.n_updates * n_dec >= p["min_updates"] and rel <= p["conv_rel_std"]
        if self.adaptive and (rel > p["conv_exit_factor"] * p["conv_rel_std"]):
            self.adaptive = False
            flags.add("estimate_lost")
            if p["loss_action"] == "reset":
                self.rls.reset()  # covariance reset: re-learn quickly from the present estimate
                flags.add("rls_cov_reset")
        if converged:
            self.adaptive = True
        key = self._theta_ab()
        if key != self._model_key:  # the identified model at Ts_id = n_dec ts_s, in pu/deg, at ts_s
            self._model_key = key
            self._model_fast = resample_arx(key[0], key[1], key[2] * sc, key[3] * sc, n_dec)
        a1, a2, b1, b2 = self._model_fast if self._model_fast is not None else (key[0], key[1], key[2] * sc,
                                                                                 key[3] * sc)
        if p["b_structure"] == "design_sampling_zero":
            b1 = b2 = 0.5 * (b1 + b2)
        rs = None
        alpha_used = 0.0
        if self.adaptive and self._model_fast is None:
            flags.add("design_no_lti_model")
            self.bad_design_count += 1
            if self.last_good is not None and self.bad_design_count <= p["design_hold_samples"]:
                rs, alpha_used = self.last_good
                flags.add("design_held")
        elif self.adaptive:
            d = design(a1, a2, b1, b2, p["alpha"], p["extra_pole"], r1_max=p["r1_max"])
            if not d.ok and p["b_structure"] == "refused_sampling_zero" and d.flags & {"r1_unstable", "common_factor"}:
                # the identified zero of B near q = +1 (closed-loop bias, see docs/control.md) makes the design
                # fail: design on the same static gain with the sampling zero at q = -1 instead
                d2 = design(a1, a2, 0.5 * (b1 + b2), 0.5 * (b1 + b2), p["alpha"], p["extra_pole"],
                            r1_max=p["r1_max"])
                if d2.ok:
                    flags.add("design_sampling_zero")
                    d = d2
            flags.update(f"design_{f}" for f in d.flags)
            if d.ok:
                rs = (d.r1, d.s0, d.s1, d.s2)
                self.last_good = (rs, d.alpha_used)
                self.bad_design_count = 0
                alpha_used = d.alpha_used
            else:
                self.bad_design_count += 1
                flags.add("design_refused")
                if self.last_good is not None and self.bad_design_count <= p["design_hold_samples"]:
                    rs, alpha_used = self.last_good
                    flags.add("design_held")
        if rs is None:
            kp_e, ki_e = -p["fallback_kp_deg_per_pu"], -p["fallback_ki_deg_per_pu_s"]
            rs = (0.0, kp_e + ki_e * ts, -kp_e, 0.0)
            mode = "fallback"
        else:
            mode = "adaptive"
        r1, s0, s1, s2 = rs
        u1, u2 = self.uc_hist[0], self.uc_hist[1]
        e0, e1, e2 = self.e_hist[0], self.e_hist[1], self.e_hist[2]
        if p["control_law"] == "eq34":
            # R u = T y_r - S w with T = S(1) (unit static gain, the reference only through the integral action):
            # = S(1) e(k) - [S(q^-1) - S(1)] w(k); S - S(1) has a zero at q = 1 (differences of w only)
            w0, w1, w2 = self.w_hist[0], self.w_hist[1], self.w_hist[2]
            s_one = s0 + s1 + s2
            u_ctrl = (1.0 - r1) * u1 + r1 * u2 + s_one * e0 - (s0 * w0 + s1 * w1 + s2 * w2 - s_one * w0)
        else:  # R u = S e: the reference through S as well (its steps through the proportional and derivative terms)
            u_ctrl = (1.0 - r1) * u1 + r1 * u2 + s0 * e0 + s1 * e1 + s2 * e2
        # excitation: PRBS dither while the pitch is away from its limits
        self.dither = 0.0
        needed = p["dither_when"] == "always" or not (self.adaptive and rel <= p["conv_rel_std"])
        quiet = abs(y) <= p["dither_max_error_pu"] and not self._last_clamped
        if needed and quiet and p["dither_deg"] > 0.0 and p["pitch_min_deg"] + 2 * p["dither_deg"] < u_ctrl < \
                p["pitch_max_deg"] - 2 * p["dither_deg"]:
            if self._dither_count % p["dither_hold_samples"] == 0:
                self._dither_sign = 1.0 if self.rng.random() < 0.5 else -1.0
            self._dither_count += 1
            self.dither = p["dither_deg"] * self._dither_sign
            flags.add("dither")
        self._u_ctrl = u_ctrl
        kp_e, ki_e, kd_e = rs_to_pid(r1, s0, s1, s2, ts)
        tel = {"omega_ref_pu": w_ref, "speed_error_pu": y, "p_e_pu": pe, "a1": a1, "a2": a2, "b1": b1,
               "b2": b2, "kp": -kp_e, "ki": -ki_e, "kd": -kd_e, "r1": r1, "alpha": alpha_used, "mode": mode,
               "rel_std_b": min(rel, 1e6) if math.isfinite(rel) else 1e6, "n_updates": self.rls.n_updates,
               "dither_deg": self.dither}
        return u_ctrl + self.dither, tel

    def _applied(self, cmd, m, flags):
        self._last_clamped = "clamped" in flags
        self._last_pos_limited = "pos_limited" in flags
        d = self.dither if "clamped" not in flags else 0.0
        self.uc_hist.appendleft(cmd - d)
        u_id = cmd
        if self.params["rls_input"] == "measured":
            u_id = m["pitch_deg"]
        self._pf_u, u_id = self._prefilter(self._pf_u, u_id)
        (self._u_fast if self.params["rls_decimation"] > 1 else self.u_hist).appendleft(u_id)


CONTROLLERS = {"str": STRController, "pi": PIController, "none": NoneController}


def build_controller(name: str, params: dict | None = None) -> PitchController:
    """Registry lookup: ``build_controller('str', {'alpha': 0.97})``."""
    try:
        cls = CONTROLLERS[name]
    except KeyError:
        raise ValueError(f"unknown controller {name!r}; allowed: {', '.join(sorted(CONTROLLERS))}. "
                         f"Fix: use one of them.") from None
    return cls(params)
