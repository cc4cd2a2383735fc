"""`jaxdem ensemble`: many triaxial specimens (genesis and test) as batched programs, the
batched sibling of jaxdem.procedures.study.

An ensemble config names a material, optionally a grid material, a triaxial test and the
members' varied inputs (a product of lists or rows). The plan groups the members into
batches: members whose inputs are all traced run as ONE batched genesis and then ONE
batched triaxial test; another material (grid / no grid) or grain count is another batch,
run after it. Outputs: OUT/batches/<k>/ (each batch, resumable), results.h5, members.json,
members.csv, summary.json and mr_porosity.png (MR against porosity, the gain factor at equal
porosity with its uncertainty).

Modules: config (the TOML schema, `load_ensemble_config`), plan (`make_plan`, `format_plan`,
`parse_share` for `--members-of`),
run (`run_batch`, `run_ensemble`, `merge_ensemble` and the early-finish policy), table
(members tables, gain factor, summary), figures (`write_mr_porosity`).
"""
from jaxdem.procedures.ensemble.config import (EnsembleConfig, MemberSpec, load_ensemble_config)
from jaxdem.procedures.ensemble.plan import (Batch, format_plan, make_plan, parse_share,
                                             shared_members)
from jaxdem.procedures.ensemble.run import (batch_fingerprint, member_view, merge_ensemble,
                                            parse_max_batch, run_batch, run_ensemble)
from jaxdem.procedures.ensemble.table import COLUMNS, gain, summary_table, write_outputs

__all__ = ["Batch", "COLUMNS", "EnsembleConfig", "MemberSpec", "batch_fingerprint",
           "format_plan", "gain", "load_ensemble_config", "make_plan", "member_view",
           "merge_ensemble", "parse_max_batch", "parse_share", "run_batch", "run_ensemble",
           "shared_members", "summary_table", "write_outputs"]
