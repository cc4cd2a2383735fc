"""Running a triaxial config: the material (`scene_for_test`, `is_material_file`,
`material_precision`, `prepare_material`), the fingerprints (`case_fingerprint`,
`expected_fingerprint`), `run_triaxial` and `save_results`."""
from __future__ import annotations

import dataclasses
import json
import os
import time

import jax
import jax.numpy as jnp

from jaxdem import validation as V
from jaxdem.procedures import quasistatic as QS
from jaxdem.procedures.triaxial.analysis import analyse
from jaxdem.procedures.triaxial.config import TriaxialConfig, default_test_member
from jaxdem.procedures.triaxial.figures import write_figures
from jaxdem.procedures.triaxial.phases import Triaxial


def scene_for_test(scene, wet: bool):
    """The material's scene with the grain-grain hill law wet or dry (the suction branch is
    traced only when some member is wet)."""
    inter = list(scene.interactions)
    inter[0] = dataclasses.replace(inter[0], wet=bool(wet or inter[0].wet))
    return dataclasses.replace(scene, interactions=tuple(inter))


def is_material_file(path) -> bool:
    """A saved material (HDF5 content, whatever the file is called) rather than a material
    config (TOML). A file named like HDF5 (.h5, .hdf5) that is not HDF5 is a StateFileError,
    not a TOML to parse."""
    import h5py
    from jaxdem.io.hdf5 import StateFileError
    if os.path.isfile(path) and h5py.is_hdf5(path):
        return True
    if os.path.splitext(path)[1].lower() in (".h5", ".hdf5"):
        raise StateFileError(f"{path}: not an HDF5 file (a saved material is expected here)")
    return False


def material_precision(path) -> str:
    """'float32' or 'float64': the precision of a material config or of a saved material."""
    from jaxdem.procedures.genesis import load_material_config
    if is_material_file(path):
        from jaxdem.io.hdf5 import load_attrs
        raw = json.loads(load_attrs(path, "system", kind="material")["config_json"])
        return raw.get("material", raw).get("precision", "float64")
    return load_material_config(path).precision


