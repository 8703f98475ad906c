"""The run's access control list, generated from its configuration (docs/security.md): default deny; every node
publishes, serves and declares tokens only under its own name and subscribes only to what its kind reads
(NodeBase.reads / queries). `hil acl CONFIG` prints it; `hil run` with bus.auth gives it to the router."""
from __future__ import annotations

from hil.runtime import registry
from hil.runtime.keys import EXCHANGE_CHUNK, alive_key, key, keys_include, sub_key
from hil.runtime.security import SecurityError


def _rule(rid: str, flows: list[str], messages: list[str], keys: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": sorted(set(keys))}


def access(cfg: dict) -> dict[str, dict]:
    """Per identity, what it may do on the bus: {"owns": [node name], "reads": [wire key], "queries": [key]}."""
    run, clock = cfg["run"]["id"], cfg["clock"]
    out: dict[str, dict] = {}
    for name, table in cfg["nodes"].items():
        cls = registry.resolve(table["kind"], source=f"[nodes.{name}] kind")
        reads = [sub_key(run, rel, mtype) for rel, mtype in cls.reads(name, table, cfg).items()]
        reads.append(key(run, clock, "control"))
        if name == clock:   # while it waits for the others to start, it follows their stats and events
            reads += [f"hil/{run}/*/stats", f"hil/{run}/*/event"]
        # every node follows the recorders' stats: it closes once they hold its final stats (Runtime.wait_recorded)
        reads += [key(run, r, "stats") for r, t in cfg["nodes"].items() if t["kind"] == "recorder" and r != name]
        out[name] = {"owns": [f"hil/{run}/{name}/**", f"hil/{run}/{name}/{EXCHANGE_CHUNK}/**"],
                     "reads": reads, "queries": [key(run, *q.split("/", 1)) for q in cls.queries(name, table, cfg)]}
    out["launcher"] = {"owns": [], "reads": [f"hil/{run}/*/stats", f"hil/{run}/*/event"], "queries": []}
    out["status"] = {"owns": [], "reads": [], "queries": []}
    return out


def acl(cfg: dict) -> dict:
    """The run's zenoh access_control section: default deny; the allows of access(cfg) per identity."""
    run = cfg["run"]["id"]
    rules, subjects, policies = [], [], []
    common = [  # every identity: watch and query the run's liveliness tokens
        _rule("liveliness-read", ["ingress", "egress"], ["declare_liveliness_subscriber", "liveliness_query", "reply"],
              [alive_key(run)]),
        _rule("liveliness-receive", ["egress"], ["liveliness_token"], [alive_key(run)]),
        # who subscribes and serves what (not the data): zenoh's publishers send only what someone reads (write
        # filtering), so a publisher must learn of a subscription like the recorder's hil/<run>/**
        _rule("declarations", ["egress"], ["declare_subscriber", "declare_queryable"],
              [f"hil/{run}/**", f"hil/{run}/*/{EXCHANGE_CHUNK}/**"]),
    ]
    rules += common
    for ident, a in access(cfg).items():
        mine = []
        if a["owns"]:
            mine.append(_rule(f"{ident}-publish", ["ingress"], ["put", "delete", "declare_queryable", "reply"],
                              a["owns"]))
            mine.append(_rule(f"{ident}-serve", ["egress"], ["query"], a["owns"]))
            mine.append(_rule(f"{ident}-alive", ["ingress"], ["liveliness_token"], [alive_key(run, ident)]))
        if a["reads"]:
            mine.append(_rule(f"{ident}-read", ["ingress"], ["declare_subscriber"], a["reads"]))
            mine.append(_rule(f"{ident}-receive", ["egress"], ["put", "delete"], a["reads"]))
        if a["queries"]:
            mine.append(_rule(f"{ident}-query", ["ingress"], ["query"], a["queries"]))
            mine.append(_rule(f"{ident}-answers", ["egress"], ["reply"], a["queries"]))
        rules += mine
        subjects.append({"id": ident, "usernames": [ident]})
        policies.append({"id": ident, "subjects": [ident], "rules": [r["id"] for r in common + mine]})
    return {"enabled": True, "default_permission": "deny", "rules": rules, "subjects": subjects,
            "policies": policies}


def check_reads(node, cfg: dict) -> None:
    """With authentication, a node reads only what its kind declares (NodeBase.reads): refuse to start a node whose
    inputs or subscriptions are not all declared (the router would silently deliver nothing on them)."""
    run = cfg["run"]["id"]
    if hasattr(node, "inputs"):
        wanted = [sub_key(run, i.key, i.mtype) for i in node.inputs()]
    elif hasattr(node, "subscriptions"):
        wanted = [sub_key(run, rel, mt) for rel, mt in node.subscriptions().items()]
    else:
        return
    allowed = [k for k in access(cfg)[node.name]["reads"]]
    missing = [w for w in wanted if not any(keys_include(a, w) for a in allowed)]
    if missing:
        raise SecurityError(f"node {node.name!r} ({type(node).__name__}) subscribes to {', '.join(missing)}, which its "
                            f"kind does not declare (the access control list would let nothing through); fix: "
                            f"return it from {type(node).__name__}.reads(name, params, cfg) (hil.runtime.node.NodeBase)")
