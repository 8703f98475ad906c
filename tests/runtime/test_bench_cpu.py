"""`hil bench lockstep`'s CPU figures (issue 15, item 1): CPU time per exchange of every process of a real run (five
node processes, the embedded router, the launcher) and the physics share, both over the same window of the stepping.

The physics share is the CPU time of the physics calls of one thread of a process, so it cannot exceed that
process's CPU over the same window: a window that took in the start-up (the first exchanges load the JIT caches)
for one figure and not for the other broke that (measured: FDNE physics 72 us against 67 us of process CPU)."""
import pytest

from hil.runtime.bench import run_scenario_bench

pytestmark = pytest.mark.integration


def test_cpu_per_exchange_of_every_process_and_the_physics_share():
    res = run_scenario_bench("configs/kundur_two_area.toml", "lockstep", 4.0, ["run.id=\"cpu\""], record=False)
    assert res["rc"] == 0
    cpu, phys = res["cpu_us_per_exchange"], res["physics_us_per_exchange"]
    assert set(cpu) == {"emt", "tsa", "fdne", "controller", "router", "launcher"}
    assert all(cpu[n] > 0 for n in ("emt", "tsa", "fdne", "controller", "launcher")), cpu
    assert cpu["router"] >= 0, cpu   # peers talk directly: the router may use less than one 10 ms tick
    assert res["cpu_us_per_exchange_total"] == pytest.approx(sum(cpu.values()), abs=0.5)
    assert set(phys) == {"emt", "tsa", "fdne", "controller"}
    for n, p in phys.items():
        assert 0 < p <= cpu[n], (n, p, cpu[n])
    assert 0 < res["physics_share_pct"] < 100


def test_pingpong_measures_both_paths_over_every_round_trip():
    """`hil bench pingpong`: real processes, a real router, the nodes' publish/take path and a raw socket; each side
    reports the CPU of exactly the measured round trips (the pong stops at the last one, so a lost echo would hang
    the ping rather than give a figure)."""
    from hil.runtime.bench import run_pingpong

    res = run_pingpong(300, False)
    for k in ("zenoh_ping_cpu_us", "zenoh_pong_cpu_us", "zenoh_rtt_us", "tcp_ping_cpu_us", "tcp_pong_cpu_us",
              "tcp_rtt_us"):
        assert res[k] > 0, (k, res)
    assert res["zenoh_cpu_us_per_round_trip"] == pytest.approx(res["zenoh_ping_cpu_us"] + res["zenoh_pong_cpu_us"],
                                                               abs=0.2)
