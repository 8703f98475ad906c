"""No single message can break a run (issue 14): the Kundur case in lockstep, once undisturbed and once with a probe
on the run's bus that publishes well-formed but hostile messages to every consumer's keys for most of the run (real
processes, real zenoh on loopback, real MCAP). The run ends normally, the physics payloads are identical, and the
nodes count what they refused.

The probe's messages are valid encodings (hil.runtime.wire.encode) with hostile content: steps that are old, far
ahead or beyond the run, times that are not k T_x, a src that is not the key's node, an FDNE update without its
coefficients or with shapes that are not the model's, v/i blocks of odd lengths or another dt_s, stops that are not
the clock's. Every probe message has seq = 0, which no publisher uses (they count from 1): the genuine messages of
the recording are told apart, and the recorder's integrity bookkeeping (per key, the seq of the publisher) takes them
as duplicates. (A forged message with a seq beyond the genuine publisher's would make the recorder see a gap and
every later genuine message as a duplicate: the recording would be flagged incomplete; see the issue 14 report.)

What no check without authentication can refuse (docs/security.md) is not sent: a message in a genuine node's name
for a step its consumer can still take, with the right time. So steps "ahead" are beyond the run (the probe sees the
EMT's step late on a busy machine: a step just ahead of what it saw may be the one a consumer expects next).
"""
import threading
import time

import msgpack
import numpy as np
import pytest

from hil.runtime import bus as busmod
from hil.runtime import mcapio
from hil.runtime import messages  # noqa: F401  registers the runtime types
from hil.runtime import wire
from tests.runtime.conftest import hil, popen_hil, wait_steps_on_bus

KUNDUR = "configs/kundur_two_area.toml"
DURATION_S = 3.0
T_X = 1e-3
N_STEPS = int(round(DURATION_S / T_X))
PROBE_SEQ = 0      # the seq of every probe message
PHYSICS = ("emt/boundary", "tsa/norton", "emt/turbine/wt1", "controller/pitch/wt1", "fdne/status")

TURBINE = {"omega_r_pu": 1.3, "p_e_mw": 10.0, "q_mvar": 0.0, "rated_mw": 200.0, "pitch_deg": 40.0, "t_mech_pu": 0.1,
           "t_shaft_pu": 0.1, "v_pcc_pu": 0.5, "v_pcc_ang_rad": 1.0, "v_b_mag_pu": 0.5, "v_b_ang_rad": 1.0,
           "x_pu": 0.1, "x_base_mva": 100.0}
STATUS = {"err_rms_pu": 9.0, "i_rms_pu": 9.0, "model": "hostile"}


