"""Geogrid sets (memo §2.1, docs/model.md §3.6 and §4): parameters and the ball/bond generator."""
from jaxdem.grid.closed_form import (beam_section, beam_string, eq6, eq6_coeffs, join_geometry,
                                     pb_bond_radius, pb_half_rib, solve_alpha)
from jaxdem.grid.config import (BEAM_BIAXIAL, BEAM_TRIAXIAL, KIND_NAMES, PB_BIAXIAL, GridSetConfig,
                                load_grid_config)
from jaxdem.grid.geometry import (BOND_BEAM, BOND_JOIN, BOND_JOIN_JOIN, BOND_KIND_NAMES,
                                  BOND_NODE_C1, BOND_RIB, CORE, JOIN, MID, NODE, ROLE_NAMES, STRING,
                                  TIP, GridSet, generate_grid_set)

__all__ = ["GridSetConfig", "load_grid_config", "GridSet", "generate_grid_set", "solve_alpha",
           "pb_half_rib", "join_geometry", "eq6", "eq6_coeffs", "beam_string",
           "pb_bond_radius", "beam_section",
           "PB_BIAXIAL", "BEAM_BIAXIAL", "BEAM_TRIAXIAL", "KIND_NAMES",
           "NODE", "CORE", "MID", "TIP", "JOIN", "STRING", "ROLE_NAMES",
           "BOND_RIB", "BOND_NODE_C1", "BOND_JOIN", "BOND_JOIN_JOIN", "BOND_BEAM", "BOND_KIND_NAMES"]
