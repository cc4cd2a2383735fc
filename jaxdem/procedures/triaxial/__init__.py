"""Triaxial test of a genesis material: wetting, seating, strain-controlled load-unload stages
[docs/model.md §7; SRC ct.fis `ctSeatingPhase, ctLoadingPhase, _ctPerformStage`; memo §3].

Procedure, per specimen (a batch of specimens runs as one vmapped program):
1. wet (only if the suction psi > 0): every grain pair within the gap g_m becomes a wet
   bridge (`make_wet`); contacts formed later stay dry; bridges rupture beyond g_r.
2. seat: every servo at the confinement P_c until each is within eps_P of P_c and the
   average ratio is below `seat_aratio`; then the strains are zeroed.
3. stages: the axial platens are strain-controlled (`dynamics/controllers/platens.py`) at
   the strain rate, each stage ending on its target axial strain; the lateral walls (or the
   cylinder) stay under servo at P_c. A load-unload cycle at strain c is the two stages (-c, +c).

Confinement, suction, strain rate and cycle strain are traced per member (`TestMember`), so
an ensemble over them is one compiled program. Wall-based quantities come from the walls
(current areas and lengths); measurement-based ones from the three spheres of the material
(stress: Love formula; strain: least-squares displacement gradient of the grains whose
centre lay in the sphere at the start of loading [PROP: equal to the integrated symmetric
velocity gradient of docs/model.md §6.3 to first order in strain, i.e. within 1 % at 1 %]).
Records are tension positive (as docs/model.md §0); the response analysis and the summary use
compression-positive strains and stresses (geomechanics convention).

The package is split by concern: jaxdem.procedures.triaxial.config (TestConfig,
TriaxialConfig, TestMember, loading TOML), .actions (the per-member state changes of each
phase, end criteria, records, the displacement strain), .phases (the `Triaxial` driver),
.analysis (`analyse`), .run (materials, fingerprints, `run_triaxial`, `save_results`),
.figures (`write_figures`) and .grad (a differentiable load-unload cycle; not imported
here). Import the public names from jaxdem.procedures.triaxial itself.
"""
from jaxdem.procedures.triaxial.actions import (axial_direction, displacement_strain, finished,
                                                record_stage, scale_grid_mass, seat_criterion,
                                                trace_record, wall_response)
from jaxdem.procedures.triaxial.analysis import analyse
from jaxdem.procedures.triaxial.config import (TestConfig, TestMember, TriaxialConfig,
                                               default_test_member, load_triaxial_config,
                                               triaxial_from_dict)
from jaxdem.procedures.triaxial.figures import write_figures
from jaxdem.procedures.triaxial.phases import PHASES, Triaxial, TriaxialError
from jaxdem.procedures.triaxial.run import (case_fingerprint, expected_fingerprint,
                                            is_material_file, material_precision,
                                            prepare_material, run_triaxial, save_results,
                                            scene_for_test)

__all__ = ["PHASES", "TestConfig", "TestMember", "Triaxial", "TriaxialConfig", "TriaxialError",
           "analyse", "axial_direction", "case_fingerprint", "default_test_member",
           "displacement_strain", "expected_fingerprint", "finished", "is_material_file",
           "load_triaxial_config", "material_precision", "prepare_material", "record_stage",
           "run_triaxial", "save_results", "scale_grid_mass", "scene_for_test",
           "seat_criterion", "trace_record", "triaxial_from_dict", "wall_response",
           "write_figures"]
