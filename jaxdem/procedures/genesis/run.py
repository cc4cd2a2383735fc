"""`run_genesis`: one material's genesis end to end (fresh or resumed from its checkpoint),
then its report, figures, summary.json and material.h5 in the output folder."""
from __future__ import annotations

import dataclasses
import os
import time

from jaxdem.procedures.genesis.config import MaterialConfig
from jaxdem.procedures.genesis.figures import write_figures
from jaxdem.procedures.genesis.phases import Genesis
from jaxdem.procedures.genesis.report import material_report
from jaxdem.procedures.genesis.specimen import member_system
from jaxdem.procedures.genesis.store import save_material


def run_genesis(cfg: MaterialConfig, out_dir=None, progress=True, checkpoint_every=None,
                resume=False, members=None, force=False, callbacks=None):
    """Genesis of one material: phases, then figures, summary.json and material.h5 in out_dir.

    With an out_dir the run keeps out_dir/checkpoint.h5 (written atomically at every phase
    change, every `checkpoint_every` steps and on Ctrl-C). resume: continue that checkpoint
    if there is one; it must come from the same config and code (force: continue anyway,
    the differences recorded in the summary as `forced_mismatch`). material.h5 is written
    last, atomically: its presence means the genesis finished; the checkpoint then goes."""
    t0 = time.time()
    ckpt = os.path.join(out_dir, "checkpoint.h5") if out_dir else None
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)
    if resume and ckpt and os.path.exists(ckpt):
        gen = Genesis.resume(ckpt, cfg, force=force, progress=progress, checkpoint=ckpt,
                             checkpoint_every=checkpoint_every)
        if progress:
            print(f"[{cfg.name}] resuming {ckpt} at step {gen.resumed_from}", flush=True)
    else:
        gen = Genesis(cfg, members, progress=progress, checkpoint=ckpt,
                      checkpoint_every=checkpoint_every)
    fail = os.path.join(out_dir, "failed_state.h5") if out_dir else None
    gen.run(fail_path=fail, callbacks=callbacks)     # callbacks: jaxdem.callbacks
    reports = [material_report(gen.scene, member_system(gen.sim.systems, k), gen.member_regions(k))
               for k in range(len(gen.members))]
    summary = dict(name=cfg.name, members=[dataclasses.asdict(m) for m in gen.members],
                   cloud=gen.info, deleted_grains=[int(v) for v in gen.deleted], phases=gen.phase_log,
                   run_time_s=time.time() - t0, earlier_run_time_s=gen.earlier_s,
                   resumed_from_step=gen.resumed_from, forced_mismatch=gen.forced,
                   **gen.counters(), precision=cfg.precision, fingerprint=gen.fingerprint(),
                   report=reports[0] if len(reports) == 1 else reports)
    if out_dir:
        from jaxdem.io.atomic import write_json
        summary["figures"] = write_figures(gen, out_dir)
        write_json(os.path.join(out_dir, "summary.json"), summary)
        save_material(os.path.join(out_dir, "material.h5"), gen, 0, summary=dict(
            porosity=reports[0]["porosity"], n_grains=reports[0]["n_grains"]))
        if ckpt and os.path.exists(ckpt):
            os.remove(ckpt)          # the material supersedes the checkpoint
    return summary, gen
