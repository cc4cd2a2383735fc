"""Running an ensemble: each batch of the plan as ONE batched genesis (`run_genesis` with
its members) and then ONE batched triaxial test starting from each member's own material
(the finished genesis batch is already stacked with equal shapes), in OUT/batches/<k>/.

Folder of a batch: genesis/ (its checkpoint while it runs, then summary.json and one
material_<i>.h5 per member), test/ (checkpoint.h5 while it runs), members.h5 (each
member's trace and records) and summary.json, written last: its presence means the batch
finished. Running the command again resumes: a finished batch is read back from its
summary.json when its fingerprint (material and test values, members, code) matches; an
interrupted one continues from its genesis or test checkpoint (or its saved materials).

Known limitation of a batched genesis: when the members expel grains while calming
(genesis/phases.py `_delete_escaped`), it raises GenesisError, since deleting them would
give members different sizes. The batch's members are then run one by one, genesis and
test (OUT/batches/<k>/solo_<i>/), which the output and the summary say (`solo`).

Members that finish early (the policy). The `Triaxial` driver tests each member at the
steps it would be tested at alone: a member starts loading at the first seat test it
passes and is done (`done_at`) at the first loading test at which its last stage has
landed, which is where the same member run alone stops. The batch steps on until every
member is done; until then a done member keeps being stepped with the others (its platens
held at the last target, its lateral servo on): it neither stalls the others (one
program, no member waits) nor is read after its end: its result is analysed from its
records up to `done_at` only (masked), so it equals the member run alone to round-off
(tests/test_ensemble.py: 0.2 % and 1 % cycles in one batch, ~5x apart in loading steps;
tests/test_triaxial.py: two confinements that seat for different times; both measured
bit-identical to the solo runs on CPU, asserted to 1e-9 relative). Its final state in
the batch is the state at the batch's end, not at its own.
"""
from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time

import numpy as np

from jaxdem import validation as V
from jaxdem.procedures.ensemble.config import EnsembleConfig
from jaxdem.procedures.ensemble.plan import Batch, format_plan, make_plan, parse_share
from jaxdem.procedures.triaxial import Triaxial


def parse_max_batch(text):
    """--max-batch: None, 'auto' or an integer >= 1 (else a ConfigError, exit 2)."""
    if text is None or text == "auto":
        return text
    try:
        v = int(text)
    except (TypeError, ValueError):
        raise V.ConfigError(f"--max-batch: expected an integer >= 1 or 'auto'; got {text!r}") from None
    if v < 1:
        raise V.ConfigError(f"--max-batch: must be >= 1 or 'auto'; got {v}")
    return v


def member_view(tree, k, upto=None):
    """Member k's column of a (rows, members, ...) record dict, as (rows, 1, ...), only the
    rows whose step is <= upto (None: all)."""
    if not tree:
        return {}
    keep = slice(None) if upto is None else np.asarray(tree["step"])[:, k] <= upto
    return {n: np.asarray(v)[:, k:k + 1][keep] for n, v in tree.items()}


