"""The ensemble's plan: which members run together as one batched program.

Members whose inputs differ only in traced values (seed, fric_ca, pressure for genesis;
confinement, suction, strain_rate, cycle_strain for the test) run as one batch. Members
that need another static structure form separate batches, run one after another: another
material (grid / no grid: other bodies, bonds and interactions), or another grain count
(with packing.exclusion = "drop" the seed can change how many grains the cloud holds).
`--max-batch N` splits a batch into chunks of at most N members; `auto` takes the largest
that fits the device memory (`jaxdem.parallel.largest_batch`), and without the option every
batch is checked with `jaxdem.parallel.check_batch_fits` before anything runs. jaxdem.parallel
is imported only when it is needed (the plan itself needs no device).
"""
from __future__ import annotations

import dataclasses
import os

from jaxdem.procedures.ensemble.config import EnsembleConfig

# pair slots per body of the estimate given to jaxdem.parallel: ~6 contacts per grain (3 pairs)
# in the compacted lists' headroom (genesis PAIR_CAPACITY = 2) -> 6 slots per body
PAIR_SLOTS_PER_BODY = 6


@dataclasses.dataclass(frozen=True)
class Batch:
    """One batch: its index, the member indices (into the config's members), its material
    (path), whether it has the grid, and why it is a batch of its own."""
    index: int
    members: tuple
    material: str
    grid: bool
    n_grains: int
    reason: str

    def to_dict(self):
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class Sizes:
    """What one member of a material costs on the device (for jaxdem.parallel)."""
    n_bodies: int
    pair_slots: int
    n_bonds: int
    n_walls: int
    dtype: str


def _material(path):
    """(material config, its grid set or None) of a material TOML."""
    from jaxdem.procedures.genesis import load_material_config, make_grid
    cfg = load_material_config(path)
    return cfg, make_grid(cfg)


def grain_counts(path, seeds, material=None):
    """{seed: grains in its cloud} of a material config (host numpy: no compilation);
    material: its (config, grid) when already loaded."""
    from jaxdem.procedures.genesis.specimen import _cloud
    cfg, grid = material or _material(path)
    return {s: int(len(_cloud(cfg, grid, s)[1])) for s in sorted(set(seeds))}


def material_sizes(material, n_grains) -> Sizes:
    """What one member of `material` ((config, grid)) with n_grains grains costs."""
    cfg, grid = material
    n = n_grains + (0 if grid is None else grid.n_balls)
    return Sizes(n, PAIR_SLOTS_PER_BODY * n, 0 if grid is None else grid.n_bonds,
                 6 if cfg.vessel.kind == "polyaxial" else 3, cfg.precision)


def parse_share(text):
    """`--members-of h/H` -> (h, H): this process runs the members i with i % H == h (h in
    0 .. H-1); 'auto' -> (jax.process_index(), jax.process_count()) of a jax.distributed run
    (initialized by the caller, or here by `jax.distributed.initialize()` from the cluster's
    environment: SLURM, Open MPI, ...); None -> None (every member)."""
    from jaxdem import validation as V
    if text is None or isinstance(text, tuple):
        return text
    if text == "auto":
        import jax
        if not jax.distributed.is_initialized():
            try:
                jax.distributed.initialize()
            except (ValueError, RuntimeError) as exc:
                raise V.ConfigError(f"--members-of auto: jax.distributed.initialize() found no "
                                    f"cluster environment ({exc}); pass h/H instead") from None
        return jax.process_index(), jax.process_count()
    try:
        h, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise V.ConfigError(f"--members-of: expected h/H (e.g. 0/4) or 'auto'; got {text!r}") from None
    if n < 1 or not 0 <= h < n:
        raise V.ConfigError(f"--members-of {text}: needs H >= 1 and 0 <= h <= H-1")
    return h, n


def shared_members(cfg: EnsembleConfig, share):
    """The member indices that process share = (h, H) runs (all for None)."""
    if share is None:
        return list(range(len(cfg.members)))
    h, n = share
    return [i for i in range(len(cfg.members)) if i % n == h]


