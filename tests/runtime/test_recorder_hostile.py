"""The recorder survives any one message (issue 29, item 1, first step): a tap nested in a tap 1,000 levels deep (it
ended the recorder with a RecursionError before), header values MCAP cannot hold, and garbage are recorded as sent on
their keys, counted invalid; what follows them is recorded as usual and the file is readable."""
import msgpack
from hil.runtime import mcapio, wire
from hil.runtime.recorder import McapRecorder

RUN = "hostile"


def _tap(inner: bytes, depth: int) -> bytes:
    for i in range(depth):
        inner = wire.encode(wire.Message(type="tap", body={"signals": "tap", "payloads": [inner]}, run=RUN,
                                         src="controller", k=1, t_s=1e-3, wall_ns=1, seq=i + 1))
    return inner


def _pitch(k: int) -> bytes:
    return wire.encode(wire.Message(type="pitch_cmd", body={"pitch_cmd_deg": 1.0}, run=RUN, src="controller", k=k,
                                    t_s=k * 1e-3, wall_ns=10 + k, seq=k + 1))


def test_a_deeply_nested_tap_and_bad_headers_do_not_end_the_recording(tmp_path):
    path = tmp_path / "h.mcap"
    rec = McapRecorder(path, {"purpose": "test"}, run_id=RUN)
    rec.write(f"hil/{RUN}/controller/pitch/wt1", _pitch(0), 100)
    rec.write(f"hil/{RUN}/controller/tap", _tap(_pitch(1), 1000), 101)          # 109 KB of taps in taps
    bad = msgpack.packb({"v": wire.SCHEMA_VERSION, "type": "pitch_cmd", "run": RUN, "src": "controller", "k": 2,
                         "t_s": 2e-3, "wall_ns": 2 ** 64 - 1, "seq": 3, "body": {"pitch_cmd_deg": 1.0}})
    rec.write(f"hil/{RUN}/controller/pitch/wt1", bad, 102)                       # a publish time MCAP cannot hold
    rec.write(f"hil/{RUN}/controller/pitch/wt1", b"\xc1garbage", 103)
    rec.write(f"hil/{RUN}/controller/pitch/wt1", _pitch(3), 104)
    rec.close()
    counts = mcapio.channel_counts(path)
    assert counts[f"hil/{RUN}/controller/pitch/wt1"] == 4     # 0, the bad time, garbage, 3 (not the one in the taps)
    assert counts[f"hil/{RUN}/controller/tap"] == 1            # the second tap of the 1,000, as sent (not opened)
    assert rec.invalid == 2                                    # that tap and the garbage
    ks = [m.k for _, _, m in mcapio.iter_messages(path, topics="*/pitch/wt1")]   # readers skip what is invalid
    assert ks == [0, 3]