class Probe:
    """A client session on the run's router that follows the EMT's step (from its genuine turbine messages) and
    publishes a round of hostile messages every `period_s` until stopped."""

    def __init__(self, port: int, run_id: str, period_s: float = 0.005):
        self.run, self.period_s = run_id, period_s
        self.bus = busmod.Bus(run_id, "probe", {"connect": [f"tcp/127.0.0.1:{port}"]}, mode="client")
        self.k_now = 0            # newest genuine turbine step seen (a multiple of the controller period)
        self.sent = self.rounds = 0
        self.error = None
        self.stop = threading.Event()
        self.bus.subscribe(f"hil/{run_id}/emt/turbine/wt1", self._on_turbine, expect_type="turbine")
        self.bus.subscribe(f"hil/{run_id}/emt/control", self._on_control, expect_type="control")
        self.thread = threading.Thread(target=self._loop, daemon=True)

    def _on_turbine(self, key, msg, recv_ns):
        if msg.seq != PROBE_SEQ:
            self.k_now = max(self.k_now, msg.k)

    def _on_control(self, key, msg, recv_ns):
        if msg.src == "emt" and msg.seq != PROBE_SEQ:   # the genuine end of the run: let the nodes finish
            self.stop.set()

    def put(self, node: str, signal: str, mtype: str, body: dict, k: int, t_s: float | None = None,
            src: str | None = None) -> None:
        data = wire.encode(wire.Message(mtype, body, run=self.run, src=node if src is None else src, k=k,
                                        t_s=k * T_X if t_s is None else t_s, wall_ns=time.time_ns(),
                                        seq=PROBE_SEQ))
        self.bus.session.put(busmod.wire_key(self.run, node, signal, mtype), data)
        self.sent += 1

    def round(self) -> None:
        kc = self.k_now
        far = N_STEPS + 10 * (1 + self.sent % 50)         # ahead: beyond any step the run reaches (on every period)
        near, old = kc + 500, max(0, kc - 40)             # ahead within the run (only with another defect), behind
        row = np.array([[1.0, 0.2]])
        bnd = {"v_pu": row * 1.5, "i_pu": row * 3.0}
        # TSA's request stream (hil/<run>/emt/@x/boundary): old, far ahead, beyond the run, t_s = 1e6, wrong src
        for k in (old, far):
            self.put("emt", "boundary", "boundary", bnd, k)
        self.put("emt", "boundary", "boundary", bnd, kc + 1, t_s=1e6)
        self.put("emt", "boundary", "boundary", bnd, kc + 1, src="probe")
        self.put("emt", "boundary", "boundary", bnd, near, src="probe")
        self.put("emt", "boundary", "boundary", {"v_pu": np.ones((3, 2)), "i_pu": np.ones((3, 2))}, far)
        # the clock's replies (hil/<run>/tsa/@x/norton): far ahead, t_s not k T_x, wrong src, wrong shape
        nort = {"i_norton_pu": row * 7.0}
        self.put("tsa", "norton", "norton", nort, far)
        self.put("tsa", "norton", "norton", nort, old)
        self.put("tsa", "norton", "norton", nort, kc, t_s=1e6)
        self.put("tsa", "norton", "norton", nort, near, t_s=1e6)
        self.put("tsa", "norton", "norton", nort, kc, src="probe")
        self.put("tsa", "norton", "norton", {"i_norton_pu": np.ones((4, 2))}, far)
        # FDNE status: an update without a/b; with shapes not the model's; for an FDNE that does not exist
        self.put("fdne", "status", "fdne_status", dict(STATUS, updated=True, index=0), kc)
        self.put("fdne", "status", "fdne_status", dict(STATUS, updated=True, index=0, a=np.zeros((1, 3)),
                                                       b=np.zeros((1, 4, 2, 2))), kc)
        self.put("fdne", "status", "fdne_status", dict(STATUS, updated=True, index=7, a=np.zeros((1, 9)),
                                                       b=np.zeros((1, 10, 1, 1))), kc)
        self.put("fdne", "status", "fdne_status", dict(STATUS, updated=True, index=0, a=np.zeros((1, 3)),
                                                       b=np.zeros((1, 4, 2, 2))), far)
        # the controller's requests (hil/<run>/emt/turbine/wt1): t_s = 1e6 at the next step, far ahead
        self.put("emt", "turbine/wt1", "turbine", TURBINE, kc + 10, t_s=1e6)
        self.put("emt", "turbine/wt1", "turbine", TURBINE, far)
        self.put("emt", "turbine/wt1", "turbine", TURBINE, old - old % 10)
        self.put("emt", "turbine/wt1", "turbine", TURBINE, kc + 10, src="probe")
        # the FDNE's requests (hil/<run>/emt/vi): odd block lengths, another dt_s (far ahead: a block for the next
        # step would be taken as the stream's next one, see the report of issue 14)
        for steps, dt in ((7, 50e-6), (333, 50e-6), (200, 1e-4), (1, 1e-2)):
            z = np.zeros((steps, 1, 3))
            self.put("emt", "vi", "vi_block", {"v_pu": z, "i_pu": z, "dt_s": dt}, far)
            self.put("emt", "vi", "vi_block", {"v_pu": z, "i_pu": z, "dt_s": dt}, old - old % 10)
            self.put("emt", "vi", "vi_block", {"v_pu": z, "i_pu": z, "dt_s": dt}, kc + 10, src="probe")
        # the clock's pitch commands (hil/<run>/controller/pitch/wt1): far ahead, old, wrong src
        self.put("controller", "pitch/wt1", "pitch_cmd", {"pitch_cmd_deg": 20.0}, far)
        self.put("controller", "pitch/wt1", "pitch_cmd", {"pitch_cmd_deg": 20.0}, old - old % 10)
        self.put("controller", "pitch/wt1", "pitch_cmd", {"pitch_cmd_deg": 20.0}, kc, src="probe")
        # stops: on another node's key (its own name), and on the clock's key in the probe's name
        self.put("controller", "control", "control", {"cmd": "stop", "reason": "hostile"}, kc)
        self.put("emt", "control", "control", {"cmd": "stop", "reason": "hostile"}, kc, src="probe")

    def _loop(self):
        # a put goes only where this session knows a subscriber: first wait until it knows the recorder's and the
        # EMT's (zenoh's matching status), so that no round is sent to nobody
        pub = self.bus.publisher("probe_matching", "control", "record")
        t_end = time.monotonic() + 10.0
        while not pub.matching() and time.monotonic() < t_end:
            time.sleep(0.005)
        while not self.stop.wait(self.period_s):
            try:
                self.round()
                self.rounds += 1
            except Exception as e:
                self.error = e
                return

    def close(self):
        self.stop.set()
        self.thread.join(5.0)
        self.bus.close()


