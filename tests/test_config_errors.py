"""Every config kind refuses bad input with one ConfigError that names the dotted path
(jaxdem.config), never a traceback or a silently ignored table.

Table-driven: each row copies a shipped config (configs/), changes one thing and loads it
with the command's own loader. The type rows are generated from the config dataclasses'
fields, so a field added later is covered without editing this file: every int field gets
NaN, inf, text, boolean, fraction and list rows, every float field text, NaN, boolean and
list rows, every text field a number row, every list field a scalar row. Loading only: no
simulation runs.
"""
from __future__ import annotations

import dataclasses
import os
import re
import shutil
import tomllib
import types
import typing
from typing import Tuple

import pytest

from jaxdem import config as C
from jaxdem.validation import ConfigError

ROOT = os.path.join(os.path.dirname(__file__), "..", "configs")
NAN, INF = float("nan"), float("inf")


# the rows edit parsed documents and write them back with the project's writer
dumps = C.dumps_toml


def _load_material(p):
    from jaxdem.procedures.genesis import load_material_config
    return load_material_config(p)


def _load_triaxial(p):
    from jaxdem.procedures.triaxial import load_triaxial_config
    return load_triaxial_config(p)


def _load_study(p):
    from jaxdem.procedures.study import load_study_config
    return load_study_config(p)


def _load_grid(p):
    from jaxdem.grid import load_grid_config
    return load_grid_config(p)


def _load_grid_test(p):
    from jaxdem.procedures.grid_tests import load_test_setup
    return load_test_setup(p, "srt")


def _load_compress(p):
    from jaxdem.config import load_file
    from jaxdem.procedures.compress import CompressConfig
    return load_file(p, CompressConfig.from_dict)


# kind: (shipped base file, loader)
KINDS = {
    "material": ("materials/ag_ss20.toml", _load_material),
    "triaxial": ("triaxial/ag_dry.toml", _load_triaxial),
    "study": ("studies/ag.toml", _load_study),
    "grid": ("grids/ss20_beam.toml", _load_grid),
    "grid-test": ("grids/ss20_pb.toml", _load_grid_test),
    "compress": ("compress.toml", _load_compress),
}

F3 = Tuple[float, float, float]


def _tables():
    """kind -> [(dotted table, dataclass, {field: type})]: the fields a TOML file sets."""
    from jaxdem.grid.config import GridSetConfig
    from jaxdem.procedures.compress import CompressConfig
    from jaxdem.procedures.genesis import GrainConfig, MaterialConfig, PackingConfig, VesselConfig
    from jaxdem.procedures.grading import Grading
    from jaxdem.procedures.grid_tests import GridTestConfig
    from jaxdem.procedures.study import StudyConfig
    from jaxdem.procedures.triaxial import TestConfig, TriaxialConfig

    def fields(cls, drop=(), over=None):
        hints = typing.get_type_hints(cls)
        out = {}
        for f in dataclasses.fields(cls):
            tp = (over or {}).get(f.name, hints[f.name])
            if f.name in drop or (isinstance(tp, type) and dataclasses.is_dataclass(tp)):
                continue
            out[f.name] = tp
        return out

    return {
        "material": [("material", fields(MaterialConfig, ("grid", "grid_variant", "source", "base_dir"))),
                     ("material.grains", fields(GrainConfig)),
                     ("material.grading", fields(Grading, over={"bins": Tuple[F3, ...]})),
                     ("material.vessel", fields(VesselConfig)),
                     ("material.packing", fields(PackingConfig))],
        "triaxial": [("triaxial", fields(TriaxialConfig, ("source", "base_dir"))),
                     ("triaxial.test", fields(TestConfig))],
        "study": [("study", fields(StudyConfig, ("base_dir",), {"cases": Tuple[str, ...],
                                                              "gain": Tuple[Tuple[str, str], ...]}))],
        "grid": [("grid", fields(GridSetConfig, over={"c": F3})),
                 ("variants.asm", fields(GridSetConfig, over={"c": F3}))],
        "grid-test": [("tests", fields(GridTestConfig)), ("tests.asm", fields(GridTestConfig))],
        "compress": [("compress", fields(CompressConfig))],
    }


