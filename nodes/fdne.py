"""FDNE node: owns the frequency-dependent network equivalent of the boundary (a thin adapter over hil.reduce).

- serves the model (queryable hil/<run>/fdne/model, one reply per FDNE) that the EMT node fetches at start and then
  evaluates inside every EMT step;
- receives the boundary v/i samples of every exchange (hil/<run>/<emt>/vi, one message per reply) and monitors
  the model: the one-step-ahead prediction error of the recursion on the measured samples (equation error; a parallel-form model
  is run on the measured voltages instead, as its section currents are not measured) without its fundamental-
  frequency part (which carries the TSA's Norton current, not modelled by the FDNE), replying fdne_status
  every `reply_every` exchanges (RMS over the blocks since the last reply);
- publishes updated coefficients when a configured topology change requires them (`updates`: at t_s, switch to the
  FDNE of another equivalent), in the status reply, applied by the EMT node from step k + its fdne_delay_steps on.
"""
from __future__ import annotations

import logging
import time

import numba
import numpy as np

from hil.runtime.config import ConfigError, Spec, placed
from hil.runtime.node import Output, Responder
from hil.nodes import equivalent_cache
from hil.validate import check_items

log = logging.getLogger("hil.fdne")

# One topology change of [nodes.fdne] updates = [{...}]
UPDATE = {
    "t_s": Spec(float, None, "when the FDNE switches to the update's [s]", lo=0.0, required=True, eg=20.0),
    "equivalent": Spec(str, None, "an equivalent file (`hil reduce CONFIG --out FILE`) with the post-change FDNE, the "
                       "same ports", required=True, allowed_text="an equivalent file with the initial one's ports",
                       eg="line7-8-out.equivalent.json"),
}


@numba.njit(cache=True)
def prediction_error(a, b, v, i):
    """Equation-error prediction of the recursion over a block: v, i (K, N, P) pu with the n previous samples
    prepended (K = n + steps). Returns the predicted i for the last `steps` samples, (steps, N, P)."""
    n = a.size
    K, N, P = v.shape
    pred = np.zeros((K - n, N, P))
    for k in range(n, K):
        for r in range(N):
            for p in range(P):
                acc = 0.0
                for m in range(n + 1):
                    for c in range(N):
                        acc += b[m, r, c] * v[k - m, c, p]
                    if m > 0:
                        acc -= a[m - 1] * i[k - m, r, p]
                pred[k - n, r, p] = acc
    return pred