def batch_fingerprint(cfg: EnsembleConfig, batch: Batch):
    """What defines a batch's results: its material's values, the test's, its members."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.procedures.genesis import load_material_config, material_fingerprint
    from jaxdem.procedures.triaxial import load_triaxial_config
    specs = [cfg.members[i] for i in batch.members]
    mcfg = load_material_config(batch.material)
    test = dataclasses.asdict(load_triaxial_config(cfg.test).test)
    test.pop("n_lim")                     # as the genesis and triaxial fingerprints
    return fp.make(dict(material=material_fingerprint(mcfg, [s.genesis() for s in specs])["config"],
                        test=test, members=[dataclasses.asdict(s) for s in specs]))


def _genesis(mcfg, members, gdir, progress, force):
    """(scene, stacked systems, per-member reports, genesis summary): the batched genesis,
    or its saved materials read back."""
    import jax
    import jax.numpy as jnp
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.hdf5 import load_attrs, load_tree
    from jaxdem.procedures.genesis import (build, material_fingerprint, member_system,
                                           run_genesis, save_material)
    paths = [os.path.join(gdir, f"material_{i}.h5") for i in range(len(members))]
    done = os.path.join(gdir, "summary.json")
    if os.path.exists(done) and all(os.path.exists(p) for p in paths):
        for p, m in zip(paths, members):
            fp.require_same(fp.read(load_attrs(p, "system", kind="material")),
                            material_fingerprint(mcfg, [m]), f"the material {p}", force)
        with open(done) as fh:
            summary = json.load(fh)
        scene, template, _, _ = build(mcfg, members)
        systems = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
            load_tree(p, member_system(template, i), "system") for i, p in enumerate(paths)])
        if progress:
            print(f"[{mcfg.name}] using the materials in {gdir}", flush=True)
    else:
        summary, gen = run_genesis(mcfg, gdir, progress=progress, checkpoint_every=20000,
                                   resume=True, members=members, force=force)
        for i, p in enumerate(paths):
            save_material(p, gen, member=i)
        scene, systems = gen.scene, gen.sim.systems
    reports = summary["report"] if isinstance(summary["report"], list) else [summary["report"]]
    return scene, systems, reports, summary


def _test(cfg, mcfg, test, scene, systems, members, tdir, name, progress, force, fingerprint):
    """The batched triaxial test from the stacked materials: (driver, quasi-static warnings)."""
    import jax
    import jax.numpy as jnp
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.hdf5 import load_attrs
    from jaxdem.procedures import quasistatic as QS
    from jaxdem.procedures.genesis import material_regions, member_system
    from jaxdem.procedures.triaxial import scene_for_test
    os.makedirs(tdir, exist_ok=True)
    warnings = QS.check_triaxial(test, members, QS.grain_properties(systems), progress and name)
    scene = scene_for_test(scene, any(m.suction > 0 for m in members))
    ckpt = os.path.join(tdir, "checkpoint.h5")
    tri = Triaxial(test, scene, systems, members, progress=progress, checkpoint=ckpt,
                   checkpoint_every=20000, name=name)
    # each member measured with its own material's spheres (packing.regions)
    tri.regions = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[
        material_regions(mcfg, member_system(systems, k).walls) for k in range(len(members))])
    tri.fingerprint = fingerprint
    forced = []
    if os.path.exists(ckpt):
        forced = fp.require_same(fp.read(load_attrs(ckpt, "system", kind="triaxial-checkpoint")),
                                 fingerprint, f"the checkpoint {ckpt}", force,
                                 "run with --fresh to start over or --force to continue it")
        tri.restore(ckpt)
        if progress:
            print(f"[{name}] resuming {ckpt} at step {tri.resumed_from}", flush=True)
    tri.run(fail_path=os.path.join(tdir, "failed_state.h5"))
    if os.path.exists(ckpt):
        os.remove(ckpt)
    return tri, warnings, forced


def _contacts(report):
    return int(sum(v for k, v in report.items()
                   if k.startswith("contacts_") and not k.startswith("contacts_bond:")))


def run_batch(cfg: EnsembleConfig, batch: Batch, bdir, progress=True, force=False):
    """Genesis and test of one batch in bdir; its summary (rows per member), written last."""
    import h5py
    from jaxdem.io.atomic import atomic_path, write_json
    from jaxdem.io.hdf5 import save_records
    from jaxdem.procedures.genesis import GenesisError, load_material_config
    from jaxdem.procedures.triaxial import analyse, load_triaxial_config
    t0 = time.time()
    os.makedirs(bdir, exist_ok=True)
    specs = [cfg.members[i] for i in batch.members]
    mcfg = load_material_config(batch.material)
    test = load_triaxial_config(cfg.test).test
    fingerprint = batch_fingerprint(cfg, batch)
    solo_mark = os.path.join(bdir, "solo.json")
    name = f"{cfg.name}/batch {batch.index}"
    if len(specs) > 1 and not os.path.exists(solo_mark):
        try:
            scene, systems, reports, gsum = _genesis(mcfg, [s.genesis() for s in specs],
                                                     os.path.join(bdir, "genesis"), progress, force)
        except GenesisError as exc:
            if "expelled" not in str(exc):
                raise
            write_json(solo_mark, dict(reason=str(exc)))
    if len(specs) > 1 and os.path.exists(solo_mark):
        with open(solo_mark) as fh:
            why = json.load(fh)["reason"]
        print(f"[{name}] the batched genesis cannot go on ({why}); running its "
              f"{len(specs)} members one by one", flush=True)
        subs = [run_batch(cfg, dataclasses.replace(batch, members=(i,)),
                          os.path.join(bdir, f"solo_{j}"), progress, force)
                for j, i in enumerate(batch.members)]
        rows = [dict(s["members"][0], solo=True) for s in subs]
        out = dict(batch=batch.to_dict(), fingerprint=fingerprint, solo=True, solo_reason=why,
                   members=rows, run_time_s=time.time() - t0,
                   genesis_time_s=sum(s["genesis_time_s"] for s in subs),
                   test_time_s=sum(s["test_time_s"] for s in subs),
                   rebuilds=sum(s["rebuilds"] for s in subs),
                   warnings=sum((s["warnings"] for s in subs), []),
                   forced_mismatch=sum((s["forced_mismatch"] for s in subs), []))
        with atomic_path(os.path.join(bdir, "members.h5")) as tmp:
            with h5py.File(tmp, "w") as f:
                for j, s in enumerate(subs):
                    with h5py.File(os.path.join(bdir, f"solo_{j}", "members.h5"), "r") as g:
                        g.copy("0", f, name=str(j))
        write_json(os.path.join(bdir, "summary.json"), out)
        return out
    if len(specs) == 1:
        scene, systems, reports, gsum = _genesis(mcfg, [specs[0].genesis()],
                                                 os.path.join(bdir, "genesis"), progress, force)
    t_gen = time.time() - t0
    tri, warnings, forced = _test(cfg, mcfg, test, scene, systems, [s.test() for s in specs],
                                  os.path.join(bdir, "test"), name, progress, force, fingerprint)
    rec, trace = tri.records(), tri.trace()
    rebuilds = int(gsum.get("rebuilds", 0)) + int(tri.counters()["rebuilds"])
    rows = []
    with atomic_path(os.path.join(bdir, "members.h5")) as tmp:
        for k, spec in enumerate(specs):
            upto = tri.done_at[k]
            tr_k, rec_k = member_view(trace, k, upto), member_view(rec, k, upto)
            r = analyse(tr_k, rec_k, 0)
            save_records(tmp, rec_k, group=f"{k}/history")
            save_records(tmp, tr_k, group=f"{k}/trace")
            rows.append(dict(
                member=batch.members[k], batch=batch.index, batch_size=len(specs), solo=False,
                **dataclasses.asdict(spec), porosity=r["porosity"],
                material_porosity=reports[k]["porosity"], contacts=_contacts(reports[k]),
                coordination=reports[k]["coordination"],
                mr_secant_Pa=r["resilient_modulus_Pa"],
                mr_slope_Pa=r.get("resilient_modulus_slope_Pa"),
                sigma_d_peak_Pa=r["deviator_at_peak_Pa"],
                dilation_onset_strain=r.get("dilation_onset_strain"),
                dilation_reached=r.get("dilation_reached"),
                finish_step=upto, test_steps=r["steps"],
                run_time_s=None, genesis_time_s=None, test_time_s=None,
                rebuilds_of_batch=rebuilds, result=r))
    t_all = time.time() - t0
    for row in rows:           # the batch's times (one program for all its members)
        row.update(run_time_s=t_all, genesis_time_s=t_gen, test_time_s=t_all - t_gen)
    out = dict(batch=batch.to_dict(), fingerprint=fingerprint, solo=False, members=rows,
               run_time_s=t_all, genesis_time_s=t_gen, test_time_s=t_all - t_gen,
               rebuilds=rebuilds, genesis_rebuilds=int(gsum.get("rebuilds", 0)),
               test_rebuilds=int(tri.counters()["rebuilds"]), done_at=tri.done_at,
               batch_end_step=tri._step, phases=tri.phase_log,
               warnings=list(warnings or []), forced_mismatch=list(forced))
    write_json(os.path.join(bdir, "summary.json"), out)
    return out


def run_ensemble(cfg: EnsembleConfig, out_dir, max_batch=None, progress=True, fresh=False,
                 force=False, check_memory=True, say=print, share=None):
    """The plan (printed), every batch one after another, then the tables, results.h5, the
    MR-porosity figure with the gain factor and summary.json. A finished batch (its
    summary.json) is read back when its fingerprint matches (a mismatch is refused unless
    force; fresh: every batch is run again from the start). share: (h, H) or 'auto' (see
    `parse_share`): only this process's members, whose folder `merge_ensemble` later
    combines with the other processes'."""
    import jax
    from jaxdem.io import fingerprint as fp
    from jaxdem.procedures.ensemble.table import write_outputs
    from jaxdem.procedures.triaxial import material_precision
    from jaxdem.simulate import free_compiled_if_crowded
    t0 = time.time()
    share = parse_share(share)
    batches, notes = make_plan(cfg, max_batch, check_memory, share)
    say(format_plan(cfg, batches, notes))
    os.makedirs(out_dir, exist_ok=True)
    results, forced, reused = [], {}, []
    x64 = bool(jax.config.jax_enable_x64)
    try:
        for b in batches:
            bdir = os.path.join(out_dir, "batches", str(b.index))
            done = os.path.join(bdir, "summary.json")
            if fresh and os.path.exists(bdir):
                shutil.rmtree(bdir)
            finished = fp.read_finished(done, batch_fingerprint(cfg, b),
                                        f"batch {b.index} in {bdir}", force,
                                        "run with --fresh to redo it, or --force to reuse it")
            if finished:
                saved, diffs = finished
                if diffs:
                    forced[b.index] = diffs
                results.append(saved)
                reused.append(b.index)
                if progress:
                    say(f"[batch {b.index}] done earlier: {done}")
                continue
            jax.config.update("jax_enable_x64", material_precision(b.material) == "float64")
            results.append(run_batch(cfg, b, bdir, progress, force))
            free_compiled_if_crowded()
    finally:
        jax.config.update("jax_enable_x64", x64)
    return write_outputs(cfg, out_dir, batches, results, dict(
        plan=[b.to_dict() for b in batches], plan_notes=list(notes), reused_batches=reused,
        forced_mismatch=forced, max_batch=max_batch, members_of=share, wall_s=time.time() - t0))