def _physics(path) -> dict[str, list]:
    """Per physics topic, the genuine messages (not the probe's) in publication order: (k, t_s, msgpack body)."""
    out = {t: [] for t in PHYSICS}
    for topic, _, data in mcapio.iter_messages(path, decode=False):
        rel = topic.split("/", 2)[2]
        if rel in out:
            obj = msgpack.unpackb(data, raw=False, strict_map_key=False)
            if obj["seq"] != PROBE_SEQ:
                out[rel].append((obj["seq"], obj["k"], obj["t_s"], msgpack.packb(obj["body"], use_bin_type=True)))
    return {t: [m[1:] for m in sorted(v)] for t, v in out.items()}


def _final_stats(path) -> dict[str, dict]:
    out = {}
    for _, _, m in mcapio.iter_messages(path, topics="*/stats"):
        if m.body.get("final") and m.seq != PROBE_SEQ:
            out[m.src] = m.body
    return out


def _probe_messages(path) -> int:
    return sum(1 for _, _, data in mcapio.iter_messages(path, decode=False)
               if msgpack.unpackb(data, raw=False, strict_map_key=False).get("seq") == PROBE_SEQ)


@pytest.mark.integration
def test_hostile_messages_change_nothing_and_are_counted(tmp_path, run_id):
    args = ("run", KUNDUR, "--duration", str(DURATION_S), "--mode", "lockstep", "--run-id", run_id)
    quiet, hostile = tmp_path / "quiet.mcap", tmp_path / "hostile.mcap"
    r = hil(*args, "--record", str(quiet), timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]

    port = busmod.free_tcp_port()
    p = popen_hil(*args, "--record", str(hostile), "--set", f'bus.router_listen="tcp/127.0.0.1:{port}"')
    probe = None
    try:
        wait_steps_on_bus(port, run_id, 300, timeout=240, node="emt")
        probe = Probe(port, run_id)
        probe.thread.start()
        out, err = p.communicate(timeout=300)
    finally:
        if probe is not None:
            probe.close()
        if p.poll() is None:   # a hung run: end it and its nodes (this test started them)
            import psutil

            for c in psutil.Process(p.pid).children(recursive=True):
                c.kill()
            p.kill()
            p.communicate()
    assert probe.error is None, probe.error
    assert probe.rounds >= 5, probe.rounds                  # the probe was at it for the rest of the run
    assert p.returncode == 0, err[-3000:]

    a, b = _physics(quiet), _physics(hostile)
    for topic in PHYSICS:
        assert len(a[topic]) > 100, topic
        assert a[topic] == b[topic], f"{topic}: the hostile messages changed the physics"
    # the recorder saw them (on the non-exchange keys: 25 of the 37 messages of a round); how many rounds fit in the
    # run depends on the machine's speed (50 rounds, 929 recorded on a quiet one; 87 recorded seen under load)
    assert _probe_messages(hostile) >= 2 * 25

    st = _final_stats(hostile)
    rej = {n: st[n]["rejected"] for n in ("emt", "tsa", "fdne", "controller")}
    assert st["emt"]["steps"] == N_STEPS, st["emt"]
    assert rej["tsa"].get("bad_step", 0) > 0 and rej["tsa"].get("wrong_src", 0) > 0, rej
    assert rej["emt"].get("bad_step", 0) > 0 and rej["emt"].get("missing_field", 0) > 0, rej
    assert rej["controller"].get("bad_step", 0) > 0 and rej["controller"].get("wrong_src", 0) > 0, rej
    assert rej["fdne"].get("bad_step", 0) > 0, rej
    for n, r_n in rej.items():     # the stop in the clock's name from the probe: refused by every node
        assert r_n.get("wrong_src", 0) > 0, (n, r_n)
    assert st["emt"]["stale_inputs"] == 0
    assert _final_stats(quiet)["emt"]["rejected"] == {}


# --- the node adapters' own checks, on messages that passed the wire and the stream gate (a consumer gets such a
# message only in a genuine node's name for the step it expects, but what it refuses must not change its state)

def _kundur_ctx():
    from hil.runtime import config
    from hil.runtime.node import Context

    cfg = config.load(KUNDUR, [f"run.duration_s={DURATION_S}"])
    return cfg, Context.from_config(cfg)


def _vi(k, steps, dt_s=50e-6, seed=0):
    rng = np.random.default_rng(seed + k)
    return wire.Message("vi_block", {"v_pu": rng.normal(size=(steps, 1, 3)), "i_pu": rng.normal(size=(steps, 1, 3)),
                                     "dt_s": dt_s}, run="kundur", src="emt", k=k, t_s=k * T_X)


