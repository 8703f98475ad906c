"""Device classes of the TSA engine (hil/grid/devices.py, machines.py, exciters.py, pss.py, governors.py,
registry.py): every class's parameters are taken by the case loader and cover the built-in cases' dicts, the
registry holds the documented model names, defaults and machine orders, every class names real kernel columns and
slots, packs only what it declares, and is documented in docs/grid.md."""
import os

import numpy as np
import pytest

from hil.grid import case as C
from hil.grid import kernels as K
from hil.grid import registry as R
from hil.grid.devices import ExciterModel, GovernorModel, MachineModel, OperatingPoint, PssModel
from hil.grid.tsa import TransientSimulator

from .andes_governors import IEEEG1_ANDES

ROOT = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
TABLES = {"machine": "machine_types", "exciter": "exciter_types", "pss": "pss_types", "governor": "governor_types"}


def _case_dicts(kind):
    """(where, dict, complete) of every `kind` dict in the built-in cases: the named tables (a machine type is not
    complete: the generators add h_s) and the generators' resolved dicts (what the engine gets)."""
    out = []
    for name in C.BUILTIN:
        case = C.load_case(name)
        out += [(f"{name}.{TABLES[kind]}.{k}", d, kind != "machine")
                for k, d in case.raw.get(TABLES[kind], {}).items()]
        out += [(f"{name}: generator {g.name}.{kind}", getattr(g, kind), True) for g in case.generators
                if getattr(g, kind) is not None]
    return out


@pytest.mark.parametrize("kind", R.KINDS)
def test_a_case_file_takes_every_declared_parameter_and_refuses_others(kind, tmp_path):
    """hil.grid.case's key check of a device table follows the classes' declarations: a Kundur case file with one
    more parameter of each class of the kind in its first *_types entry loads, one with a misspelt key is refused
    (a hand-written key list that misses a parameter, or accepts anything, fails here)."""
    import json

    raw = json.loads(open(os.path.join(C.CASE_DIR, "kundur.json")).read())
    name = next(iter(raw[TABLES[kind]]))
    for cls in R.classes(kind):
        for p in cls.params:
            r = json.loads(json.dumps(raw))
            r[TABLES[kind]][name].setdefault(p.key, 0.5 if p.default is None or isinstance(p.default, str)
                                             else p.default)
            path = tmp_path / "k.json"
            path.write_text(json.dumps(r))
            C.load_case(str(path))
    r = json.loads(json.dumps(raw))
    r[TABLES[kind]][name]["t9_s"] = 1.0
    path.write_text(json.dumps(r))
    with pytest.raises(C.CaseError, match=rf"{TABLES[kind]}\.{name}\.t9_s = 1.0 is an unknown key"):
        C.load_case(str(path))


@pytest.mark.parametrize("kind", R.KINDS)
def test_every_case_dict_is_read_by_its_class(kind):
    """Every device dict in the built-in cases names a registered model and carries only keys of that model's
    class (a parameter of another model would be silently ignored), and has the model's required parameters."""
    dicts = _case_dicts(kind)
    assert dicts, f"no {kind} data in the built-in cases"
    for where, d, complete in dicts:
        cls = R.device_class(kind, d, where)
        assert set(d) <= cls.keys(), (where, sorted(set(d) - cls.keys()))
        if complete:
            cls.values(d, where, {"base_mva": 100.0})


# The case-data model names of each kind (docs/grid.md; the aliases are the PSS/E / ANDES names of the same model)
# and the number of machine states of each machine model, hand-counted from its equations (Sauer and Pai: the
# classical model delta, omega; the two-axis model adds E'q, E'd; the sub-transient model psi1d, psi2q).
NAMES = {"machine": {"classical": "Classical", "gencls": "Classical", "two_axis": "TwoAxis", "genrou4": "TwoAxis",
                     "genrou": "Genrou", "sixth_order": "Genrou"},
         "exciter": {"st1a": "St1a", "dc1a": "Dc1a"}, "pss": {"lead_lag": "LeadLagPss"},
         "governor": {"tgov1": "Tgov1", "ieeeg1": "Ieeeg1"}}
DEFAULT_MODELS = {"machine": "genrou", "exciter": "st1a", "pss": "lead_lag", "governor": "tgov1"}
MACHINE_ORDER = {"classical": 2, "two_axis": 4, "genrou": 6}


def test_registry_names_codes_and_kernel_constants(monkeypatch):
    """The registry maps the documented model names (and aliases) to their classes and the documented default
    models; the model types are distinct and non-zero per kind (0 is 'none' in the kernels); a machine's type is its
    number of states, as counted by hand; and kernels.py refuses to import with a model type that differs from
    devices.py's enums (so the two cannot drift apart unnoticed)."""
    for kind in R.KINDS:
        assert {n: c.__name__ for n, c in R.REGISTRY[kind].items()} == NAMES[kind], kind
        assert R.DEFAULTS[kind] == DEFAULT_MODELS[kind], kind
        codes = [int(c.code) for c in R.classes(kind)]
        assert len(set(codes)) == len(codes) and 0 not in codes, (kind, codes)
    for model, order in MACHINE_ORDER.items():
        cls = R.REGISTRY["machine"][model]
        assert int(cls.code) == order, model
        assert len(set(cls.states) - set(cls.constant_states)) == order, (model, cls.states)   # integrated ones
    monkeypatch.setattr(K, "GEN_GENROU", 5.0)
    with pytest.raises(ImportError, match=r"model types \(2.0, 4.0, 5.0\) differ from devices.MachineModel"):
        K._check_model_types()
    with pytest.raises(ValueError, match=r"machine G: exciter model 'st2a' not one of \['dc1a', 'st1a'\]"):
        R.device_class("exciter", {"model": "st2a"}, "machine G")