def merge_ensemble(cfg: EnsembleConfig, parts, out_dir):
    """Combine the folders of the processes of one ensemble (each run with its own
    `--members-of h/H`) into out_dir: the tables, results.h5, figure and summary.json of
    the whole ensemble, as one process would have written them (the batches renumbered in
    the order of `parts`). Every part must be finished, made by this config and code (each
    batch's fingerprint), and together they must hold every member exactly once."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.procedures.ensemble.table import write_outputs
    batches, results, dirs, seen = [], [], [], {}
    for part in parts:
        path = os.path.join(part, "summary.json")
        if not os.path.exists(path):
            raise V.ConfigError(f"--merge {part}: no summary.json (that process has not finished)")
        with open(path) as fh:
            plan = json.load(fh)["plan"]
        for d in plan:
            b = Batch(**dict(d, members=tuple(d["members"])))
            bdir = os.path.join(part, "batches", str(b.index))
            got = fp.read_finished(os.path.join(bdir, "summary.json"), batch_fingerprint(cfg, b),
                                   f"batch {b.index} in {bdir}", False,
                                   "merge only folders run with this config and code")
            if not got:
                raise V.ConfigError(f"--merge {part}: batch {b.index} has not finished ({bdir})")
            for i in b.members:
                if i in seen:
                    raise V.ConfigError(f"--merge: member {i} is in both {seen[i]} and {part}")
                seen[i] = part
            res = dict(got[0], members=[dict(r, batch=len(batches)) for r in got[0]["members"]])
            batches.append(dataclasses.replace(b, index=len(batches)))
            results.append(res)
            dirs.append(bdir)
    missing = sorted(set(range(len(cfg.members))) - set(seen))
    if missing:
        raise V.ConfigError(f"--merge: members {missing} are in none of the parts {list(parts)}")
    return write_outputs(cfg, out_dir, batches, results, dict(
        plan=[b.to_dict() for b in batches], merged_from=[os.path.abspath(p) for p in parts],
        reused_batches=[b.index for b in batches], forced_mismatch={}), batch_dirs=dirs)
