#!/usr/bin/env python3
"""Your own pitch controller: copy this file, change `MyController.step`, run it as the external controller.

It speaks the wire protocol (docs/protocol.md) with nothing but zenoh and msgpack, so the same steps carry over to
any language with a zenoh binding:
    hil run configs/kundur_two_area.toml --controller external        # the run waits for a node named 'controller'
    python nodes/controller_template.py --run kundur --connect tcp/127.0.0.1:7447
"""
from __future__ import annotations

import argparse
import json
import math
import os
import time

import msgpack
import zenoh


class MyController:
    """A proportional pitch controller on rotor over-speed, with the pitch limits and the 10 deg/s rate limit."""

    def __init__(self, ts_s=0.01, kp_deg_per_pu=100.0, omega_ref_pu=1.2, pitch_min_deg=0.0, pitch_max_deg=27.0,
                 rate_deg_s=10.0):
        self.ts_s, self.kp, self.omega_ref = ts_s, kp_deg_per_pu, omega_ref_pu
        self.lo, self.hi, self.rate = pitch_min_deg, pitch_max_deg, rate_deg_s
        self.cmd_deg = 0.0

    def step(self, m: dict) -> float:
        """m: the turbine message body (omega_r_pu, p_e_mw, pitch_deg, ...); returns pitch_cmd_deg."""
        raw = self.kp * (m["omega_r_pu"] - self.omega_ref)
        if not math.isfinite(raw):
            return self.cmd_deg                                  # never send NaN: hold the last command
        step = self.rate * self.ts_s
        raw = min(max(raw, self.cmd_deg - step), self.cmd_deg + step)
        self.cmd_deg = min(max(raw, self.lo), self.hi)
        return self.cmd_deg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", required=True, help="run id ([run] id of the scenario)")
    ap.add_argument("--connect", default=os.environ.get("HIL_ZENOH_CONNECT", "tcp/127.0.0.1:7447").split(",")[0],
                    help="zenoh router endpoint (default: $HIL_ZENOH_CONNECT, else tcp/127.0.0.1:7447, where `hil run "
                         "--controller external` listens)")
    ap.add_argument("--turbines", default="wt1", help="comma-separated turbine names")
    ap.add_argument("--name", default="controller", help="node name the scenario expects")
    ap.add_argument("--emt", default="emt", help="name of the node publishing turbine measurements")
    args = ap.parse_args()

    conf = zenoh.Config()
    conf.insert_json5("mode", '"client"')
    conf.insert_json5("connect/endpoints", f'["{args.connect}"]')
    cred = os.environ.get("HIL_ZENOH_CREDENTIALS")   # a run with bus.auth: your node's own `user:password` file
    if cred:
        user, password = open(cred).read().strip().split(":", 1)
        conf.insert_json5("transport/auth/usrpwd", json.dumps({"user": user, "password": password}))
    session = zenoh.open(conf)
    seq = {}           # per key: 1, 2, 3, ... (the recorder finds gaps by it)
    stop = False
    ctrls, pubs = {}, {}

    def on_turbine(sample):
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            if msg.get("v") != 1 or msg.get("type") != "turbine" or msg.get("run") != args.run:
                return                                           # not for us: drop (a real node counts it)
            wtg = str(sample.key_expr).rsplit("/", 1)[-1]
            cmd = ctrls[wtg].step(msg["body"])
        except (ValueError, KeyError, TypeError, msgpack.UnpackException):
            return
        seq[wtg] = seq.get(wtg, 0) + 1
        reply = {"v": 1, "type": "pitch_cmd", "run": args.run, "src": args.name, "k": msg["k"], "t_s": msg["t_s"],
                 "wall_ns": time.time_ns(), "seq": seq[wtg], "body": {"pitch_cmd_deg": cmd}}
        pubs[wtg].put(msgpack.packb(reply))

    def on_control(sample):
        nonlocal stop
        try:
            msg = msgpack.unpackb(sample.payload.to_bytes(), raw=False)
            stop = msg["src"] == args.emt and msg["body"]["cmd"] == "stop"     # only the clock ends a run
        except Exception:
            pass

    subs = []
    for wtg in args.turbines.split(","):
        ctrls[wtg] = MyController()
        pubs[wtg] = session.declare_publisher(f"hil/{args.run}/{args.name}/pitch/{wtg}", express=True,
                                              priority=zenoh.Priority.REAL_TIME,
                                              congestion_control=zenoh.CongestionControl.BLOCK)
        subs.append(session.declare_subscriber(f"hil/{args.run}/{args.emt}/turbine/{wtg}", on_turbine))
    subs.append(session.declare_subscriber(f"hil/{args.run}/{args.emt}/control", on_control))
    token = session.liveliness().declare_token(f"hil/{args.run}/alive/{args.name}")   # now we are ready
    try:
        while not stop:
            time.sleep(0.05)
    except KeyboardInterrupt:
        pass
    token.undeclare()
    session.close()


if __name__ == "__main__":
    main()