def test_columns_and_slots_are_kernel_names_and_kinds_do_not_share_columns():
    cols = {}
    for cls in R.classes():
        own = [p.col for p in cls.params if p.col is not None]
        assert len(own) == len(set(own)), (cls.__name__, own)
        assert len({p.key for p in cls.params}) == len(cls.params), cls.__name__
        for c in own + list(cls.derived) + [cls.type_col]:
            assert c in K.PAR_NAMES, (cls.__name__, c)
        for s in cls.states:
            assert s in K.STATE_NAMES, (cls.__name__, s)
        assert set(cls.constant_states) <= set(cls.states)
        cols.setdefault(cls.kind, set()).update(own + list(cls.derived) + [cls.type_col])
    kinds = list(cols)
    for i, a in enumerate(kinds):
        for b in kinds[i + 1:]:
            assert not cols[a] & cols[b], (a, b, sorted(cols[a] & cols[b]))


def _full_data():
    """Data that switches on every optional state of each model."""
    raw = C.load_case("kundur").raw
    gen = dict(raw["machine_types"]["kundur_900mva"], h_s=6.5)
    st1a = dict(raw["exciter_types"]["kundur_thyristor"], ta_s=0.02, tb_s=1.0, tc_s=0.5)
    dc1a = dict(raw["exciter_types"]["dc1a_typical"], tb_s=1.0, tc_s=0.5)
    return {"machine": {"classical": dict(gen, model="classical"), "two_axis": dict(gen, model="two_axis"),
                        "genrou": gen},
            "exciter": {"st1a": st1a, "dc1a": dc1a},
            "pss": {"lead_lag": dict(raw["pss_types"]["kundur_pss"])},
            "governor": {"tgov1": dict(raw["governor_types"]["tgov1_typical"]), "ieeeg1": dict(IEEEG1_ANDES)}}


@pytest.mark.parametrize("kind", R.KINDS)
def test_setup_writes_only_declared_columns_and_integrates_declared_states(kind):
    """Each class's setup, run on its own after a genrou machine (and an ST1A for the PSS) at a Kundur operating
    point, writes only its type column, parameter columns and declared derived columns, and integrates exactly its
    declared states (all of them with data that switches every option on)."""
    data = _full_data()
    for model, d in data[kind].items():
        cls = R.device_class(kind, d, model)
        row, x, act = np.zeros(K.NPAR), np.zeros(K.NS), []
        op = OperatingPoint(f"test {model}", 100.0, 1.03 * np.exp(1j * np.deg2rad(20.0)), complex(7.0, 1.85))
        before = [R.device_class(k, data[k][m], k) for k, m in (("machine", "genrou"), ("exciter", "st1a"))
                  if R.KINDS.index(k) < R.KINDS.index(kind)]
        for b in before:
            b.setup(data[b.kind][b.model], row, x, 0, act, op, K)
        row0, act0 = row.copy(), list(act)
        cls.setup(d, row, x, 0, act, op, K)
        written = {K.PAR_NAMES[j] for j in np.flatnonzero(row != row0)}
        allowed = {cls.type_col} | {p.col for p in cls.params if p.col} | set(cls.derived)
        assert written <= allowed, (model, sorted(written - allowed))
        assert cls.type_col in written
        new = [K.STATE_NAMES[s] for s in act if s not in act0]
        assert len(new) == len(set(new))
        assert set(new) == set(cls.states) - set(cls.constant_states), (model, new, cls.states)


@pytest.mark.parametrize("model", ["classical", "two_axis"])
def test_lower_order_machines_ignore_higher_order_data(model):
    """Packing follows the model, not the data: a two-axis machine with GENROU data gets X'' = X' and no
    saturation, a classical one every reactance X'd."""
    case = C.load_case("kundur", wind=False)
    for g in case.generators:
        g.machine = dict(g.machine, model=model)
    P = TransientSimulator.from_case(case).P
    assert np.all(P[:, K.P_MODEL] == float(R.REGISTRY["machine"][model].code))
    assert np.all(P[:, K.P_XD2] == P[:, K.P_XD1]) and np.all(P[:, K.P_SATA] == 0)
    if model == "classical":
        assert np.all(P[:, K.P_XD] == 0.3) and np.all(P[:, K.P_EXC] == K.EXC_NONE)


def test_docs_table_lists_every_class_parameter_and_state():
    """docs/grid.md's device table has a row per class with its model names, class name, parameter keys and
    states."""
    text = open(os.path.join(ROOT, "docs", "grid.md")).read()
    rows = [ln for ln in text.splitlines() if ln.startswith("|")]
    for cls in R.classes():
        mine = [ln for ln in rows if f"`{cls.__name__}`" in ln]
        assert len(mine) == 1, (cls.__name__, len(mine))
        row = mine[0]
        for name in cls.names():
            assert f"`{name}`" in row, (cls.__name__, name)
        for p in cls.params:
            assert f"`{p.key}`" in row, (cls.__name__, p.key)
        for s in cls.states:
            assert s in row, (cls.__name__, s)