def _bad_values(tp):
    """(label, value, word the message must hold) for a field of annotation tp."""
    args = [a for a in typing.get_args(tp) if a is not type(None)]
    if typing.get_origin(tp) in (typing.Union, types.UnionType):
        tp = args[0]
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if tp is int:
        return [("nan", NAN, "integer"), ("inf", INF, "integer"), ("text", "10", "integer"),
                ("bool", True, "integer"), ("fraction", 2.5, "integer"), ("list", [1, 2], "integer")]
    if tp is float:
        return [("text", "abc", "number"), ("nan", NAN, "finite"), ("-inf", -INF, "finite"),
                ("bool", False, "number"), ("list", [1.0], "number")]
    if tp is str:
        return [("number", 5, "text"), ("list", ["a"], "text")]
    if origin is tuple:
        rows = [("scalar", 0.5, "list"), ("table", {"a": 1.0}, "list")]
        inner = args[0]
        if inner is float:
            rows += [("nan-entry", [NAN, 1.0, 1.0], "finite"), ("inf-entry", [1.0, INF, 1.0], "finite"),
                     ("text-entry", [1.0, "x", 1.0], "number")]
        elif inner is str:
            rows += [("number-entry", [1], "text")]
        elif typing.get_origin(inner) is tuple:
            rows += [("short-entry", [["a"]] if typing.get_args(inner)[0] is str else [[0.01, 0.02]],
                      "entries")]
        return rows
    return []


def _type_rows():
    rows = []
    for kind, tables in _tables().items():
        for table, fields in tables:
            for name, tp in fields.items():
                for label, value, word in _bad_values(tp):
                    rows.append(pytest.param(kind, [(f"{table}.{name}", value)],
                                             [f"{table}.{name}", word],
                                             id=f"{kind}:{table}.{name}={label}"))
    return rows


# (kind, [(dotted key, new value, DELETE or Rename(new name))], [words the message must hold], id)
DELETE = object()


@dataclasses.dataclass
class Rename:
    to: str


