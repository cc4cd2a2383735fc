"""Quasi-static checks (jaxdem.procedures.quasistatic): a lab test run too fast to be
quasi-static is warned about (stdout and summary `warnings`), and one that cannot give a
meaningful result is refused with a ConfigError naming the field, before anything compiles.

The refusals are host checks: the tests below make the first expensive step (genesis,
grid generation, the simulation) fail loudly, so a refusal that came after it would show.
"""
import dataclasses
import glob
import json
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem import validation as V
from jaxdem.bodies import box_walls, make_spheres
from jaxdem.dynamics.controllers import init_controls
from jaxdem.procedures import grid_tests as GT
from jaxdem.procedures import quasistatic as QS
from jaxdem.procedures import triaxial as T
from jaxdem.contacts import hill_params
from jaxdem.scene import PairInteraction, Scene, TimestepPolicy, make_system

ROOT = os.path.join(os.path.dirname(__file__), "..", "configs")
AG_DRY = os.path.join(ROOT, "triaxial", "ag_dry.toml")
SS20_BEAM = os.path.join(ROOT, "grids", "ss20_beam.toml")
SS20_PB = os.path.join(ROOT, "grids", "ss20_pb.toml")
# AG grains at 1 MPa in a 240 mm specimen (the pre-genesis estimate of configs/triaxial/ag_dry.toml)
AG = dict(d_mean=0.017, density=2650.0, young=29e9, poisson=0.15, height=0.24)


class Compiled(AssertionError):
    """Raised by the stand-ins for the first expensive step."""


# -- triaxial ---------------------------------------------------------------------------------

@pytest.mark.parametrize("change, field, why", [
    (dict(stages=(-100.0,)), "test.stages", "inside out"),              # the reviewer's -100 % target
    (dict(stages=(-1.0,) * 21), "test.stages", r"\|target\| <= 0.2"),   # -21 % cumulative
    (dict(stages=(25.0, -1.0), cycle_strain=0.01), "test.stages", "0.2"),  # +25 % extension
    (dict(stages=(-1.0, -1.0), cycle_strain=0.15), "test.stages", "0.2"),  # each within 0.2, sum not
])
def test_strain_targets_beyond_the_physical_range_are_refused(change, field, why):
    with pytest.raises(V.ConfigError, match=field) as exc:
        T.TestConfig(**change)
    assert re.search(why, str(exc.value)) and "cycle_strain" in str(exc.value)


def test_long_cyclic_schedules_within_range_are_accepted():
    """The bound is on the cumulative target, not the path: 100 load-unload cycles pass."""
    t = T.TestConfig(stages=(-1.0, 1.0) * 100, cycle_strain=0.01)
    assert QS.check_strain_targets(t.stages, t.cycle_strain).min() == pytest.approx(-0.01)


@pytest.mark.parametrize("kw, field, why", [
    (dict(strain_rate=1e4), "test.strain_rate", "inertia number"),      # the reviewer's 1e4 /s: I = 8.75
    (dict(strain_rate=200.0), "test.strain_rate", "collisional"),       # I = 0.175 > 0.1
    (dict(strain_rate=50.0), "test.strain_rate", "transit"),            # I = 0.044, stage 0.3 transits
    (dict(strain_rate=0.5, cycle_strain=1e-4), "test.strain_rate", "transit"),  # a 0.01 % stage at 0.5 /s
])
def test_a_triaxial_too_fast_to_mean_anything_is_refused_before_genesis(kw, field, why, monkeypatch,
                                                                        tmp_path):
    """run_triaxial refuses before the material is made (genesis compiles), naming the field,
    the value and the limit."""
    def no_genesis(*a, **k):
        raise Compiled("prepare_material ran before the refusal")
    monkeypatch.setattr("jaxdem.procedures.triaxial.run.prepare_material", no_genesis)
    cfg = T.load_triaxial_config(AG_DRY)
    cfg = dataclasses.replace(cfg, test=dataclasses.replace(cfg.test, **kw))
    with pytest.raises(V.ConfigError, match=field) as exc:
        T.run_triaxial(cfg, str(tmp_path), progress=False)
    msg = str(exc.value)
    assert why in msg and f"{cfg.test.strain_rate:g} /s" in msg and "limit" in msg


