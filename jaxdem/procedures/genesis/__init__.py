"""Material genesis with grid embedment: boundary-contraction packing in a servo-controlled
vessel, then finalization [memo §2.5, §3.1; docs/model.md §6.1-6.3].

Phases (each a loop of compiled chunks; the host only tests the criterion between chunks):
  calm      friction 0, velocities zeroed every `calm_every` steps, walls fixed, until the
            largest grain-grain overlap is <= overlap_ratio x the smaller diameter;
  relax     free cycling until |sigma_m(walls)| <= relax_pressure x P_m or aratio <= eps_lim;
  confine   friction mu_CA, servo on every wall direction to P_m, until every servo is within
            eps_P of P_m and aratio <= eps_lim; then the walls stop;
  embed     (grid only) the grid balls are freed and `confine` is repeated;
  finalize  friction mu on all grain-grain contacts, grain velocities and spins zeroed,
            walls fixed, cycle to aratio <= eps_lim.
Each phase has the step limit n_lim; a phase that does not converge saves the state and
raises GenesisError naming the criterion that failed.

Ensembles: the packing friction mu_CA, the material pressure P_m and the seed are inputs of
`build` per batch member (friction and pressure are traced leaves of the System, the seed
only moves grains), so many specimens of one grain count run as one vmapped program.

Modules: config (the material config, members, fingerprint), specimen (grid, cloud, scene,
`build`, measurement spheres), report (criterion quantities, escaped grains, monitor,
material report), phases (criteria, phase actions, the `Genesis` driver), store (materials
on disk), run (`run_genesis`), figures (`write_figures`). Every public name is re-exported
here; patch a name in the module that looks it up at call time.
"""
from jaxdem.procedures.genesis.config import (GRAIN_PAIRS, GRID_PAIRS, GrainConfig, MaterialConfig, Member, PackingConfig,
                                              VesselConfig, default_member, load_material_config,
                                              material_fingerprint, material_from_dict,
                                              material_to_dict, with_packing)
from jaxdem.procedures.genesis.specimen import (CONTROLS, build, make_grid, make_scene,
                                                material_regions, member_system)
from jaxdem.procedures.genesis.report import (current_shape, escaped_grains, material_report,
                                              max_overlap_ratio, remove_bodies,
                                              wall_mean_pressure)
from jaxdem.procedures.genesis.phases import (CAPACITY, CRITERION_TEXT, PAIR_CAPACITY, PHASES,
                                              Genesis, GenesisError, criterion, enter_phase,
                                              leave_phase)
from jaxdem.procedures.genesis.store import load_material, save_material
from jaxdem.procedures.genesis.figures import write_figures
from jaxdem.procedures.genesis.run import run_genesis
from jaxdem.procedures.grading import Grading

__all__ = [
    "CAPACITY", "CONTROLS", "GRAIN_PAIRS", "GRID_PAIRS", "CRITERION_TEXT", "PAIR_CAPACITY", "PHASES", "Genesis",
    "GenesisError", "GrainConfig", "Grading", "MaterialConfig", "Member", "PackingConfig",
    "VesselConfig", "build", "criterion", "current_shape", "default_member", "enter_phase",
    "escaped_grains", "leave_phase", "load_material", "load_material_config", "make_grid",
    "make_scene", "material_fingerprint", "material_from_dict", "material_regions",
    "material_report", "material_to_dict", "max_overlap_ratio", "member_system",
    "remove_bodies", "run_genesis", "save_material", "wall_mean_pressure", "with_packing",
    "write_figures",
]
