"""The Kundur co-simulation: over the bus (all nodes, real processes, real zenoh, a real MCAP) lockstep is
deterministic; in the in-process harness (the same node objects, payloads bit for bit those of `hil run`:
tests/test_harness.py) the study area starts in the power-flow steady state, and the FDNE + Norton interface holds the
boundary there."""
import json

import numpy as np
import pytest

from hil.runtime import config, mcapio
from hil.runtime.harness import Harness
from tests.runtime.conftest import hil

KUNDUR = "configs/kundur_two_area.toml"


@pytest.mark.integration
def test_kundur_lockstep_same_seed_gives_identical_metrics_and_payloads(tmp_path, run_id):
    recs, mets = [], []
    for i in range(2):
        rec = tmp_path / f"k{i}.mcap"
        r = hil("run", KUNDUR, "--duration", "1.5", "--record", str(rec), "--run-id", run_id, timeout=300)
        assert r.returncode == 0, r.stderr[-3000:]
        m = json.loads(hil("metrics", str(rec), "--json").stdout)
        mets.append(m["turbines"])
        recs.append(rec)
    assert mets[0] == mets[1]
    for topic in ("emt/boundary", "tsa/norton", "controller/pitch/wt1", "emt/turbine/wt1"):
        a, b = ([(m.k, json.dumps({k: (v.tolist() if hasattr(v, "tolist") else v) for k, v in m.body.items()}))
                 for _, _, m in mcapio.iter_messages(r, topics=f"*/{topic}")] for r in recs)
        assert a == b and len(a) > 100, topic


def test_kundur_starts_in_the_power_flow_steady_state():
    """Reference: the power flow the equivalent was built from (hil reduce) with the farm at 200 MW: with the wind held,
    the boundary voltage magnitude and the machine speeds stay put (0.5 % and 1e-4 pu over 0.5 s). The residual drift
    (|V_b| +0.37 %/s, speeds +4e-5 pu/s) comes from the farm's 198 MW and its Q at the PCC versus the case's 200 MW,
    0 Mvar injection at bus 12 (docs/results.md)."""
    cfg = config.load(KUNDUR, ["run.duration_s=0.5", "nodes.emt.wind_fade_in_s=100.0"])
    h = Harness(cfg).run()
    assert h.k == 500
    v = np.array([complex(*m.body["v_pu"][0]) for m in h.messages["emt/boundary"]])
    assert np.max(np.abs(np.abs(v[40:]) - abs(v[40]))) / abs(v[40]) < 5e-3   # after the phasor DFT's first cycle
    sp = np.array([m.body["speed_pu"] for m in h.messages["tsa/machines"]])
    assert np.max(np.abs(sp - 1.0)) < 1e-4
    p = [m.body["p_e_mw"] for m in h.messages["emt/turbine/wt1"]]
    assert abs(np.mean(p) - 200.0) < 3.0                               # the farm delivers the power-flow 200 MW