@pytest.mark.parametrize("rate, expect", [
    (0.5, []),                                            # the shipped AG rate: I = 4.4e-4, 31 transits
    (1.0, ["transit"]),                                   # I = 8.8e-4 but 15.6 transits (MR +6 %)
    (2.0, ["inertia number", "transit"]),                 # I = 1.75e-3 (MR +13 %), 7.8 transits
    (10.0, ["inertia number", "transit"]),                # I = 8.8e-3, 1.6 transits
])
def test_a_triaxial_not_quite_quasi_static_is_warned(rate, expect, capsys):
    w = QS.check_triaxial_member((-1.0, 1.0), 0.01, rate, 1e6, **AG)
    assert len(w) == len(expect)
    for text, key in zip(w, expect):
        assert key in text and text.startswith("test.strain_rate")
    members = [T.TestMember(1e6, 0.0, 0.5, 0.01), T.TestMember(1e6, 0.0, rate, 0.01)]
    w = QS.check_triaxial(T.TestConfig(strain_rate=0.5), members, AG, say="AG")
    assert len(w) == len(expect) and all(x.startswith("member 1: strain_rate") for x in w)
    out = capsys.readouterr().out
    assert out.count("[AG] warning: member 1") == len(expect)


def _specimen(n_members, d=0.017):
    """A 2 x 2 x 4 lattice of AG-sized grains in a box (no simulation is built)."""
    g = np.stack(np.meshgrid(*(np.arange(k) for k in (2, 2, 4)), indexing="ij"), -1).reshape(-1, 3)
    x = (g - g.mean(0)) * d
    b = make_spheres(x, 0.5 * d, density=2650.0, young=29e9, poisson=0.15)
    walls = box_walls(x.min(0) - 0.5 * d, x.max(0) + 0.5 * d, emod=5e8)
    sc = Scene((PairInteraction("gg", "hill"),), (-0.2,) * 3, (0.2,) * 3, skin=1e-3,
               timestep=TimestepPolicy("fixed"), controls=("servo", "platens", "calm"))
    s = make_system(sc, b, walls, (hill_params(),), dt=1e-6,
                    control=init_controls(walls, sc.controls))
    return sc, jax.tree_util.tree_map(lambda a: jnp.stack([a] * n_members), s)


def test_grain_properties_of_a_specimen():
    _, systems = _specimen(2)
    p = QS.grain_properties(systems)
    assert p["d_mean"] == pytest.approx(0.017) and p["density"] == pytest.approx(2650.0)
    assert p["height"] == pytest.approx(4 * 0.017) and p["young"] == pytest.approx(29e9)


@pytest.mark.parametrize("member, field", [
    (T.TestMember(1e6, 0.0, 1e4, 0.01), "member 1: strain_rate"),     # I = 8.75
    (T.TestMember(1e6, 0.0, 100.0, 0.01), "member 1: strain_rate"),   # I = 0.09, 0.55 transits of 68 mm
    (T.TestMember(1e6, 0.0, 0.5, 0.15), "member 1: cycle_strain"),    # (-1, -1) x 0.15 = -0.3
])
def test_the_driver_refuses_a_member_before_it_builds_the_simulation(member, field, monkeypatch):
    """Triaxial.__init__ checks each member's own strain rate and cycle strain (the traced
    ensemble inputs) before its Simulation exists."""
    def no_sim(*a, **k):
        raise Compiled("the simulation was built before the refusal")
    monkeypatch.setattr("jaxdem.procedures.triaxial.phases.Simulation", no_sim)
    scene, systems = _specimen(2)
    test = T.TestConfig(strain_rate=0.5, stages=(-1.0, -1.0, 2.0))
    with pytest.raises(V.ConfigError, match=field):
        T.Triaxial(test, scene, systems, [T.TestMember(1e6, 0.0, 0.5, 0.01), member], progress=False)


