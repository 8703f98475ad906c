"""The in-process harness (hil/runtime/harness.py): the real node objects driven step by step without zenoh.

Reference: a lockstep run of the same config over the bus (`hil run`, real processes): the harness must give its
exchange, control and measurement payloads bit for bit, else it would not be testing the nodes' logic."""
import json

import numpy as np
import pytest

from hil.runtime import config, mcapio
from hil.runtime.harness import Harness, HarnessError
from hil.runtime.node import Context
from tests.runtime.conftest import hil

KUNDUR = "configs/kundur_two_area.toml"
TOPICS = ("emt/boundary", "tsa/norton", "controller/pitch/wt1", "emt/turbine/wt1", "fdne/status", "tsa/machines")


def _plain(m):
    return m.k, json.dumps({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in m.body.items()})


@pytest.mark.integration
def test_the_harness_gives_the_payloads_of_a_lockstep_run_bit_for_bit(tmp_path, run_id):
    rec = tmp_path / "k.mcap"
    r = hil("run", KUNDUR, "--duration", "1.5", "--mode", "lockstep", "--record", str(rec), "--run-id", run_id,
            "--set", "run.sched_fifo=false", timeout=400)
    assert r.returncode == 0, r.stderr[-3000:]
    cfg = config.load(KUNDUR, ["run.duration_s=1.5", 'run.mode="lockstep"', f'run.id="{run_id}"'])
    h = Harness(cfg).run()
    for topic in TOPICS:
        bus = [_plain(m) for _, _, m in mcapio.iter_messages(rec, topics=f"*/{topic}")]
        here = [_plain(m) for m in h.messages[topic]]
        assert len(bus) > 10 and here == bus, topic
    assert h.rejects["emt"] == {} and h.k == 1500


def test_a_reply_that_never_comes_stops_the_harness_naming_the_input_and_the_step():
    """A controller that stops answering after 0.2 s (a stand-in node given to the harness): lockstep cannot go on,
    and the harness says which reply to which step is missing, at the step it is due (controller period 10
    exchanges, declared latency 5: the reply to step 200 is due at 205)."""
    from hil.nodes.controller import ControllerNode

    cfg = config.load(KUNDUR, ["run.duration_s=0.5", 'run.mode="lockstep"'])

    class Silent(ControllerNode):
        def handle(self, key, msg):
            out = super().handle(key, msg)
            return out if msg.t_s < 0.2 - 1e-9 else {}

    ctrl = Silent("controller", cfg["nodes"]["controller"], Context.from_config(cfg))
    h = Harness(cfg, nodes={"controller": ctrl})
    with pytest.raises(HarnessError, match="step 205: no reply on controller/pitch/wt1 for step 200"):
        h.run()
    assert h.k == 205 and np.isclose(h.messages["controller/pitch/wt1"][-1].t_s, 0.19)


def test_the_clock_and_the_harness_share_one_schedule_of_inputs():
    """hil.runtime.node._Due (ClockNode's loop and the harness): at step k an input reads the replies to step k - delay
    (its own delay, else run.delay_steps), due on its period, the newest reply with k <= that step."""
    from types import SimpleNamespace as NS

    from hil.runtime.node import Input, _Due, _Mailbox

    ins = [Input("tsa/norton", "norton"), Input("controller/pitch/wt1", "pitch_cmd", period=10, delay=5)]
    boxes = {i.key: _Mailbox(None, i.key.split("/")[0], i.period, 1e-3) for i in ins}
    due = _Due(ins, boxes, 1)
    assert due.at(0) == []
    assert [(i.key, m, d) for i, _, _, m, d in due.at(5)] == [("tsa/norton", 4, True), ("controller/pitch/wt1", 0, True)]
    assert [(i.key, m, d) for i, _, _, m, d in due.at(7)] == [("tsa/norton", 6, True), ("controller/pitch/wt1", 2,
                                                                                          False)]
    due.begin(20)
    box = boxes["controller/pitch/wt1"]
    for k in (0, 10):
        assert box.put(NS(k=k, t_s=k * 1e-3, src="controller")) == ""
    assert box.put(NS(k=30, t_s=0.03, src="controller")).startswith("k=30, clock at step 20")   # a future step
    held = {"controller/pitch/wt1": None}
    assert due.read(box, 12, held, "controller/pitch/wt1").k == 10 and held["controller/pitch/wt1"].k == 10
    assert due.read(box, 14, held, "controller/pitch/wt1") is None and held["controller/pitch/wt1"].k == 10


def test_a_lost_node_ends_the_run_as_in_lockstep_unless_keep_going():
    """Harness.lose: as a node whose process died in a lockstep run over the bus (ClockNode._lost_in_lockstep)."""
    from hil.runtime.node import NodeError

    h = Harness(config.load(KUNDUR, ["run.duration_s=0.3"]))
    h.run(100)
    h.lose("fdne")
    with pytest.raises(NodeError, match="lockstep: node 'fdne' lost at step 100"):
        h.step()
    h = Harness(config.load(KUNDUR, ["run.duration_s=0.3", "run.keep_going=true"]))
    h.run(100)
    h.lose("fdne")
    h.run()
    assert h.k == 300 and h.rt["emt"].stats.nondeterministic_from_k == 100
    assert [c for _, _, c, _ in h.events["emt"]] == ["node_lost", "nondeterministic"]
    assert max(m.k for m in h.messages["fdne/status"]) < 100      # it answered nothing once lost
