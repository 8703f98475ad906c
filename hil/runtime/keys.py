"""Key expressions of a run: hil/<run>/<node>/<signal>; the exchange messages' hil/<run>/<node>/@x/<signal>; the
liveliness tokens hil/<run>/alive/<node>. Pure functions (no session): the bus, the access control list and the
impairments share them."""
from __future__ import annotations

import zenoh

from hil.runtime import wire


def key(run: str, node: str, signal: str) -> str:
    """Key expression of one signal: hil/<run>/<node>/<signal>."""
    return f"hil/{run}/{node}/{signal}"


EXCHANGE_CHUNK = "@x"   # verbatim chunk of the exchange messages' keys: no wildcard (*, **) matches it


def is_exchange(mtype: str) -> bool:
    """True for a message type sent every exchange between two loop nodes (wire.MessageType.exchange)."""
    mt = wire.MESSAGE_TYPES.get(mtype)
    return bool(mt is not None and mt.exchange)


def wire_key(run: str, node: str, signal: str, mtype: str) -> str:
    """The key a signal travels on: hil/<run>/<node>/<signal>, or hil/<run>/<node>/@x/<signal> for an exchange type
    (its consumer subscribes to exactly that key; the recorder gets it from the publisher's tap)."""
    return f"hil/{run}/{node}/{EXCHANGE_CHUNK}/{signal}" if is_exchange(mtype) else key(run, node, signal)


def sub_key(run: str, rel: str, mtype: str | None) -> str:
    """Subscription key of '<node>/<signal>' (wildcards allowed) for messages of type mtype."""
    if mtype is not None and is_exchange(mtype):
        node, signal = rel.split("/", 1)
        return f"hil/{run}/{node}/{EXCHANGE_CHUNK}/{signal}"
    return f"hil/{run}/{rel}"


def logical_key(k: str) -> str:
    """hil/<run>/<node>/@x/<signal> -> hil/<run>/<node>/<signal> (the name the recording and the stats use)."""
    return k.replace(f"/{EXCHANGE_CHUNK}/", "/", 1)


def keys_intersect(a: str, b: str) -> bool:
    """True when some key matches both key expressions (zenoh's rules for * and **; @x chunks only verbatim)."""
    return zenoh.KeyExpr(a).intersects(zenoh.KeyExpr(b))


def alive_key(run: str, node: str = "*") -> str:
    """Liveliness token key of a node (or the wildcard for all nodes of a run)."""
    return f"hil/{run}/alive/{node}"


def keys_include(a: str, b: str) -> bool:
    """True when every key matching b matches a (zenoh's rules)."""
    return zenoh.KeyExpr(a).includes(zenoh.KeyExpr(b))
