"""The IEEE 39 co-simulation (two farms, two-port parallel-form FDNE with mutual terms): over the bus (all nodes, real
processes, real zenoh, a real MCAP) it gives the payloads of the in-process harness bit for bit; in the harness the
study area starts in the power-flow steady state and the FDNE + Norton interface holds both boundaries there."""
import json

import numpy as np
import pytest

from hil.runtime import config, mcapio
from hil.runtime.harness import Harness
from tests.runtime.conftest import hil

IEEE39 = "configs/ieee39.toml"
TOPICS = ("emt/boundary", "tsa/norton", "fdne/status", "tsa/machines", "emt/turbine/wt17", "emt/turbine/wt26",
          "controller/pitch/wt17", "controller/pitch/wt26")


def _plain(m):
    return m.k, json.dumps({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in m.body.items()})


@pytest.mark.integration
def test_ieee39_over_the_bus_gives_the_harness_payloads_bit_for_bit(tmp_path, run_id):
    """The end-to-end run of this case (real processes, real zenoh, the recorder's MCAP, complete): every exchange,
    control and measurement payload of both ports and both farms equals the harness's, so the harness tests below
    test what a run over the bus computes."""
    rec = tmp_path / "i.mcap"
    r = hil("run", IEEE39, "--duration", "0.3", "--record", str(rec), "--run-id", run_id,
            "--set", "run.sched_fifo=false", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    assert mcapio.metadata_record(rec, "hil.completeness")["complete"] == "true"
    cfg = config.load(IEEE39, ["run.duration_s=0.3", f'run.id="{run_id}"'])
    h = Harness(cfg).run()
    for topic in TOPICS:
        bus = [_plain(m) for _, _, m in mcapio.iter_messages(rec, topics=f"*/{topic}")]
        here = [_plain(m) for m in h.messages[topic]]
        assert len(bus) >= 30 and here == bus, topic
    assert h.k == 300


def test_ieee39_starts_in_the_power_flow_steady_state():
    """Reference: the case39 power flow the equivalent was built from (hil reduce configs/reduce/ieee39.toml), the
    farms at 200 MW each. With the wind held for 0.5 s: both boundary voltage magnitudes stay within 0.5 % (after the
    phasor DFT's first cycle), the aggregate machines' speeds within 1e-3 pu, each farm delivers 200 MW +- 3 MW; the
    FDNE node's off-fundamental prediction error stays below 1 % of the boundary current (measured < 1e-4)."""
    cfg = config.load(IEEE39, ["run.duration_s=0.5", "nodes.emt.wind_fade_in_s=100.0"])
    h = Harness(cfg).run()
    assert h.k == 500
    v = np.array([[complex(*row) for row in m.body["v_pu"]] for m in h.messages["emt/boundary"]])
    assert v.shape[1] == 2
    drift = np.max(np.abs(np.abs(v[40:]) - np.abs(v[40])) / np.abs(v[40]), axis=0)
    assert np.all(drift < 5e-3), drift
    sp = np.array([m.body["speed_pu"] for m in h.messages["tsa/machines"]])
    assert np.max(np.abs(sp - 1.0)) < 1e-3
    for wt in ("wt17", "wt26"):
        p = [m.body["p_e_mw"] for m in h.messages[f"emt/turbine/{wt}"]]
        assert abs(np.mean(p) - 200.0) < 3.0, (wt, np.mean(p))
    st = [(m.body["err_rms_pu"], m.body["i_rms_pu"]) for m in h.messages["fdne/status"]]
    assert len(st) > 20 and all(e < 0.01 * i for e, i in st), st[:5]