def _fdne_state(node):
    tails = {p: (node.tail_v[p].copy(), node.tail_i[p].copy()) for p in node.tail_v} if node.tail_v else None
    return tails, node.err2, node.tot2, node.size, sorted(node._proj)


def test_fdne_refuses_blocks_the_emt_does_not_send_before_touching_its_state():
    from hil.nodes.fdne import FdneNode

    cfg, ctx = _kundur_ctx()
    node = FdneNode("fdne", cfg["nodes"]["fdne"], ctx)
    assert (node.exchange_steps, node.block_exchanges) == (20, 10)
    node.handle("emt/vi", _vi(0, 20))                   # the first block: one exchange, then blocks of 10
    node.handle("emt/vi", _vi(10, 200))
    before = _fdne_state(node)
    for msg in (_vi(20, 7), _vi(20, 20), _vi(20, 333), _vi(0, 200), _vi(20, 200, dt_s=1e-4), _vi(20, 100, 1e-4)):
        with pytest.raises(ValueError):
            node.handle("emt/vi", msg)
        after = _fdne_state(node)
        assert after[1:] == before[1:]
        for p in before[0]:
            np.testing.assert_array_equal(after[0][p][0], before[0][p][0])
            np.testing.assert_array_equal(after[0][p][1], before[0][p][1])
    out = node.handle("emt/vi", _vi(20, 200))           # the stream goes on as if nothing had come
    ref = FdneNode("fdne", cfg["nodes"]["fdne"], ctx)
    for k, n in ((0, 20), (10, 200)):
        ref.handle("emt/vi", _vi(k, n))
    assert out == ref.handle("emt/vi", _vi(20, 200))


def test_fdne_projector_cache_is_bounded():
    from hil.nodes.fdne import FdneNode

    cfg, ctx = _kundur_ctx()
    node = FdneNode("fdne", cfg["nodes"]["fdne"], ctx)
    for K in range(3, 60):
        node._off_fundamental(np.zeros((K, 1, 3)), 50e-6)
    assert len(node._proj) <= node._PROJ_MAX


def test_tsa_refuses_a_bad_boundary_before_applying_events_or_integrating():
    from hil.nodes.tsa import TsaNode

    cfg, ctx = _kundur_ctx()
    node = TsaNode("tsa", cfg["nodes"]["tsa"], ctx)
    events = [dict(e) for e in node.events]
    i0 = node.tsa.norton_now().copy()
    k = 13500                                           # after the fault at 13 s: an event is due
    bad = wire.Message("boundary", {"v_pu": np.array([[1.0, 0.0]]), "i_pu": np.ones((2, 2))}, run="kundur",
                       src="emt", k=k, t_s=k * T_X)
    with pytest.raises(ValueError):
        node.handle("emt/boundary", bad)
    assert node.events == events and node.n == 0
    np.testing.assert_array_equal(node.tsa.norton_now(), i0)


def test_emt_refuses_fdne_updates_that_do_not_fit_the_model_in_use():
    from hil.runtime.wire import RejectCounter, WireError
    from hil.nodes.emt_policy import FdneSwap
    from hil.nodes.fdne import FdneNode

    cfg, ctx = _kundur_ctx()
    fdne = FdneNode("fdne", cfg["nodes"]["fdne"], ctx)
    bodies = fdne._model_bodies()
    rejects = RejectCounter("emt")
    ports = [int(p) for p in bodies[0]["ports"].split(",")]
    swap = FdneSwap(bodies, ports, np.ones(len(ports), complex), 60.0, {10: "B10"}, {"B10": 0j},
                    reject=lambda reason, rel, detail: rejects.reject(WireError(reason, detail), rel))
    a, b = bodies[0]["a"], bodies[0]["b"]

    def status(**body):
        return wire.Message("fdne_status", dict(STATUS, updated=True, **body), run="kundur", src="fdne", k=10,
                            t_s=0.01)

    rows = swap.update_rows(status(index=0, a=a, b=b))           # the model's own structure: applied
    assert set(rows) == {"B10"} and len(rows["B10"]["a"][0]) == a.shape[1]
    for bad in (dict(index=0, a=np.zeros((1, 3)), b=np.zeros((1, 4, 1, 1))),    # another order
                dict(index=0, a=a, b=np.zeros((1, 15, 2, 2))),                   # other ports
                dict(index=0, a=np.zeros((2, 14)), b=np.zeros((2, 15, 1, 1))),   # other sections
                dict(index=0, a=np.zeros((1, 10**4)), b=np.zeros((1, 10**4 + 1, 1, 1)))):   # a memory bomb
        assert swap.update_rows(status(**bad)) is None
    assert swap.update_rows(status(index=3, a=a, b=b)) is None
    assert rejects.counts == {"bad_shape": 4, "out_of_range": 1}
