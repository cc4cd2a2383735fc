"""Grid in a scene: bonded pairs never also get an unbonded contact; grid-only scenes trace
no grain or wall kernels; the SRT runs end to end on the memo's SS20 beamed set-up."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxdem.bodies import GRAIN, GRID, make_spheres
from jaxdem.contacts.bonds import ParallelBondParams
from jaxdem.dynamics.step import make_step
from jaxdem.grid import generate_grid_set, load_grid_config
from jaxdem.procedures.grid_tests import grid_system, load_test_setup, srt
from jaxdem.contacts import linear_params
from jaxdem.scene import BondInteraction, PairInteraction, Scene, make_system
from jaxdem.simulate import Simulation, prepare

CFG = "configs/grids/ss20_beam.toml"


@pytest.mark.validation
def test_bonded_pairs_get_no_unbonded_contact():
    grid = generate_grid_set(load_grid_config("configs/grids/ss20_pb.toml", "srt"))
    n = grid.n_balls
    b = make_spheres(grid.position, grid.radius, density=950.0, group=GRID)
    lo, hi = grid.bounds()
    sc = Scene((PairInteraction("grid-grid", "linear", groups=(GRID, GRID)),), tuple(lo - 0.02),
               tuple(hi + 0.02), skin=1e-3, bonds=(BondInteraction("grid", "pbond"),))
    p = ParallelBondParams(jnp.asarray(7e8), jnp.asarray(2.0), jnp.asarray(grid.pb_radius))
    s = make_system(sc, b, params=(linear_params(5e8, 2.0, 0.5),), bonds=(grid.bonds.T,),
                    bond_params=(p,))
    sim = Simulation(sc, s)
    idx = np.asarray(sim.system.pairs["grid-grid"].idx)
    listed = {(int(i), int(j)) for i, j in idx.T if i < n}
    bonded = {(int(i), int(j)) for i, j in grid.bonds}
    assert listed and not (listed & bonded)
    # overlapping but unbonded grid balls are still found (e.g. c1 with m2 does not touch,
    # but neighbouring core and mid balls overlap and are bonded): every overlapping pair is
    # either bonded or in the list
    x, r = grid.position, grid.radius
    d = np.linalg.norm(x[:, None] - x[None], axis=-1)
    ov = np.argwhere(np.triu(d < r[:, None] + r[None] - 1e-12, 1))
    for i, j in ov:
        assert (i, j) in bonded or (i, j) in listed


def test_grid_only_scene_traces_no_grain_or_wall_kernels():
    grid = generate_grid_set(load_grid_config(CFG))
    n = grid.n_balls
    sc, s = grid_system(grid, np.zeros((n, 6), bool), np.zeros((n, 6)))
    txt = jax.jit(make_step(sc)).lower(prepare(sc, s)).as_text(debug_info=True)
    assert "bond_beam" in txt
    for absent in ("pair_hill", "pair_linear", "plane_walls", "cylinder_walls", "hill_suction"):
        assert absent not in txt


def test_srt_beamed_matches_the_chain_prediction():
    """docs/model.md §10.9: the beamed SS20 rib chain (L = centre distance) predicts 133.8 N at
    1 % (memo 127 N). The DEM SRT (junction clamps, quasi-static pull) must agree with that
    spring-network number within 2 % (the clamps are not exactly at the node centres)."""
    grid_cfg, tcfg = load_test_setup(CFG, "srt")
    out, sim = srt(generate_grid_set(grid_cfg), tcfg)
    assert out["force_at_1pct_N"] == pytest.approx(133.8, rel=0.02)
    strain, force = np.array(out["strain"]), np.array(out["force_N"])
    assert strain[-1] >= 0.01 and np.all(np.diff(force[2:]) > 0)
