"""The IEEE 39 co-simulation (two farms, two-port parallel-form FDNE with mutual terms, real processes, real bus):
the study area starts in the power-flow steady state and the FDNE + Norton interface holds both boundaries there."""
import numpy as np
import pytest

from hil.runtime import mcapio
from tests.runtime.conftest import hil

pytestmark = pytest.mark.integration
IEEE39 = "configs/ieee39.toml"


def test_ieee39_starts_in_the_power_flow_steady_state(tmp_path, run_id):
    """Reference: the case39 power flow the equivalent was built from (hil reduce configs/reduce/ieee39.toml), the
    farms at 200 MW each. With the wind held for 0.5 s: both boundary voltage magnitudes stay within 0.5 % (after the
    phasor DFT's first cycle), the aggregate machines' speeds within 1e-3 pu, each farm delivers 200 MW +- 3 MW; the
    FDNE node's off-fundamental prediction error stays below 1 % of the boundary current (measured < 1e-4)."""
    rec = tmp_path / "i.mcap"
    r = hil("run", IEEE39, "--duration", "0.5", "--record", str(rec), "--run-id", run_id,
            "--set", "nodes.emt.wind_fade_in_s=100.0", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    v = np.array([[complex(*row) for row in m.body["v_pu"]]
                  for _, _, m in mcapio.iter_messages(rec, topics="*/emt/boundary")])
    assert v.shape[1] == 2
    drift = np.max(np.abs(np.abs(v[40:]) - np.abs(v[40])) / np.abs(v[40]), axis=0)
    assert np.all(drift < 5e-3), drift
    sp = np.array([m.body["speed_pu"] for _, _, m in mcapio.iter_messages(rec, topics="*/tsa/machines")])
    assert np.max(np.abs(sp - 1.0)) < 1e-3
    for wt in ("wt17", "wt26"):
        p = [m.body["p_e_mw"] for _, _, m in mcapio.iter_messages(rec, topics=f"*/emt/turbine/{wt}")]
        assert abs(np.mean(p) - 200.0) < 3.0, (wt, np.mean(p))
    st = [(m.body["err_rms_pu"], m.body["i_rms_pu"]) for _, _, m in mcapio.iter_messages(rec, topics="*/fdne/status")]
    assert len(st) > 20 and all(e < 0.01 * i for e, i in st), st[:5]