STRUCTURE = [
    # a misspelled main table header
    ("material", [("material", Rename("materal"))], ["no [material] table", "[materal]"], "no [material]"),
    ("triaxial", [("triaxial", Rename("triaxal"))], ["no [triaxial] table", "[triaxal]"], "no [triaxial]"),
    ("study", [("study", Rename("studdy"))], ["no [study] table", "[studdy]"], "no [study]"),
    ("grid", [("grid", Rename("gird"))], ["no [grid] table", "[gird]"], "no [grid]"),
    ("grid-test", [("grid", Rename("gird"))], ["no [grid] table", "[gird]"], "no [grid]"),
    ("compress", [("compress", Rename("compres"))], ["no [compress] table", "[compres]"], "no [compress]"),
    # unknown and misplaced tables, unknown keys (dotted path, suggestion, valid names)
    ("material", [("bogus", {"x": 1})], ["bogus", "valid"], "unknown top-level table"),
    ("material", [("packing", {"pressure": 1.0})], ["packing", "[material]"], "top-level [packing]"),
    ("material", [("material.packin", {"seed": 1})], ["[material.packin]", "did you mean 'packing'"],
     "misspelled nested table"),
    ("material", [("material.packing.presure", 2.0)],
     ["material.packing.presure", "did you mean 'pressure'", "tol_pressure"], "misspelled key"),
    ("material", [("material.colour", "red")], ["material.colour", "unknown field"], "unknown key"),
    ("material", [("material.grid.varaint", "c5")], ["material.grid.varaint", "did you mean 'variant'"],
     "unknown grid key"),
    ("material", [("material.grid.variant", "c6")], ["variant 'c6'", "available"], "unknown grid variant"),
    ("material", [("material.grid.config", "../grids/nope.toml")], ["material.grid.config", "not found"],
     "missing grid file"),
    ("material", [("material.grid", "../grids/ss20_pb.toml")], ["material.grid", "table"], "grid not a table"),
    ("material", [("material.packing", 5)], ["material.packing", "table"], "scalar for a table"),
    ("material", [("material.skin", {"a": 1})], ["material.skin", "number"], "table for a scalar"),
    ("material", [("material.name", DELETE)], ["material.name", "required"], "missing name"),
    ("triaxial", [("triaxial.tset", {"confinement": 1e5})], ["[triaxial.tset]", "did you mean 'test'"],
     "misspelled nested table"),
    ("triaxial", [("triaxial.test.strainrate", 1.0)], ["triaxial.test.strainrate", "strain_rate"],
     "misspelled key"),
    ("triaxial", [("triaxial.colour", 1)], ["triaxial.colour", "unknown field"], "unknown key"),
    ("triaxial", [("test", {"confinement": 1e5})], ["'test'", "[triaxial]"], "top-level [test]"),
    ("triaxial", [("triaxial.test.stages", [-1.0, NAN])], ["triaxial.test.stages", "finite"], "NaN stage"),
    ("triaxial", [("triaxial.test.stages", [INF, 1.0])], ["triaxial.test.stages", "finite"], "inf stage"),
    ("triaxial", [("triaxial.test.stages", -1.0)], ["triaxial.test.stages", "list"], "scalar stages"),
    ("triaxial", [("triaxial.test.stages", [-1.0, 0.0])], ["triaxial.test.stages", "non-zero"], "zero stage"),
    ("triaxial", [("triaxial.material", "../materials/nope.toml")], ["triaxial.material", "does not exist"],
     "missing material"),
    ("triaxial", [("triaxial.material", DELETE)], ["triaxial.material", "required"], "no material"),
    ("study", [("study.gains", [["a", "b"]])], ["study.gains", "did you mean 'gain'"], "misspelled key"),
    ("study", [("study.extra", {"a": 1})], ["[study.extra]", "unknown table"], "unknown table"),
    ("study", [("cases", ["x.toml"])], ["'cases'", "[study]"], "top-level cases"),
    ("study", [("study.cases", ["../triaxial/nope.toml"])], ["study.cases", "does not exist"], "missing case"),
    ("study", [("study.cases", [])], ["study.cases", "one or more"], "no cases"),
    ("study", [("study.gain", [["AG_SS20_dry", "AG_dyr"]])], ["study.gain[0]", "AG_dyr", "did you mean 'AG_dry'"],
     "unknown gain case"),
    ("grid", [("grid.bogus", 1)], ["grid.bogus", "unknown field"], "unknown key"),
    ("grid", [("grid.Dn", 0.004)], ["grid.Dn", "did you mean 'D_n'"], "misspelled key"),
    ("grid", [("variants.asm.nx", 7)], ["variants.asm.nx", "did you mean 'n_x'"], "misspelled variant key"),
    ("grid", [("variant", {"asm": {"n_x": 7}})], ["[variant]", "did you mean 'variants'"], "misspelled top table"),
    ("grid", [("variants.asm", 7)], ["variants.asm", "table"], "variant not a table"),
    ("grid", [("grid.kind", 5)], ["grid.kind", "one of"], "bad choice"),
    ("grid", [("variants.mat.n_x", 0)], ["variants.mat.n_x", "[1, inf)"], "range in a variant"),
    ("grid-test", [("tests.srtt", {"velocity": 0.1})], ["[tests.srtt]", "did you mean 'srt'"],
     "misspelled test table"),
    ("grid-test", [("tests.asm.asm_forse", 5.9)], ["tests.asm.asm_forse", "did you mean 'asm_force'"],
     "misspelled key"),
    ("grid-test", [("tests.asm", 5.9)], ["tests.asm", "table"], "test not a table"),
    ("grid-test", [("tests.mat.beam_length", "center")], ["tests.mat.beam_length", "one of"], "bad choice"),
    ("compress", [("compress.n_grain", 500)], ["compress.n_grain", "did you mean 'n_grains'"], "misspelled key"),
    ("compress", [("compress.extra", {"a": 1})], ["[compress.extra]", "unknown table"], "unknown table"),
    ("compress", [("n_grains", 500)], ["'n_grains'", "[compress]"], "top-level key"),
    ("compress", [("compress.d_hi", 0.01)], ["compress.d_hi", "[0.014, inf)"], "cross-field range"),
]

