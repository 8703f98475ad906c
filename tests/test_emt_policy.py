"""The EMT node's policies (nodes/emt_policy.py), driven step by step without a bus: what the study area gets when
the TSA is late, lost or refused, and when the controller node is silent, lost or out of range.

References: the policies' own documented rules (docs/cosim.md "Lost nodes"): the TSA's reply held, the fixed
equivalent after tsa_fallback_s, the local safety controller after safety_timeout_s; times exact to one exchange."""
import numpy as np
import pytest

from hil.runtime import wire
from hil.nodes.emt_policy import FdneSwap, NortonSupply, PitchSupervisor

T_X = 1e-3


def _msg(mtype, body, k):
    return wire.Message(mtype, body, run="r", src="x", k=k, t_s=k * T_X)


def _norton(k, i):
    return _msg("norton", {"i_norton_pu": np.array([[i.real, i.imag]])}, k)


class _Log:
    def __init__(self):
        self.events, self.rejects = [], []

    def event(self, level, code, text):
        self.events.append(code)

    def reject(self, reason, rel, detail):
        self.rejects.append((reason, rel))


def _swap(log):
    """A one-port FDNE of order 1 (a pure conductance of 2 pu at every frequency: b0 = 2, a1 = b1 = 0)."""
    body = {"index": 0, "ports": "10", "dt_s": 50e-6, "a": np.zeros((1, 1)), "b": np.array([[[[2.0]], [[0.0]]]])}
    return FdneSwap([body], [10], np.array([1.0 + 0j]), 60.0, {10: "B10"}, {"B10": 0.5 + 0.1j}, reject=log.reject)


def test_norton_currents_held_then_fixed_equivalent_then_back():
    log = _Log()
    sup = NortonSupply("tsa", ["B10"], 0.5, _swap(log), event=log.event, reject=log.reject)
    assert sup.currents(None, 0.0) is None                       # nothing before the first reply
    first = _norton(0, 1.0 + 2.0j)
    assert sup.currents(first, 1 * T_X) == {"B10": 1.0 + 2.0j}
    for k in range(2, 501):                                      # held for tsa_fallback_s of simulated time
        assert sup.currents(first, k * T_X) == {"B10": 1.0 + 2.0j}, k
    assert log.events == []
    got = sup.currents(first, 502 * T_X)                         # 0.501 s after the last fresh reply
    assert log.events == ["tsa_fallback"] and got == {"B10": 0.5 + 0.1j}    # the initial power-flow currents
    got = sup.currents(_norton(600, 3.0 + 0j), 601 * T_X)
    assert log.events == ["tsa_fallback", "tsa_back"] and got == {"B10": 3.0 + 0j}


def test_a_reply_of_the_wrong_shape_is_counted_once_and_the_last_good_one_held():
    log = _Log()
    sup = NortonSupply("tsa", ["B10"], 0.5, _swap(log), event=log.event, reject=log.reject)
    sup.currents(_norton(0, 1.0 + 0j), 0.0)
    bad = _msg("norton", {"i_norton_pu": np.zeros((2, 2))}, 1)
    assert sup.currents(bad, 0.001) == {"B10": 1.0 + 0j}
    assert sup.currents(bad, 0.002) == {"B10": 1.0 + 0j}
    assert log.rejects == [("bad_shape", "tsa/norton")]


def test_an_fdne_swap_corrects_the_reply_made_for_the_old_model_and_moves_the_fallback():
    log = _Log()
    swap = _swap(log)
    sup = NortonSupply("tsa", ["B10"], 0.5, swap, event=log.event, reject=log.reject)
    assert swap.y0[0, 0] == pytest.approx(2.0)
    swap.remember_vb(4, np.array([1.1 + 0j]))
    status = _msg("fdne_status", {"updated": True, "index": 0, "a": np.zeros((1, 1)),
                                  "b": np.array([[[[3.0]], [[0.0]]]])}, 5)
    rows = swap.take(status, 5)
    assert set(rows) == {"B10"} and swap.take(status, 6) is None          # looked at once
    # the reply to step 4 subtracted Y_old V_b(4) = 2 * 1.1; the EMT now carries Y_new = 3: add (2 - 3) * 1.1
    assert sup.currents(_norton(4, 1.0 + 0j), 0.005)["B10"] == pytest.approx(1.0 - 1.1)
    assert swap.i_norton_fallback["B10"] == pytest.approx(0.5 + 0.1j + (2.0 - 3.0) * 1.0)
    wrong = _msg("fdne_status", {"updated": True, "index": 7, "a": np.zeros((1, 1)), "b": np.zeros((2, 1, 1))}, 15)
    assert swap.take(wrong, 15) is None and log.rejects == [("out_of_range", "fdne/status")]


class _Safety:
    def __init__(self):
        self.resets, self.steps = 0, 0

    def reset(self):
        self.resets += 1

    def step(self, meas, t_now_s):
        self.steps += 1
        return {"pitch_cmd_deg": 7.0}


def _cmd(k, deg):
    return _msg("pitch_cmd", {"pitch_cmd_deg": deg}, k)


def test_pitch_safety_controller_after_the_timeout_and_hand_back():
    log, safety = _Log(), _Safety()
    sup = PitchSupervisor("wt1", "controller", safety, "pi", 0.1, (0.0, 27.0), 2.0, event=log.event)
    sup.take(None, 0.0, False)
    assert sup.cmd_deg == 2.0 and not sup.safety_on                 # the initial pitch until a command comes
    sup.take(_cmd(0, 3.0), 0.01, False)
    assert sup.cmd_deg == 3.0
    sup.take(_cmd(0, 3.0), 0.11, False)                             # 0.1 s without a fresh one: not yet
    assert not sup.safety_on
    sup.take(_cmd(0, 3.0), 0.111, False)
    assert sup.safety_on and safety.resets == 1 and log.events == ["safety_pitch_on"]
    sup.local_step({}, 0.111)
    assert sup.cmd_deg == 7.0
    sup.take(_cmd(120, 4.0), 0.121, True)                           # fresh, but its node is lost: stays local
    assert sup.safety_on
    sup.take(_cmd(130, 4.0), 0.131, False)
    assert not sup.safety_on and sup.cmd_deg == 4.0 and log.events == ["safety_pitch_on", "safety_pitch_off"]


def test_pitch_commands_outside_the_servo_range_are_clamped_and_flagged_once_a_second():
    log = _Log()
    sup = PitchSupervisor("wt1", "controller", _Safety(), "pi", 0.1, (0.0, 27.0), 0.0, event=log.event)
    for k, deg in enumerate((-5.0, 90.0, 12.0)):
        sup.take(_cmd(k, deg), 0.01 * k, False)
    assert sup.cmd_deg == 12.0 and sup.clamped == 2 and log.events == ["command_clamped"]
    sup.take(_cmd(3, 90.0), 1.5, False)
    assert sup.cmd_deg == 27.0 and log.events == ["command_clamped", "command_clamped"]
