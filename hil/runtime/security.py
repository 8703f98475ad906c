"""Who may do what on a run's bus: one identity per node, its credentials, and the access control list generated
from the run's configuration (docs/security.md).

Authentication is zenoh's user/password scheme (usrpwd) checked by the router; authorisation is zenoh's
`access_control`, enforced by the router on every message between two sessions (nodes are clients then, so nothing
bypasses it). The ACL denies by default and allows, per identity:

- publishing (put), serving queries and declaring its liveliness token under its own name only:
  hil/<run>/<name>/**, hil/<run>/<name>/@x/** and hil/<run>/alive/<name> (so only the clock can say `stop`);
- subscribing to, and receiving, exactly the keys its node kind reads (NodeBase.reads: the exchange keys with
  their verbatim @x chunk included), the clock's control key and the run's liveliness tokens;
- the queries its kind makes (NodeBase.queries), and the replies to them.

The launcher (summary), `hil status` (health checks) and the router get identities too: the first two read stats,
events and liveliness; the router's own login is in no policy, so a session that logs in with it can do nothing.
"""
from __future__ import annotations

import json
import os
import secrets
import stat
from pathlib import Path

ENV_USER = "HIL_ZENOH_USER"
ENV_PASSWORD = "HIL_ZENOH_PASSWORD"
ENV_CREDENTIALS = "HIL_ZENOH_CREDENTIALS"   # a file holding one `user:password` line: this process's identity
ROUTER = "router"
TOOLS = ("launcher", "status")              # identities of hil's own tools on a run's bus
PLACEHOLDERS = ("change-me", "changeme", "password", "secret", "zenoh", "hil")
LOOPBACK = ("127.", "localhost", "[::1]", "::1")


class SecurityError(ValueError):
    pass


def auth_on(bus_cfg: dict) -> bool:
    """Authentication (and access control) is on: [bus] auth, or a users or ACL file given."""
    return bool(bus_cfg.get("auth") or bus_cfg.get("users_file") or bus_cfg.get("acl_file"))


def identities(cfg: dict) -> list[str]:
    """Every identity of a run: its nodes, hil's tools and the router."""
    return [*cfg["nodes"], *TOOLS, ROUTER]


# --- credentials
def read_users(path: str | Path) -> dict[str, str]:
    """`user:password` lines (zenoh's usrpwd dictionary format; # comments)."""
    out = {}
    for line in Path(path).read_text().splitlines():
        if line.strip() and not line.lstrip().startswith("#") and ":" in line:
            u, p = line.split(":", 1)
            out[u.strip()] = p.strip()
    return out


def new_passwords(names) -> dict[str, str]:
    """A fresh random password (192 bits) per identity."""
    return {n: secrets.token_urlsafe(24) for n in names}


def _write_private(path: Path, text: str) -> None:
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)


