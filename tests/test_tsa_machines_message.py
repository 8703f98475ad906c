"""The TSA node's machine states (hil/<run>/tsa/machines): electrical power and field voltage of each aggregate.

Reference: the power flow's generation. A machine's electrical power at the start of a run equals the generation it
was initialised from: in IEEE 39 (MATPOWER case39) G39 is its own group and a PV generator at 1000 MW; in Kundur
(Example 12.6) the group G1+G2 is two PV generators at 700 MW each. Tolerance 0.5 % (measured 0.15 % and 0.23 %:
the study area starts 0.4 % off the power-flow point, docs/results.md "Starting point"). The field voltage is the
exciter's output, inside its ceiling (ST1A, +7 / -6.4 pu, docs/grid.md), and not zero (it was, before 2026-12-22)."""
import numpy as np
import pytest

from hil.runtime import config
from hil.runtime.harness import Harness


@pytest.mark.parametrize("path, machine, p_mw", [("configs/ieee39.toml", "G39", 1000.0),
                                                 ("configs/kundur_two_area.toml", "G1+G2", 1400.0)])
def test_machine_power_and_field_voltage_are_published(path, machine, p_mw):
    cfg = config.load(path, ["run.duration_s=0.05", 'run.mode="lockstep"'])
    h = Harness(cfg).run()
    m = h.messages["tsa/machines"][0]
    names = m.body["names"].split(",")
    p_e = dict(zip(names, m.body["p_e_pu"]))
    assert p_e[machine] * 100.0 == pytest.approx(p_mw, rel=5e-3)       # 100 MVA system base
    efd = np.asarray(m.body["efd_pu"])
    assert efd.shape == (len(names),) and np.all(efd > 0.5) and np.all(efd < 7.0)