class FdneNode(Responder):
    KIND = "fdne"
    _PROJ_MAX = 4          # projectors kept (block length, dt_s): the stream has two lengths
    FIFO_PRIORITY = 5      # realtime: replies due within a declared latency (5 exchanges); below TSA and clock
    PARAMS = {
        **equivalent_cache.PARAMS,
        "emt": Spec(str, "emt", "node publishing the boundary v/i blocks"),
        "reply_every": Spec(int, 10, "status replies (and coefficient updates) every this many exchanges; every block "
                            "is monitored", lo=1, hi=100000),
        "updates": Spec(list, [], "topology changes: {t_s, equivalent} (an equivalent file with the post-change FDNE; "
                        "each table: UPDATE)"),
    }

    @classmethod
    def check_params(cls, params, source, section):
        """The equivalent's files (equivalent_cache.check), then every update (UPDATE): its keys and values, and an
        equivalent file whose FDNE has the initial one's ports; errors in the common shape in [section]."""
        from hil.reduce.equivalent import declared

        eq = equivalent_cache.check(params, source, section)
        with placed(source, section):
            check_items(params["updates"], UPDATE, "updates", fill=False)
        for j, u in enumerate(params["updates"]):
            def bad(problem, fix):
                return ConfigError(source=source, section=section, key=f"updates[{j}].equivalent",
                                   value=u["equivalent"], problem=problem, allowed=UPDATE["equivalent"].allowed(),
                                   fix=fix)

            try:
                ports = declared(equivalent=u["equivalent"])["boundary"]
            except (OSError, ValueError) as e:
                raise bad(f"is not a readable equivalent file ({e})", "set {key} to an equivalent file written by "
                          "`hil reduce CONFIG --out FILE` (relative to the config file)") from None
            if sorted(ports) != sorted(eq["boundary"]):
                raise bad(f"has an FDNE with the boundary buses {ports}, the initial one ({eq['where']}) "
                          f"{eq['boundary']}", "an update must keep the ports: reduce the post-change network with "
                          "the same boundary buses")

    @classmethod
    def check_run(cls, name, params, cfg, source):
        from hil.runtime.config import node_ref

        node_ref(cfg, source, f"nodes.{name}", "emt", params["emt"], clock=True)

    def __init__(self, name, params, ctx):
        super().__init__(name, params, ctx)
        from hil.reduce.equivalent import Equivalent

        self.starting("loading the external equivalent")
        self.eq = equivalent_cache.load(params, self.starting)     # building it, on a cache miss, says its steps
        self.fdnes = list(self.eq.fdnes)
        self.model = "initial"
        self.updates = sorted(({"t_s": u["t_s"], "fdnes": Equivalent.load(u["equivalent"]).fdnes,
                                "name": u["equivalent"]} for u in params["updates"]), key=lambda u: u["t_s"])
        for u in self.updates:   # the EMT node applies an update only if it keeps the model's structure (emt.py)
            shapes = lambda fs: [tuple(np.shape(x) for x in f.sections) for f in fs]   # noqa: E731
            if shapes(u["fdnes"])[:1] != shapes(self.fdnes)[:1]:
                raise ConfigError(f"[nodes.{name}] updates: the FDNE of {u['name']!r} has the (a, b) shapes "
                                  f"{shapes(u['fdnes'])[:1]}, the initial one {shapes(self.fdnes)[:1]}; the EMT node "
                                  "refuses an update that changes the sections, order or ports; fix: reduce the "
                                  "post-change network with the same [fdne] settings")
        ports = [p for f in self.fdnes for p in f.ports]
        self.port_cols = {p: j for j, p in enumerate(ports)}
        self.tail_v = self.tail_i = None
        self.err2 = self.tot2 = 0.0
        self.size = 0
        self.sim_states = {}        # parallel-form FDNEs: the model run on the measured voltages
        self._proj = {}             # (block length, dt) -> fundamental-frequency projector (at most _PROJ_MAX)
        # what the EMT node sends (handle refuses anything else before touching any state): blocks at its step dt_s,
        # of one exchange at k = 0 and of fdne_reply_every exchanges after (exchange_steps EMT steps each)
        self.dt_s = float(self.fdnes[0].dt_s)
        self.exchange_steps = max(1, round(ctx.exchange_period_s / self.dt_s))
        emt = ctx.nodes.get(params["emt"], {})
        self.block_exchanges = int(emt.get("fdne_reply_every", params["reply_every"]))

    def _off_fundamental(self, e, dt_s):
        """The block error e (K, N, 3) without its fundamental-frequency part (least-squares cos/sin fit per port
        and phase): at f0 the measured boundary current also carries the TSA's Norton current, which the FDNE does
        not model (DESIGN 2); what is left is the wide-band mismatch the FDNE is responsible for."""
        K = e.shape[0]
        if K < 3:
            return e
        key = (K, dt_s)
        if key not in self._proj:           # the projector onto the cos/sin columns, once per block length
            if len(self._proj) >= self._PROJ_MAX:    # bounded whatever arrives (normally two lengths: k = 0 and after)
                self._proj.pop(next(iter(self._proj)))
            w = 2 * np.pi * self.eq.f_hz * dt_s * np.arange(K)
            X = np.stack([np.cos(w), np.sin(w)], axis=1)
            self._proj[key] = (X, np.linalg.pinv(X))
        X, Xp = self._proj[key]
        E = e.reshape(K, -1)
        return (E - X @ (Xp @ E)).reshape(e.shape)

    def _simulation_error(self, f, v, i, dt_s):
        """(sum of squared errors, sum of squared currents) of a parallel-form FDNE over a block v, i (K, N, 3):
        its sections are run on the measured voltages, started at the first block from the 60 Hz steady state
        fitted to that block (least squares on cos/sin); the error's fundamental part is removed
        (_off_fundamental)."""
        from hil.reduce.fdne import FdneState

        st = self.sim_states.get(f.ports[0])
        if st is None:
            st = self.sim_states[f.ports[0]] = FdneState(f.a, f.b, phases=3, window=1, dt_s=f.dt_s)
            w = 2 * np.pi * self.eq.f_hz * f.dt_s * np.arange(v.shape[0])
            X = np.stack([np.cos(w), -np.sin(w)], axis=1)
            coef = np.linalg.lstsq(X, v.reshape(v.shape[0], -1), rcond=None)[0]      # (2, N*3)
            vc = (coef[0] + 1j * coef[1]).reshape(v.shape[1], 3).T                   # (3, N)
            st.init_steady_state(vc, self.eq.f_hz)
        pred = st.run(v)
        return float(np.sum(self._off_fundamental(i - pred, dt_s) ** 2)), float(np.sum(i ** 2))

    def _model_bodies(self):
        return [{"model": self.model, "index": j, "count": len(self.fdnes), "dt_s": f.dt_s,
                 "ports": ",".join(map(str, f.ports)), "a": f.sections[0], "b": f.sections[1]}
                for j, f in enumerate(self.fdnes)]

    def setup(self, rt):
        rt.bus.serve("model", "fdne_model", self._model_bodies)

    @classmethod
    def reads(cls, name, params, cfg):
        return {f"{params['emt']}/vi": "vi_block"}

    def stream_period(self, rel):
        """The EMT node sends a v/i block every fdne_reply_every exchanges."""
        return self.ctx.nodes.get(self.params["emt"], {}).get("fdne_reply_every")

    def outputs(self):
        return {"status": Output("fdne_status", "loop"), "event": Output("event")}

    def _monitor_block(self, v, i, dt_s):
        """Accumulate the prediction error of one block v, i (steps, N, 3)."""
        err2 = tot2 = 0.0
        for f in self.fdnes:
            cols = [self.port_cols[p] for p in f.ports]
            if f.a.ndim == 2:       # parallel form: section currents are model states, simulate on measured V
                e2, t2 = self._simulation_error(f, v[:, cols], i[:, cols], dt_s)
                err2 += e2
                tot2 += t2
                continue
            n = f.a.size
            vv, ii = v[:, cols], i[:, cols]
            if self.tail_v is not None:
                vv = np.concatenate([self.tail_v[f.ports[0]], vv])
                ii = np.concatenate([self.tail_i[f.ports[0]], ii])
            if vv.shape[0] > n:
                pred = prediction_error(f.a, f.b, np.ascontiguousarray(vv), np.ascontiguousarray(ii))
                meas = ii[n:]
                err2 += float(np.sum(self._off_fundamental(meas - pred, dt_s) ** 2))
                tot2 += float(np.sum(meas ** 2))
        self.tail_v = {f.ports[0]: v[-f.a.shape[-1]:, [self.port_cols[p] for p in f.ports]] for f in self.fdnes}
        self.tail_i = {f.ports[0]: i[-f.a.shape[-1]:, [self.port_cols[p] for p in f.ports]] for f in self.fdnes}
        self.err2 += err2
        self.tot2 += tot2

    def expected_steps(self, k: int) -> int:
        """Samples (EMT steps) in the block the EMT node sends at step k: the exchanges since its last block."""
        return self.exchange_steps * (1 if k == 0 else self.block_exchanges)

    def handle(self, key, msg):
        # every check before any state changes: a refused block leaves the tails, sums and caches as they were
        v, i = msg.body["v_pu"], msg.body["i_pu"]
        if v.shape != i.shape or v.shape[1] != len(self.port_cols):
            raise ValueError(f"vi_block shapes {v.shape}/{i.shape}; expected (steps, {len(self.port_cols)}, 3)")
        dt_s = msg.body["dt_s"]
        if abs(dt_s - self.dt_s) > 1e-9 * self.dt_s:
            raise ValueError(f"vi_block dt_s = {dt_s!r}, the FDNE is a model at dt_s = {self.dt_s!r}")
        if v.shape[0] != self.expected_steps(msg.k):
            raise ValueError(f"vi_block of {v.shape[0]} steps at k = {msg.k}; the EMT node sends "
                             f"{self.expected_steps(msg.k)} ({'1' if msg.k == 0 else self.block_exchanges} exchange(s) "
                             f"x {self.exchange_steps} steps)")
        # the EMT node sends the samples of the exchanges since its last block in one message (one message per
        # reply, not per exchange), monitored in one pass: the model recursions carry their state from block to
        # block, and the fundamental is fitted over the whole block (10 ms, not 1 ms)
        t0 = time.thread_time_ns()
        self._monitor_block(v, i, dt_s)
        self.stats.physics(t0)
        self.size += v.size
        if msg.k % self.params["reply_every"]:
            return {}
        size = max(1, self.size)
        err2, tot2 = self.err2, self.tot2
        self.err2 = self.tot2 = 0.0
        self.size = 0
        out = {"status": {"err_rms_pu": (err2 / size) ** 0.5, "i_rms_pu": (tot2 / size) ** 0.5, "model": self.model,
                          "updated": False}}
        if self.updates and msg.t_s + 1e-9 >= self.updates[0]["t_s"]:
            u = self.updates.pop(0)
            self.fdnes, self.model = list(u["fdnes"]), u["name"]
            self.sim_states = {}
            f = self.fdnes[0]
            out["status"].update(updated=True, index=0, a=f.sections[0], b=f.sections[1], model=self.model)
            out["event"] = {"level": "info", "code": "fdne_updated", "text": f"FDNE switched to {u['name']}"}
        return out
