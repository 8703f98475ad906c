"""The zenoh settings run integrity rests on (issue 14, docs/performance.md): a stalled process keeps its links for
the lease, a blocked publisher waits as long, and no message goes through zenoh's shared-memory pool (whose
exhaustion lost and corrupted large messages under load)."""
import json

from hil.runtime import bus, config


def _get(conf, key):
    return json.loads(conf.get_json(key))


def test_every_session_has_the_lease_the_block_wait_and_no_shared_memory():
    lease = config.BUS_SPEC["lease_ms"].default
    assert lease == bus.DEFAULT_LEASE_MS >= 30000
    for mode in ("peer", "client", "router"):
        conf = bus.zenoh_config({}, mode=mode)
        assert _get(conf, "transport/link/tx/lease") == lease
        assert _get(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close") == lease * 1000
        assert _get(conf, "transport/shared_memory/enabled") is False


def test_the_configured_lease_is_used():
    conf = bus.zenoh_config({"lease_ms": 5000})
    assert _get(conf, "transport/link/tx/lease") == 5000
    assert _get(conf, "transport/link/tx/queue/congestion_control/block/wait_before_close") == 5_000_000


def test_the_recorder_and_the_viewer_are_clients():
    from hil.runtime.recorder import RecorderNode
    from hil.runtime.viewer import ViewerNode

    assert RecorderNode.BUS_MODE == ViewerNode.BUS_MODE == "client"
