"""Registry of the TSA engine's device classes (hil/grid/devices.py): per kind, the case-data model name (and its
aliases) -> class, and the default model of a dict without "model". `_build_params` of tsa.TransientSimulator sets up
each machine's devices in the order of KINDS."""
from __future__ import annotations

from . import exciters, governors, machines, pss
from .devices import model_class

KINDS = ("machine", "exciter", "pss", "governor")
REGISTRY = {"machine": machines.MODELS, "exciter": exciters.MODELS, "pss": pss.MODELS, "governor": governors.MODELS}
DEFAULTS = {"machine": machines.DEFAULT, "exciter": exciters.DEFAULT, "pss": pss.DEFAULT,
            "governor": governors.DEFAULT}


def device_class(kind: str, d: dict, where: str):
    """The class of the `kind` device dict `d`; ValueError naming `where` and the allowed models."""
    return model_class(REGISTRY[kind], kind, DEFAULTS[kind], d, where)


def classes(kind: str | None = None) -> list:
    """The distinct device classes (of one kind, or all in KINDS order)."""
    out = []
    for k in (KINDS if kind is None else (kind,)):
        for c in REGISTRY[k].values():
            if c not in out:
                out.append(c)
    return out
