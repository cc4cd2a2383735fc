"""Run hooks, the progress display and the VTK writer: callbacks change no number, fire where
they say, and the files read back (meshio) hold the System's values."""
import io
import json
import os
import re

import jax
import numpy as np
import pytest

from helpers import packing
from test_genesis import SMALL_TOML
from jaxdem.callbacks import Progress
from jaxdem.dynamics.forces import contact_forces
from jaxdem.io.vtk import read_pvd, read_vtu
from jaxdem.io.writers import WRITERS, make_writer
from jaxdem.simulate import Simulation

GRID = os.path.join(os.path.dirname(__file__), "..", "configs", "grids", "ss20_beam.toml")


def _same(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y))
                                      for x, y in zip(la, lb))


def _cell(mesh, name):
    return mesh.cell_data[name][0] if mesh.cells else np.zeros((0,))


def _check_frame(d, step, scene, system):
    """The frame of `step` in folder d against the (unbatched) system."""
    b = system.bodies
    balls = read_vtu(os.path.join(d, f"balls_{step:010d}.vtu"))
    np.testing.assert_array_equal(balls.points, np.asarray(b.position))
    for name, ref in (("radius", b.radius), ("velocity", b.velocity), ("spin", b.omega),
                      ("group", b.group)):
        np.testing.assert_array_equal(balls.point_data[name], np.asarray(ref))
    lists = contact_forces(scene, system)
    x = np.asarray(b.position)
    contacts = read_vtu(os.path.join(d, f"contacts_{step:010d}.vtu"))
    act = [np.asarray(lists[i.name].valid) for i in scene.interactions]
    assert sum(len(c.cells[0].data) if c.cells else 0 for c in [contacts]) == sum(a.sum() for a in act)
    if act and act[0].any():
        c = lists[scene.interactions[0].name]
        f = np.asarray(c.force)[act[0]]
        i, j = np.asarray(c.i)[act[0]], np.asarray(c.j)[act[0]]
        np.testing.assert_array_equal(contacts.cells[0].data, np.stack([i, j], 1))
        fn, fs = _cell(contacts, "normal_force"), _cell(contacts, "shear_force")
        # |F| from its normal and shear parts, and the normal part along the centre line
        np.testing.assert_allclose(np.hypot(fn, fs), np.linalg.norm(f, axis=1), rtol=1e-9)
        n = (x[j] - x[i]) / np.linalg.norm(x[j] - x[i], axis=1, keepdims=True)
        np.testing.assert_allclose(fn, np.sum(f * n, 1), rtol=1e-9, atol=1e-9)
    return balls, contacts, lists


def test_callbacks_change_no_number_and_fire_on_multiples(tmp_path):
    sc, s = packing(n=60, porosity=0.7, shrink=1.02)
    plain = Simulation(sc, s, chunk=64)
    plain.run(300)
    seen = []

    def every_30(ev):
        seen.append((ev.kind, ev.step))
    every_30.every = 30
    log = io.StringIO()
    d = str(tmp_path / "vtk")
    hooked = Simulation(sc, s, chunk=64)
    hooked.run(300, callbacks=[make_writer("vtk", d, every=50), every_30,
                               Progress(stream=log, interval=0.0)])
    assert _same(plain.systems, hooked.systems)          # cutting chunks changes no number
    assert plain.rebuilds == hooked.rebuilds
    assert [st for k, st in seen if k == "steps"] == list(range(30, 301, 30))
    assert seen[-1] == ("end", 300)
    steps = [int(re.search(r"_(\d+)\.vtu", f).group(1)) for _, f in read_pvd(os.path.join(d, "balls.pvd"))]
    assert steps == list(range(50, 301, 50))
    times = [t for t, _ in read_pvd(os.path.join(d, "balls.pvd"))]
    assert times[-1] == float(hooked.system.time) and np.all(np.diff(times) > 0)
    _, contacts, _ = _check_frame(d, 300, sc, hooked.system)
    assert len(contacts.cells[0].data) > 0
    assert (_cell(contacts, "normal_force") > 0).all()        # hill, dry: compression only
    walls = read_vtu(os.path.join(d, "walls_0000000300.vtu"))
    assert len(walls.cells[0].data) == 6                      # the box's planes, one quad each
    w = hooked.system.walls
    np.testing.assert_allclose(walls.points.reshape(6, 4, 3).mean(1), np.asarray(w.point), atol=1e-15)
    np.testing.assert_array_equal(_cell(walls, "stress"), np.asarray(w.plane_stress()))
    assert not os.path.exists(os.path.join(d, "bonds.pvd"))    # no bonds in this scene
    lines = log.getvalue().splitlines()
    assert lines and "\r" not in log.getvalue() and lines[-1].endswith("done")
    assert "step 300" in lines[-1] and "100.0 %" in lines[-1]