def prepare_material(cfg: TriaxialConfig, mdir=None, progress=True, resume=False, remake=False,
                     force=False, callbacks=None):
    """(scene, system, material cfg, material summary): a saved material, or the genesis of
    a material config into the folder mdir. A material.h5 already there is reused when its
    fingerprint matches the config (a mismatch is refused, unless force), unless remake:
    then it is made again from the start."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.hdf5 import load_attrs
    from jaxdem.procedures.genesis import (load_material, load_material_config,
                                           material_fingerprint, run_genesis)
    path = cfg.material_path
    if is_material_file(path):
        scene, system, mcfg, _ = load_material(path)
        return scene, system, mcfg, dict(material=path, fingerprint=fp.read(load_attrs(path, "system")))
    mcfg = load_material_config(path)
    if mdir is None:
        raise V.ConfigError("prepare_material: a material config needs an output folder")
    mat = os.path.join(mdir, "material.h5")
    if os.path.exists(mat) and not remake:
        attrs = load_attrs(mat, "system", kind="material")
        forced = fp.require_same(fp.read(attrs), material_fingerprint(mcfg),
                                 f"the material {mat}", force)
        if progress:
            print(f"[{cfg.name}] using the material in {mdir}", flush=True)
        try:
            with open(os.path.join(mdir, "summary.json")) as fh:
                msum = json.load(fh)
        except (OSError, ValueError):
            msum = dict(material=mat, report=json.loads(attrs["summary"]))
        msum["forced_mismatch"] = forced
    else:
        msum, _ = run_genesis(mcfg, mdir, progress=progress, resume=resume and not remake,
                              checkpoint_every=20000, force=force, callbacks=callbacks)
    scene, system, mcfg, _ = load_material(mat, mcfg)
    return scene, system, mcfg, msum


def case_fingerprint(cfg: TriaxialConfig, members, material_summary) -> dict:
    """What defines a test's results: its loading, members and the material's fingerprint."""
    from jaxdem.io import fingerprint as fp
    mat = (material_summary.get("fingerprint") or {}).get("config", {"file": cfg.material_path})
    test = {k: v for k, v in dataclasses.asdict(cfg.test).items() if k != "n_lim"}  # as genesis
    return fp.make(dict(test=test, name=cfg.name,
                        members=[dataclasses.asdict(m) for m in members], material=mat))


def expected_fingerprint(cfg: TriaxialConfig, members=None) -> dict:
    """The fingerprint a finished run of `cfg` carries, computed without running it (a study
    compares it with a case's saved summary)."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.hdf5 import load_attrs
    from jaxdem.procedures.genesis import load_material_config, material_fingerprint
    members = [default_test_member(cfg.test)] if members is None else list(members)
    path = cfg.material_path
    mfp = (fp.read(load_attrs(path, "system", kind="material")) if is_material_file(path)
           else material_fingerprint(load_material_config(path)))
    return case_fingerprint(cfg, members, dict(fingerprint=mfp))


def run_triaxial(cfg: TriaxialConfig, out_dir, progress=True, resume=False, members=None,
                 checkpoint_every=20000, material_dir=None, remake_material=False, force=False,
                 callbacks=None):
    """Genesis (or a saved material), then the test: figures, results.h5 and summary.json
    in out_dir (summary.json last, atomically: its presence means the test finished). The
    genesis goes to material_dir (default out_dir/material), where a later test of the same
    material finds it (remake_material: made again all the same). Resumable: an
    interrupted run continues from out_dir/checkpoint.h5 (and the genesis from its own
    checkpoint), if both were made by the same config and code (force: anyway; the
    differences are recorded in the summary as `forced_mismatch`)."""
    from jaxdem.io import fingerprint as fp
    from jaxdem.io.atomic import write_json
    from jaxdem.io.hdf5 import load_attrs
    t0 = time.time()
    os.makedirs(out_dir, exist_ok=True)
    mdir = material_dir or os.path.join(out_dir, "material")
    QS.check_triaxial_config(cfg, members)       # refuse a non-quasi-static test before genesis
    scene, system, mcfg, msum = prepare_material(cfg, mdir, progress, resume, remake_material,
                                                 force, callbacks)
    t_material = time.time() - t0
    members = [default_test_member(cfg.test)] if members is None else list(members)
    qs_warnings = QS.check_triaxial(cfg.test, members, QS.grain_properties(system), progress and cfg.name)
    wet = any(m.suction > 0 for m in members)
    scene = scene_for_test(scene, wet)
    systems = jax.tree_util.tree_map(lambda a: jnp.stack([a] * len(members)), system)
    ckpt = os.path.join(out_dir, "checkpoint.h5")
    from jaxdem.procedures.genesis import material_regions
    regions = material_regions(mcfg, system.walls)    # the spheres the material was measured with
    tri = Triaxial(cfg.test, scene, systems, members, progress=progress, checkpoint=ckpt,
                   checkpoint_every=checkpoint_every, name=cfg.name, regions=regions)
    tri.fingerprint = case_fingerprint(cfg, members, msum)
    forced = list(msum.get("forced_mismatch") or [])
    if resume and os.path.exists(ckpt):
        forced += fp.require_same(fp.read(load_attrs(ckpt, "system", kind="triaxial-checkpoint")),
                                  tri.fingerprint, f"the checkpoint {ckpt}", force,
                                  "start over (drop --resume, or --fresh for a study) or pass "
                                  "--force to continue it anyway")
        tri.restore(ckpt)
        if progress:
            print(f"[{cfg.name}] resuming {ckpt} at step {tri.resumed_from}", flush=True)
    tri.run(fail_path=os.path.join(out_dir, "failed_state.h5"), callbacks=callbacks)
    rec, trace = tri.records(), tri.trace()
    results = [analyse(trace, rec, k) for k in range(len(members))]
    summary = dict(name=cfg.name, material=mcfg.name, test=dataclasses.asdict(cfg.test),
                   members=[dataclasses.asdict(m) for m in members],
                   conventions="strains and stresses compression positive; SI units",
                   result=results[0] if len(results) == 1 else results,
                   material_summary=msum.get("report", msum), phases=tri.phase_log,
                   run_time_s=time.time() - t0, material_time_s=t_material,
                   genesis_run_time_s=msum.get("run_time_s"),
                   unconverged_phases=tri._unconverged,
                   test_time_s=time.time() - t0 - t_material, earlier_test_time_s=tri.earlier_s,
                   resumed_from_step=tri.resumed_from, **tri.counters(),
                   precision=mcfg.precision, fingerprint=tri.fingerprint, forced_mismatch=forced)
    summary["warnings"] = qs_warnings            # quasi-static checks (jaxdem.procedures.quasistatic)
    summary["figures"] = write_figures(trace, results, cfg.name, out_dir)
    save_results(os.path.join(out_dir, "results.h5"), tri, summary)
    write_json(os.path.join(out_dir, "summary.json"), summary)
    if os.path.exists(ckpt):
        os.remove(ckpt)
    return summary, tri


def save_results(path, tri: Triaxial, summary):
    """The per-step trace and the records (tension positive, (rows, members, ...)), the
    final state and the summary."""
    from jaxdem.io.atomic import atomic_path
    from jaxdem.io.hdf5 import save_records, save_tree
    with atomic_path(path) as tmp:
        save_tree(tmp, tri.sim.systems, "system", mode="w",
                  attrs=dict(kind="triaxial-results", summary=summary, scene=repr(tri.scene),
                             conventions="tension positive; SI"))
        save_records(tmp, tri.records())
        save_records(tmp, tri.trace(), group="trace")