def write_secrets(folder: str | Path, passwords: dict[str, str], acl: dict | None = None) -> Path:
    """Write the router's dictionary (users.txt), one credentials file per identity (<name>.cred, its own line
    only) and the ACL (acl.json5) into `folder` (mode 0700, files 0600)."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    os.chmod(folder, 0o700)
    _write_private(folder / "users.txt", "".join(f"{u}:{p}\n" for u, p in passwords.items()))
    for u, p in passwords.items():
        _write_private(folder / f"{u}.cred", f"{u}:{p}\n")
    if acl is not None:
        _write_private(folder / "acl.json5", json.dumps(acl, indent=1) + "\n")
    return folder


def credentials(bus_cfg: dict | None = None) -> tuple[str | None, str | None]:
    """This session's identity: the file given in the session's own bus config (the launcher's), else
    HIL_ZENOH_USER / HIL_ZENOH_PASSWORD, else the one line of the file named by HIL_ZENOH_CREDENTIALS; (None, None)
    without any. A node never reads another identity's password (the router's users file is the router's)."""
    path = (bus_cfg or {}).get("_credentials_file")
    if not path:
        user = os.environ.get(ENV_USER)
        if user:
            return user, os.environ.get(ENV_PASSWORD, "")
        path = os.environ.get(ENV_CREDENTIALS)
    if not path:
        return None, None
    try:
        users = read_users(path)
    except OSError as e:
        raise SecurityError(f"{ENV_CREDENTIALS}={path}: cannot be read ({e}); fix: the file `hil secrets` wrote for "
                            "this node") from None
    if len(users) != 1:
        raise SecurityError(f"{ENV_CREDENTIALS}={path}: holds {len(users)} identities, a credentials file holds one "
                            "`user:password` line; fix: the node's own <name>.cred from `hil secrets`, never the "
                            "router's users.txt")
    return next(iter(users.items()))


# --- warnings (printed at start-up, never fatal)
def file_warning(path: str | Path, what: str) -> str | None:
    """A warning if a file of secrets is readable by group or others, or holds a placeholder password."""
    try:
        mode = os.stat(path).st_mode
    except OSError:
        return None
    if mode & (stat.S_IRWXG | stat.S_IRWXO):
        return (f"{what} {path} is readable by other users (mode {stat.S_IMODE(mode):o}); fix: chmod 600 {path}")
    try:
        weak = [u for u, p in read_users(path).items() if p.lower() in PLACEHOLDERS or len(p) < 12]
    except (OSError, UnicodeDecodeError):
        return None
    if weak:
        return (f"{what} {path}: placeholder or short password for {', '.join(weak)}; fix: `hil secrets CONFIG DIR` "
                "writes random ones")
    return None


def is_loopback(endpoint: str) -> bool:
    """tcp/127.0.0.1:7447, tcp/localhost:7447, tcp/[::1]:7447 (a unix socket is local too)."""
    proto, _, addr = endpoint.partition("/")
    if proto.startswith("unix"):
        return True
    return addr.startswith(LOOPBACK)


def warnings(bus_cfg: dict, endpoints: list[str]) -> list[str]:
    """Start-up warnings for a run's bus: no authentication on an endpoint others can reach, secrets files that
    others can read or that hold placeholder passwords."""
    out = []
    open_eps = [e for e in endpoints if not is_loopback(e)]
    if open_eps and not auth_on(bus_cfg):
        out.append(f"authentication is off and the bus is reachable at {', '.join(open_eps)}: anyone who can reach "
                   "it can read the run and command the turbines; fix: --set bus.auth=true (docs/security.md), or "
                   "listen on 127.0.0.1 only")
    for key in ("users_file",):
        if bus_cfg.get(key):
            w = file_warning(bus_cfg[key], f"[bus] {key}")
            if w:
                out.append(w)
    if os.environ.get(ENV_CREDENTIALS):
        w = file_warning(os.environ[ENV_CREDENTIALS], ENV_CREDENTIALS)
        if w:
            out.append(w)
    return out


# --- the access control list
def _rule(rid: str, flows: list[str], messages: list[str], keys: list[str]) -> dict:
    return {"id": rid, "permission": "allow", "flows": flows, "messages": messages, "key_exprs": sorted(set(keys))}


def access(cfg: dict) -> dict[str, dict]:
    """Per identity, what it may do on the bus: {"owns": [node name], "reads": [wire key], "queries": [key]}."""
    from hil.runtime import registry
    from hil.runtime.bus import EXCHANGE_CHUNK, key, sub_key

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
    from hil.runtime.bus import EXCHANGE_CHUNK, alive_key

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
    import zenoh

    from hil.runtime.bus import sub_key

    run = cfg["run"]["id"]
    if hasattr(node, "inputs"):
        wanted = [sub_key(run, i.key, i.mtype) for i in node.inputs()]
    elif hasattr(node, "subscriptions"):
        wanted = [sub_key(run, rel, mt) for rel, mt in node.subscriptions().items()]
    else:
        return
    allowed = [zenoh.KeyExpr(k) for k in access(cfg)[node.name]["reads"]]
    missing = [w for w in wanted if not any(a.includes(zenoh.KeyExpr(w)) for a in allowed)]
    if missing:
        raise SecurityError(f"node {node.name!r} ({type(node).__name__}) subscribes to {', '.join(missing)}, which its "
                            f"kind does not declare (the access control list would let nothing through); fix: "
                            f"return it from {type(node).__name__}.reads(name, params, cfg) (hil.runtime.node.NodeBase)")