def test_progress_draws_a_bar_on_a_terminal():
    sc, s = packing(n=60, porosity=0.7, shrink=1.02)
    out = io.StringIO()
    Simulation(sc, s, chunk=64).run(128, callbacks=[Progress(stream=out, tty=True, interval=0.0)])
    assert "\r" in out.getvalue() and "100%" in out.getvalue()


def test_writer_registry():
    assert WRITERS["vtk"] == "jaxdem.io.vtk:VTKWriter"
    from jaxdem.validation import ConfigError
    with pytest.raises(ConfigError, match="unknown"):
        make_writer("nope", "x")


def test_grid_test_cli_writes_bonds_and_matches_the_silent_run(tmp_path, capsys):
    """`jaxdem grid-test --test srt --vtk-every N`: the bonds read back as the grid's lines
    with the System's bond forces, and the test's curve is that of the run without output."""
    from jaxdem.cli import main
    from jaxdem.procedures.grid_tests import run_grid_test
    out = tmp_path / "srt"
    assert main(["grid-test", GRID, "--test", "srt", "--out", str(out), "--vtk-every", "4000"]) == 0
    err = capsys.readouterr().err
    assert "SRT" in err and "done" in err                        # the progress display
    silent = run_grid_test(GRID, "srt")
    saved = json.loads((out / "summary.json").read_text())
    assert saved["force_N"] == silent["force_N"] and saved["steps_total"] == silent["steps_total"]
    d = out / "vtk"
    entries = read_pvd(str(d / "bonds.pvd"))
    last = int(re.search(r"_(\d+)\.vtu", entries[-1][1]).group(1))
    assert last == saved["steps_total"] and len(entries) >= 2
    bonds = read_vtu(str(d / entries[-1][1]))
    assert len(bonds.cells[0].data) == saved["n_bonds"]
    fn = _cell(bonds, "normal_force")
    assert np.abs(fn).max() > 1.0                                # the pulled grid is loaded
    np.testing.assert_allclose(np.hypot(fn, _cell(bonds, "shear_force")),
                               np.linalg.norm(_cell(bonds, "force"), axis=1), rtol=1e-12)




def test_genesis_vtk_every_changes_no_number_and_export_round_trips(tmp_path, capsys):
    """`jaxdem genesis --vtk-every N --quiet` writes a frame every N steps and at each phase
    end; its material is bit-identical to that of a run without callbacks; `jaxdem
    export-vtk material.h5` writes the same frame as the run's last one."""
    from jaxdem.cli import main
    from jaxdem.procedures import genesis as G
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    out = tmp_path / "out"
    assert main(["genesis", str(cfg), "--out", str(out), "--vtk-every", "4000", "--quiet"]) == 0
    assert "steps/s" not in capsys.readouterr().err               # --quiet: no display
    summary = json.loads((out / "summary.json").read_text())
    ends = [p["end"] for p in summary["phases"]]
    steps = [int(re.search(r"_(\d+)\.vtu", f).group(1))
             for _, f in read_pvd(str(out / "vtk" / "balls.pvd"))]
    assert set(ends) <= set(steps) and set(range(4000, ends[-1], 4000)) <= set(steps)
    _, gen = G.run_genesis(G.load_material_config(str(cfg)), None, progress=False)
    scene, system, _, _ = G.load_material(str(out / "material.h5"))
    assert _same(system, G.member_system(gen.sim.systems, 0))
    exp = tmp_path / "exp"
    assert main(["export-vtk", str(out / "material.h5"), "--out", str(exp)]) == 0
    last = ends[-1]
    _check_frame(str(exp), last, scene, system)
    for kind in ("balls", "walls", "contacts"):
        a = read_vtu(str(exp / f"{kind}_{last:010d}.vtu"))
        b = read_vtu(str(out / "vtk" / f"{kind}_{last:010d}.vtu"))
        np.testing.assert_array_equal(a.points, b.points)
        for k in a.point_data:
            np.testing.assert_array_equal(a.point_data[k], b.point_data[k])
        for k in a.cell_data:
            np.testing.assert_array_equal(a.cell_data[k][0], b.cell_data[k][0])
