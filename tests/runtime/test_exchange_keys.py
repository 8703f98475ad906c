"""Exchange messages (boundary, norton) travel on hil/<run>/<node>/@x/<signal>, which the recorder's and viewer's
hil/<run>/** does not match; the recorder gets them from the publisher's tap and writes them on the plain keys.
Real zenoh sessions (one process, peer mode), a real MCAP file."""
import threading
import time

import numpy as np
import pytest

from hil.runtime import bus as busmod
from hil.runtime import mcapio, messages, wire  # noqa: F401  (messages registers the types)
from hil.runtime.recorder import McapRecorder


def _boundary(k):
    return {"v_pu": messages.phasor_rows([1.0 + 0.01j * k]), "i_pu": messages.phasor_rows([2.0 - 0.1j])}


def test_keys_of_exchange_and_other_types():
    assert busmod.wire_key("r", "emt", "boundary", "boundary") == "hil/r/emt/@x/boundary"
    assert busmod.wire_key("r", "emt", "turbine/wt1", "turbine") == "hil/r/emt/turbine/wt1"
    assert busmod.sub_key("r", "tsa/norton", "norton") == "hil/r/tsa/@x/norton"
    assert busmod.sub_key("r", "emt/turbine/*", "turbine") == "hil/r/emt/turbine/*"
    assert busmod.logical_key("hil/r/emt/@x/boundary") == "hil/r/emt/boundary"
    assert busmod.logical_key("hil/r/emt/vi") == "hil/r/emt/vi"


@pytest.fixture
def router_endpoint():
    port = busmod.free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    stop = threading.Event()
    th = threading.Thread(target=busmod.run_router, args=([ep],), kwargs={"stop": stop}, daemon=True)
    th.start()
    assert busmod.wait_listening(ep)
    yield ep
    stop.set()
    th.join(timeout=5.0)


def test_wildcard_does_not_get_exchange_messages_the_tap_does(router_endpoint):
    run = f"xk{time.monotonic_ns() % 10**9}"
    pub_bus = busmod.Bus(run, "emt", {"connect": [router_endpoint]})
    sub_bus = busmod.Bus(run, "rec", {"connect": [router_endpoint]})
    try:
        wild = sub_bus.raw_inbox(f"hil/{run}/**")
        exact = sub_bus.inbox(busmod.sub_key(run, "emt/boundary", "boundary"), expect_type="boundary")
        time.sleep(0.5)
        p = pub_bus.publisher("boundary", "boundary", "loop")
        n = busmod.TAP_MAX + 5
        for k in range(n):
            p.send(_boundary(k), k, k * 1e-3)
        pub_bus.tap_flush()
        got = []
        t_end = time.monotonic() + 5.0
        while len(got) < n and time.monotonic() < t_end:
            item = exact.get(False)
            if item is None:
                time.sleep(0.01)
                continue
            got.append(item)
        assert [m.k for _, m, _ in got] == list(range(n))
        assert got[0][0] == f"hil/{run}/emt/boundary"          # consumers see the plain key
        time.sleep(0.3)
        seen = []
        while (item := wild.get(False)) is not None:
            seen.append(item)
        keys = {k for k, _, _ in seen}
        assert keys == {f"hil/{run}/emt/tap"}, keys            # never the direct message
        taps = [wire.decode(data, expect_type="tap").body for _, data, _ in seen]
        assert [len(t["payloads"]) for t in taps] == [busmod.TAP_MAX, 5]
        assert pub_bus.published == {"boundary": n, "tap": 2}
    finally:
        pub_bus.close()
        sub_bus.close()


def test_recorder_writes_tap_contents_on_plain_keys(tmp_path):
    run = "r1"
    payloads = [wire.encode(wire.Message(type="boundary", body=_boundary(k), run=run, src="emt", k=k, t_s=k * 1e-3,
                                         wall_ns=1000 + k, seq=k + 1)) for k in range(3)]
    tap = wire.encode(wire.Message(type="tap", body={"signals": "boundary,boundary,boundary", "payloads": payloads},
                                   run=run, src="emt", k=2, t_s=2e-3, wall_ns=2000, seq=1))
    bad = wire.encode(wire.Message(type="tap", body={"signals": "boundary", "payloads": payloads}, run=run, src="emt",
                                   k=2, t_s=2e-3, wall_ns=2000, seq=2))
    path = tmp_path / "t.mcap"
    rec = McapRecorder(path, {"purpose": "test"})
    rec.write(f"hil/{run}/emt/tap", tap, 5000)
    rec.write(f"hil/{run}/emt/tap", bad, 5001)        # 1 signal for 3 payloads: kept as sent, counted invalid
    rec.close()
    counts = mcapio.channel_counts(path)
    assert counts == {f"hil/{run}/emt/boundary": 3, f"hil/{run}/emt/tap": 1}
    assert rec.invalid == 1
    msgs = [m for _, _, m in mcapio.iter_messages(path, topics="*/emt/boundary")]
    assert [m.k for m in msgs] == [0, 1, 2] and [m.seq for m in msgs] == [1, 2, 3]
    assert np.allclose(messages.rows_phasor(msgs[1].body["v_pu"]), [1.0 + 0.01j])


def test_phasor_rows_round_trip_and_shape_error():
    z = np.array([1 + 2j, -3.5 - 0.25j])
    r = messages.phasor_rows(z)
    assert r.shape == (2, 2) and np.array_equal(r, [[1.0, 2.0], [-3.5, -0.25]])
    assert np.array_equal(messages.rows_phasor(r), z)
    assert np.array_equal(messages.rows_phasor(r.tolist()), z)
    with pytest.raises(ValueError, match=r"\(N, 2\)"):
        messages.rows_phasor(np.zeros((2, 3)))