# several problems in different tables of one file: all reported in one ConfigError
SEVERAL = {
    "material": [("material.packing.seed", NAN), ("material.grains.density", "heavy"),
                 ("material.vessel.size", 0.12), ("material.packing.pressure", -1.0),
                 ("material.safety", 2.0), ("material.packin", {})],
    "triaxial": [("triaxial.tset", {}), ("triaxial.test.n_lim", 2.5), ("triaxial.test.stages", [NAN, 1.0]),
                 ("triaxial.test.confinement", -1.0), ("triaxial.test.record_every", 0)],
    "study": [("study.name", 1), ("study.gain", [["a"]]), ("study.colour", "red")],
    "grid": [("grid.n_x", "three"), ("variants.asm.n_y", NAN), ("variants.mat.damp", 0.9),
             ("grid.bogus", 1)],
    "grid-test": [("tests.srtt", {}), ("tests.asm.samples", 4.5), ("tests.mat.velocity", -1.0),
                  ("tests.precision", "float16")],
    "compress": [("compress.n_grains", True), ("compress.seed", "x"), ("compress.poisson", 0.7),
                 ("compress.max_steps", 0), ("compress.nope", 1)],
}


@pytest.fixture(scope="module")
def tree(tmp_path_factory):
    """A copy of configs/ (relative paths between the files keep working)."""
    root = tmp_path_factory.mktemp("cfg") / "configs"
    shutil.copytree(ROOT, root)
    return root


def _set(doc, dotted, value):
    *parents, last = dotted.split(".")
    t = doc
    for k in parents:
        t = t.setdefault(k, {})
    if value is DELETE:
        t.pop(last, None)
    elif isinstance(value, Rename):
        t[value.to] = t.pop(last)
    else:
        t[last] = value


def _write(tree, kind, changes, tag):
    base, _ = KINDS[kind]
    with open(os.path.join(tree, base), "rb") as fh:
        doc = tomllib.load(fh)
    for dotted, value in changes:
        _set(doc, dotted, value)
    path = os.path.join(tree, os.path.dirname(base), f"row_{re.sub(r'[^A-Za-z0-9]+', '_', tag)}.toml")
    with open(path, "w") as fh:
        fh.write(dumps(doc))
    return path


def _refused(kind, path, words):
    with pytest.raises(ConfigError) as exc:
        KINDS[kind][1](path)
    msg = str(exc.value)
    for w in words:
        assert w in msg, f"{w!r} not in:\n{msg}"
    return exc.value


@pytest.mark.parametrize("kind", list(KINDS))
def test_the_shipped_config_loads_and_the_writer_keeps_its_values(kind, tree):
    """The base of every row loads, and written back by `dumps` gives the same config."""
    base, load = KINDS[kind]
    ref = load(os.path.join(tree, base))
    same = load(_write(tree, kind, [], f"{kind}_roundtrip"))
    if kind in ("material", "triaxial"):        # the source text differs, by design
        ref, same = dataclasses.replace(ref, source=""), dataclasses.replace(same, source="")
    assert same == ref


@pytest.mark.parametrize("kind, changes, words", _type_rows())
def test_a_wrong_type_names_the_field(kind, changes, words, tree, request):
    _refused(kind, _write(tree, kind, changes, request.node.callspec.id), words)


@pytest.mark.parametrize("kind, changes, words",
                         [pytest.param(k, c, w, id=f"{k}:{i}") for k, c, w, i in STRUCTURE])
def test_a_structural_mistake_names_the_path(kind, changes, words, tree, request):
    _refused(kind, _write(tree, kind, changes, request.node.callspec.id), words)


@pytest.mark.parametrize("kind", list(KINDS))
def test_every_problem_of_a_file_is_reported_at_once(kind, tree):
    changes = SEVERAL[kind]
    exc = _refused(kind, _write(tree, kind, changes, f"{kind}_several"), [d for d, _ in changes])
    assert len(exc.problems) >= len(changes)
    assert str(exc).count("\n") >= len(changes)            # one problem per line


