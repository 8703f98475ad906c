"""Placeholder kind for a node the launcher does not start: your own process takes its name on the bus.

`hil run CONFIG --controller external` replaces the controller by this: the clock node waits (run.start_timeout_s)
for a liveliness token hil/<run>/alive/<name> from any process that speaks docs/protocol.md, e.g.
`python nodes/controller_template.py --run <run> --connect tcp/127.0.0.1:7447`.
"""
from __future__ import annotations

from hil.runtime.config import Spec
from hil.runtime.node import NodeBase


class ExternalNode(NodeBase):
    KIND = "external"
    EXTERNAL = True
    PARAMS = {"hint": Spec(str, "", "how to start it (printed by the launcher while it waits)"),
              "reads": Spec(list, [], "with authentication (hil acl): keys it may read besides the clock's turbine "
                            "measurements, relative to hil/<run>/ as they travel (e.g. 'emt/wind/*', "
                            "'emt/@x/boundary')", item=str)}

    @classmethod
    def reads(cls, name, params, cfg):
        """A controller of yours reads the clock's turbine measurements (docs/protocol.md), and what you add."""
        return {f"{cfg['clock']}/turbine/*": "turbine", **{k: None for k in params.get("reads", [])}}

    def run(self, rt):
        raise RuntimeError("an external node is started by you, not by hil (see nodes/external.py)")