def make_plan(cfg: EnsembleConfig, max_batch=None, check_memory=True, share=None):
    """(batches, notes): the batches in run order and lines on the memory check.
    max_batch: None (one batch per static structure, each checked to fit when
    check_memory), an int >= 1, or 'auto' (the largest batch that fits). share: (h, H),
    only the members of process h of H (`shared_members`); None: all."""
    groups, order = {}, []
    counts, loaded = {}, {}
    mine = shared_members(cfg, share)
    if not mine:
        from jaxdem import validation as V
        raise V.ConfigError(f"--members-of {share[0]}/{share[1]}: selects no member (the "
                            f"ensemble has {len(cfg.members)})")
    for path in dict.fromkeys(cfg.material_for(cfg.members[i]) for i in mine):
        loaded[path] = _material(path)          # each material config and grid made once
        counts[path] = grain_counts(path, [cfg.members[i].seed for i in mine
                                           if cfg.material_for(cfg.members[i]) == path],
                                    loaded[path])
    for i in mine:
        m = cfg.members[i]
        path = cfg.material_for(m)
        key = (path, counts[path][m.seed])
        if key not in groups:
            groups[key] = []
            order.append(key)
        groups[key].append(i)
    notes = []
    sizes = {k: material_sizes(loaded[k[0]], k[1]) for k in order}
    par = None
    if max_batch == "auto" or (max_batch is None and check_memory):
        from jaxdem import parallel as par
    batches = []
    mats = {k[0] for k in order}
    for key in order:
        path, n_grains = key
        idx = groups[key]
        grid = cfg.members[idx[0]].grid
        what = f"{os.path.basename(path)} ({'grid' if grid else 'no grid'}, {n_grains} grains)"
        if len(order) == 1:
            why = "every input traced: one batch"
        elif len(mats) > 1 and sum(1 for k in order if k[0] == path) == 1:
            why = f"material {what}: another static structure (bodies, bonds, interactions)"
        else:
            why = f"material {what}: another grain count (a static shape)"
        s = sizes[key]
        limit = None
        if max_batch == "auto":
            limit = max(1, int(par.largest_batch(s.n_bodies, s.pair_slots, s.n_bonds, s.dtype,
                                                 n_walls=s.n_walls)))
            notes.append(f"{what}: largest batch that fits the device: {limit}")
        elif isinstance(max_batch, int):
            limit = max_batch
        elif par is not None:
            par.check_batch_fits(s.n_bodies, s.pair_slots, s.n_bonds, s.dtype, len(idx),
                                 n_walls=s.n_walls, where=f"ensemble batch of {what}")
            notes.append(f"{what}: a batch of {len(idx)} fits the device memory")
        chunks = ([idx] if limit is None or len(idx) <= limit
                  else [idx[j:j + limit] for j in range(0, len(idx), limit)])
        for j, c in enumerate(chunks):
            r = why if len(chunks) == 1 else (
                f"{why}; --max-batch {max_batch if max_batch != 'auto' else limit}: chunk "
                f"{j + 1} of {len(chunks)}")
            batches.append(Batch(len(batches), tuple(c), path, grid, n_grains, r))
    return batches, notes


def format_plan(cfg: EnsembleConfig, batches, notes=()):
    """The plan as the command prints it before running."""
    n = sum(len(b.members) for b in batches)
    of = "" if n == len(cfg.members) else f" (of {len(cfg.members)})"
    lines = [f"ensemble {cfg.name}: {n} members{of} in {len(batches)} "
             f"batch{'es' if len(batches) != 1 else ''}, run one after another"]
    for b in batches:
        lines.append(f"  batch {b.index}: {len(b.members)} member{'s' if len(b.members) != 1 else ''} "
                     f"{list(b.members)}  ({b.reason})")
        for i in b.members:
            m = cfg.members[i]
            lines.append("    member {}: ".format(i) + ", ".join(
                f"{k}={getattr(m, k)}" for k in ("seed", "fric_ca", "pressure", "confinement",
                                                  "suction", "strain_rate", "cycle_strain",
                                                  "grid")))
    lines += [f"  {n}" for n in notes]
    return "\n".join(lines)