@pytest.mark.parametrize("kind", list(KINDS))
def test_file_problems_are_config_errors_naming_the_file(kind, tree, tmp_path):
    base, load = KINDS[kind]
    missing = str(tmp_path / "nope.toml")
    _refused(kind, missing, [missing, "file not found"])
    _refused(kind, str(tmp_path), [str(tmp_path), "is a directory"])
    with open(os.path.join(tree, base)) as fh:
        lines = fh.read().splitlines()
    broken = tmp_path / "broken.toml"
    broken.write_text("\n".join(lines[:3] + ["this line = = is not toml"] + lines[3:]) + "\n")
    _refused(kind, str(broken), [str(broken), "TOML syntax error", "line 4"])
    latin = tmp_path / "latin1.toml"
    latin.write_bytes("\n".join(lines).encode() + "\n# caf\xe9\n".encode("latin-1"))
    _refused(kind, str(latin), [str(latin), "UTF-8"])


def test_a_bad_file_named_by_another_is_reported_with_its_path(tree, tmp_path):
    """A study reports the problems of its cases' and their materials' files, each under
    that file's path, with its own."""
    import shutil as sh
    root = tmp_path / "configs"
    sh.copytree(tree, root)
    tri = root / "triaxial" / "ag_ss20_dry.toml"
    tri.write_text(tri.read_text().replace("cycle_strain = 0.01", "cycle_strain = 'big'"))
    mat = root / "materials" / "ag.toml"
    mat.write_text(mat.read_text().replace("seed = 10000", "seed = 1.5"))
    study = root / "studies" / "ag.toml"
    study.write_text(study.read_text() + "colour = 'red'\n")
    exc = _refused("study", str(study), [str(study), "study.colour", f"{tri}: triaxial.test.cycle_strain",
                                         f"{mat}: material.packing.seed"])
    assert len(exc.problems) == 3


def test_python_callers_get_the_same_checks():
    """from_dict / *_from_dict on mappings (as code and saved materials call them)."""
    from jaxdem.grid.config import GridSetConfig
    from jaxdem.procedures import genesis as G
    from jaxdem.procedures.compress import CompressConfig
    from jaxdem.procedures.grading import Grading
    from jaxdem.procedures.triaxial import triaxial_from_dict
    with pytest.raises(ConfigError, match=r"compress\.n_grains must be an integer; got nan"):
        CompressConfig.from_dict({"compress": {"n_grains": NAN}})
    with pytest.raises(ConfigError, match=r"^seed must be an integer"):
        CompressConfig.from_dict({"seed": "x"})            # a bare [compress] table
    with pytest.raises(ConfigError, match="did you mean 'n_grains'"):
        CompressConfig.from_dict({"n_grain": 5})
    with pytest.raises(ConfigError, match=r"triaxial\.test\.stages\[0\] must be finite"):
        triaxial_from_dict({"triaxial": {"name": "a", "material": "m.h5", "test": {"stages": [NAN]}}})
    with pytest.raises(ConfigError, match=r"^skin must be a number"):
        G.material_from_dict(dict(name="a", grading=dict(d_lo=0.01, d_hi=0.02), skin="x"))
    with pytest.raises(ConfigError, match="n_g must be an integer"):
        GridSetConfig.from_dict(dict(n_g=NAN, D_n=0.004, l_r=0.039, density=950.0,
                                     pb_rad_node=0.0029, pb_rad_mid=0.001))
    with pytest.raises(ConfigError, match=r"grading\.bins\[0\]"):
        Grading.from_dict({"kind": "binned", "bins": [[0.01, 0.02]]})
    with pytest.raises(ConfigError, match=r"unknown grading fields \['D_mult'\]"):
        Grading.from_dict({"d_lo": 0.01, "d_hi": 0.02, "D_mult": 1.0})


def test_check_int_and_check_choice_never_raise_anything_else():
    from jaxdem import validation as V
    for bad in (NAN, INF, -INF, "3", [3], None, 2.5, True, {"a": 1}):
        with pytest.raises(ConfigError, match="must be an integer"):
            V.check_int("n", bad)
    assert V.check_int("n", 3.0) == 3 and type(V.check_int("n", 3.0)) is int
    with pytest.raises(ConfigError, match=r"must lie in \[1"):
        V.check_int("n", 0, lo=1)
    with pytest.raises(ConfigError):
        V.check_int("n", 10**400, hi=5)
    for bad in (True, [1], {"a": 1}, "1", NAN):
        with pytest.raises(ConfigError, match="must be one of"):
            V.check_choice("kind", bad, (0, 1, 2))
    assert V.check_choice("kind", 1.0, (0, 1, 2)) == 1.0
