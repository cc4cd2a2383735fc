"""Grid calibration tests (memo §2.2-2.4, docs/model.md §8): SRT, ASM and MAT on the grid alone.

Each builds a grid-only scene: the grid's bonds (parallel bond or beam) are the only
interaction, so no grain, wall or unbonded-contact kernel is traced. The grid parameters
that a calibration changes (E*, kappa*, bond radii; E, nu, b, h) are traced leaves of the
system's bond parameters.

* SRT: {3,1} cross elements with tips kept. The junctions at both ends of the two ribs
  along x are clamped (node, join balls and the half ribs that are not under test): the left
  clamp is fixed, the right one moves at a constant velocity along +x. Force = minus the sum
  of the x out-of-balance forces on the moving balls; strain = displacement / (2 l_r).
* ASM: the boundary of the grid is clamped; the ball nearest radius r on each half rib of the
  central junction carries a force F normal to its rib (in-plane, counter-clockwise), kept in
  its initial global direction. Run to static equilibrium; theta = atan(dy / r) from the ball
  on the +x rib; k_t = M / theta with M = n_ribs r F.
* MAT: left edge fixed, right edge moved along +x; k = F / delta, E' = k L / (D_n W) with L
  the distance between the clamps and W the clamped width plus half an aperture on each side.

Modules: `config` (GridTestConfig, MEMO_OUTPUTS, load_test_setup, GridTestError), `scene`
(PARAM_NAMES, grid_param_values, bond_params, grid_system), `boundary` (clamps, the tests'
set-ups, test_boundary, boundary_arrays), `run` (the forward runners srt / mat / asm,
RUNNERS, run_grid_test), `figures` (write_figures), `static` (StaticGridTest,
static_grid_test, OUTPUTS: the static form), `dynamic` (DynamicGridTest: the differentiable
dynamic form). The public names are re-exported here.
"""
from jaxdem.procedures.grid_tests.boundary import (RIB_ROLES, asm_setup, boundary_arrays,
                                                   edge_clamp, junction_clamp, mat_setup,
                                                   srt_setup)
from jaxdem.procedures.grid_tests.boundary import test_boundary  # noqa: F401  (GT.test_boundary)
from jaxdem.procedures.grid_tests.config import (MEMO_OUTPUTS, TESTS, GridTestConfig,
                                                 GridTestError, load_test_setup)
from jaxdem.procedures.grid_tests.dynamic import DynamicGridTest
from jaxdem.procedures.grid_tests.figures import write_figures
from jaxdem.procedures.grid_tests.run import RUNNERS, asm, mat, run_grid_test, srt
from jaxdem.procedures.grid_tests.scene import (GRID_BONDS, PARAM_NAMES, bond_params,
                                                grid_param_values, grid_system)
from jaxdem.procedures.grid_tests.static import OUTPUTS, StaticGridTest, static_grid_test

# test_boundary is left out of __all__: a star import into a test module would have pytest
# collect it as a test
__all__ = ["GridTestConfig", "GridTestError", "TESTS", "MEMO_OUTPUTS", "load_test_setup",
           "PARAM_NAMES", "grid_param_values", "bond_params", "GRID_BONDS", "grid_system",
           "RIB_ROLES", "junction_clamp", "edge_clamp", "srt_setup", "mat_setup", "asm_setup",
           "boundary_arrays", "srt", "mat", "asm", "RUNNERS", "run_grid_test",
           "write_figures", "OUTPUTS", "StaticGridTest", "static_grid_test", "DynamicGridTest"]
