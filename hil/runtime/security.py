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