def test_every_shipped_triaxial_config_is_accepted_without_a_warning():
    """The eight triaxial configs (and so the three studies, which list them) pass, estimated
    from their material configs: AG I = 4.4e-4 and 31 transits, C5Q I = 2e-6 and 91."""
    from jaxdem.procedures.study import load_study_config
    cases = set()
    for study in glob.glob(os.path.join(ROOT, "studies", "*.toml")):
        cases |= set(load_study_config(study).cases)
    paths = sorted(glob.glob(os.path.join(ROOT, "triaxial", "*.toml")))
    assert len(paths) == 8 and cases <= {os.path.normpath(p) for p in paths}
    for p in paths:
        assert QS.check_triaxial_config(T.load_triaxial_config(p)) == [], p


# -- grid tests -------------------------------------------------------------------------------

@pytest.mark.parametrize("path, test, velocity", [
    (SS20_PB, "srt", 1000.0),       # the reviewer's SRT: 5940 N at 1 % for 135.6 N
    (SS20_BEAM, "srt", 10.0),       # 1.1 transits: +115 % measured
    (SS20_PB, "srt", 5.0),          # 1.7 transits: +47 % measured
    (SS20_BEAM, "mat", 100.0),
])
def test_a_grid_pull_too_fast_to_mean_anything_is_refused_before_the_grid_exists(
        path, test, velocity, monkeypatch):
    def no_grid(*a, **k):
        raise Compiled("the grid was generated before the refusal")
    monkeypatch.setattr(GT.run, "generate_grid_set", no_grid)   # looked up in grid_tests.run
    with pytest.raises(V.ConfigError, match="velocity") as exc:
        GT.run_grid_test(path, test, velocity=velocity)
    msg = str(exc.value)
    assert f"velocity = {velocity:g} m/s" in msg and "limit velocity <=" in msg and "round trip" in msg


@pytest.mark.parametrize("path, velocity, n_warn", [
    (SS20_BEAM, 0.1, 0), (SS20_PB, 0.1, 0),        # the memo's quasi-static pull: 112 / 86 transits
    (SS20_BEAM, 0.5, 0), (SS20_BEAM, 0.6, 1),      # 22 / 19 transits
    (SS20_PB, 0.5, 1), (SS20_BEAM, 2.0, 1),        # 17 / 5.6 transits
])
def test_a_grid_pull_not_quite_quasi_static_is_warned(path, velocity, n_warn):
    grid_cfg, tcfg = GT.load_test_setup(path, "srt")
    w = QS.check_grid_test("srt", grid_cfg, dataclasses.replace(tcfg, velocity=velocity))
    assert len(w) == n_warn and all(x.startswith(f"velocity = {velocity:g} m/s") for x in w)
    assert QS.check_grid_test("asm", grid_cfg, dataclasses.replace(tcfg, velocity=velocity)) == []


def test_every_shipped_grid_test_is_accepted_without_a_warning():
    paths = sorted(glob.glob(os.path.join(ROOT, "grids", "*.toml")))
    assert len(paths) == 3
    for p in paths:
        for test in GT.TESTS:
            grid_cfg, tcfg = GT.load_test_setup(p, test)
            assert QS.check_grid_test(test, grid_cfg, tcfg) == [], (p, test)


def test_a_fast_srt_writes_its_warning_to_stdout_and_summary(tmp_path, capsys):
    """End to end: the beamed SS20 SRT at 1 m/s (11 transits to 1 %; F at 1 % +1.2 % against
    0.1 m/s) runs, prints the warning and keeps it in summary.json."""
    out = GT.run_grid_test(SS20_BEAM, "srt", str(tmp_path), velocity=1.0)
    assert len(out["warnings"]) == 1 and "not quasi-static" in out["warnings"][0]
    with open(tmp_path / "summary.json") as fh:
        assert json.load(fh)["warnings"] == out["warnings"]
    assert "[SRT] warning: velocity = 1 m/s" in capsys.readouterr().out
