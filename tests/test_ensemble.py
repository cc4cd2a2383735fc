"""`jaxdem ensemble`: the config (every bad value names its dotted field), the plan (grid /
no grid, grain counts, --max-batch, the memory checks of jaxdem.parallel), resume and the
solo fallback (decisions only, with stand-ins), and, in the validation tier, a small
batched run (one row per member, every column) and the early-finish policy: members of one
batch that finish at very different steps each equal the same member run alone.

The specimens are configs/ensembles/small_material.toml (about 50 grains, the small
material of test_genesis.py) under configs/ensembles/small_test.toml.
"""
import dataclasses
import json
import os
import sys
import types

import h5py
import numpy as np
import pytest

from jaxdem import validation as V
from jaxdem.procedures import ensemble as E
from jaxdem.procedures.ensemble import run as ER

HERE = os.path.join(os.path.dirname(__file__), "..", "configs", "ensembles")
FIG47 = os.path.join(HERE, "fig47_small.toml")


def _write(tmp_path, body, head=None, name="ens.toml"):
    head = head if head is not None else (
        f'[ensemble]\nname = "t"\nmaterial = "{HERE}/small_material.toml"\n'
        f'grid_material = "{HERE}/small_grid_material.toml"\ntest = "{HERE}/small_test.toml"\n')
    p = tmp_path / name
    p.write_text(head + body)
    return str(p)


# -- the config --------------------------------------------------------------------------------

@pytest.mark.parametrize("body, field, says", [
    ("[ensemble.vary]\nfric_ca = [0.0, -0.1]\n", "ensemble.vary.fric_ca[1]", "[0.0, inf)"),
    ("[ensemble.vary]\ncycle_strain = [0.5]\n", "ensemble.vary.cycle_strain[0]", "(0.0, 0.2]"),
    ("[ensemble.vary]\nstrain_rate = [0.0]\n", "ensemble.vary.strain_rate[0]", "(0.0, inf)"),
    ("[ensemble.vary]\nseed = [1.5]\n", "ensemble.vary.seed[0]", "integer"),
    ("[ensemble.vary]\nseed = [-1]\n", "ensemble.vary.seed[0]", "[0, inf)"),
    ("[ensemble.vary]\nsucton = [1.0]\n", "ensemble.vary.sucton", "did you mean 'suction'"),
    ("[ensemble.vary]\ngrid = [1]\n", "ensemble.vary.grid[0]", "true or false"),
    ("[[ensemble.members]]\nfric_ca = 0.1\n[[ensemble.members]]\npressure = 0.0\n",
     "ensemble.members[1].pressure", "(0.0, inf)"),
    ("[[ensemble.members]]\nconfinement = -1.0\n", "ensemble.members[0].confinement", "(0.0, inf)"),
    ("[[ensemble.members]]\nsuction = -5.0\n", "ensemble.members[0].suction", "[0.0, inf)"),
    ("[ensemble.vary]\nfric_ca = [0.1]\n[[ensemble.members]]\nfric_ca = 0.1\n",
     "ensemble.vary", "not both"),
    ("[ensemble.vary]\nfric_ca = []\n", "ensemble.vary.fric_ca", "one or more"),
])
def test_bad_values_name_the_field_and_range(tmp_path, body, field, says):
    with pytest.raises(V.ConfigError) as exc:
        E.load_ensemble_config(_write(tmp_path, body))
    msg = str(exc.value)
    assert field in msg and says in msg, msg


def test_every_problem_at_once_and_missing_files(tmp_path):
    head = '[ensemble]\nmaterial = "nowhere.toml"\ntarget_porosity = 1.5\n'
    with pytest.raises(V.ConfigError) as exc:
        E.load_ensemble_config(_write(tmp_path, "[ensemble.vary]\ngrid = [true]\n", head=head))
    msg = str(exc.value)
    for part in ("ensemble.test is required", "ensemble.material:", "does not exist",
                 "ensemble.target_porosity must lie in (0.0, 1.0)"):
        assert part in msg, msg


def test_a_grid_member_needs_a_grid_material(tmp_path):
    head = (f'[ensemble]\nmaterial = "{HERE}/small_material.toml"\n'
            f'test = "{HERE}/small_test.toml"\n')
    with pytest.raises(V.ConfigError, match=r"ensemble.vary.grid\[1\].*ensemble.grid_material"):
        E.load_ensemble_config(_write(tmp_path, "[ensemble.vary]\ngrid = [false, true]\n", head=head))


def test_unset_inputs_take_the_base_configs_values(tmp_path):
    cfg = E.load_ensemble_config(_write(tmp_path, "[[ensemble.members]]\ncycle_strain = 0.002\n"
                                                  "[[ensemble.members]]\ngrid = true\nseed = 7\n"))
    a, b = cfg.members
    assert (a.seed, a.fric_ca, a.pressure, a.grid) == (1, 0.0, 2e5, False)
    assert (a.confinement, a.strain_rate, a.cycle_strain) == (2e5, 2.0, 0.002)
    assert (b.seed, b.grid, b.cycle_strain) == (7, True, 5e-3)


def test_cli_config_error_exits_2(tmp_path, capsys):
    from jaxdem.cli import main
    bad = _write(tmp_path, "[ensemble.vary]\nfric_ca = [-1.0]\n")
    assert main(["ensemble", bad, "--out", str(tmp_path / "o")]) == 2
    assert "ensemble.vary.fric_ca[0]" in capsys.readouterr().err
    assert main(["ensemble", FIG47, "--out", str(tmp_path / "o"), "--max-batch", "0"]) == 2
    assert "--max-batch" in capsys.readouterr().err


# -- the plan ----------------------------------------------------------------------------------

def test_plan_splits_grid_from_no_grid_and_by_max_batch():
    cfg = E.load_ensemble_config(FIG47)
    batches, _ = E.make_plan(cfg, check_memory=False)
    assert [b.grid for b in batches] == [False, True]
    assert [b.members for b in batches] == [(0, 2, 4), (1, 3, 5)]
    assert all("another static structure" in b.reason for b in batches)
    two, _ = E.make_plan(cfg, 2, check_memory=False)
    assert [b.members for b in two] == [(0, 2), (4,), (1, 3), (5,)]
    assert "--max-batch 2: chunk 2 of 2" in two[1].reason
    one, _ = E.make_plan(cfg, 1, check_memory=False)
    assert len(one) == 6 and [b.index for b in one] == list(range(6))
    text = E.format_plan(cfg, two)
    assert "4 batches" in text and "batch 3: 1 member [5]" in text


def test_plan_splits_by_grain_count(tmp_path):
    """With exclusion = 'drop' (and a grid) seeds can give different grain counts: a static
    shape, so another batch."""
    mat = open(os.path.join(HERE, "small_grid_material.toml")).read().replace(
        'exclusion = "resample"', 'exclusion = "drop"').replace(
        'config = "small_grid.toml"', f'config = "{HERE}/small_grid.toml"')
    (tmp_path / "drop.toml").write_text(mat)
    head = (f'[ensemble]\nmaterial = "{HERE}/small_material.toml"\n'
            f'grid_material = "{tmp_path}/drop.toml"\ntest = "{HERE}/small_test.toml"\n')
    cfg = E.load_ensemble_config(_write(tmp_path, "[ensemble.vary]\nseed = [1, 2, 3, 4, 5, 6]\n"
                                                  "grid = [true]\n", head=head))
    from jaxdem.procedures.ensemble.plan import grain_counts
    counts = grain_counts(cfg.grid_material, range(1, 7))
    batches, _ = E.make_plan(cfg, check_memory=False)
    assert len(batches) == len(set(counts.values()))
    for b in batches:
        assert {counts[cfg.members[i].seed] for i in b.members} == {b.n_grains}
    if len(batches) > 1:
        assert "another grain count" in batches[1].reason


class _StandInParallel(types.ModuleType):
    """A stand-in for jaxdem.parallel (tests only): a device that
    holds `fits` members of any batch."""

    def __init__(self, fits):
        super().__init__("jaxdem.parallel")
        self.fits, self.calls = fits, []

    def largest_batch(self, n_bodies, pair_slots, n_bonds, dtype, n_walls=0, available=None,
                      reserve=0.8):
        self.calls.append(("largest", n_bodies, pair_slots, n_bonds, dtype, n_walls))
        return self.fits

    def check_batch_fits(self, n_bodies, pair_slots, n_bonds, dtype, batch, n_walls=0, where=""):
        self.calls.append(("check", n_bodies, n_bonds, batch, where))
        if batch > self.fits:
            raise V.ConfigError(f"{where}: a batch of {batch} does not fit; the largest that "
                                f"fits is {self.fits}")


def test_max_batch_auto_and_the_default_memory_check(monkeypatch):
    cfg = E.load_ensemble_config(FIG47)
    par = _StandInParallel(2)
    monkeypatch.setitem(sys.modules, "jaxdem.parallel", par)
    import jaxdem
    monkeypatch.setattr(jaxdem, "parallel", par, raising=False)
    batches, notes = E.make_plan(cfg, "auto")
    assert [b.members for b in batches] == [(0, 2), (4,), (1, 3), (5,)]
    assert any("largest batch that fits the device: 2" in n for n in notes)
    grid_call = [c for c in par.calls if c[0] == "largest"][1]
    assert grid_call[3] > 0 and grid_call[5] == 6          # the grid's bonds, a box's 6 walls
    with pytest.raises(V.ConfigError, match="largest that fits is 2"):
        E.make_plan(cfg)                                   # default: checked before launch
    par.fits = 3
    batches, notes = E.make_plan(cfg)
    assert len(batches) == 2 and any("fits the device memory" in n for n in notes)


def test_parse_max_batch():
    assert E.parse_max_batch(None) is None and E.parse_max_batch("auto") == "auto"
    assert E.parse_max_batch("3") == 3
    for bad in ("0", "x", "-2"):
        with pytest.raises(V.ConfigError, match="--max-batch"):
            E.parse_max_batch(bad)


# -- resume and the solo fallback (stand-ins: decisions only) ----------------------------------

def _stand_in_batch(cfg, b, bdir):
    """A finished batch as run_batch leaves it: summary.json (right fingerprint) and
    members.h5."""
    os.makedirs(bdir, exist_ok=True)
    rows = []
    with h5py.File(os.path.join(bdir, "members.h5"), "w") as f:
        for j, i in enumerate(b.members):
            f.create_group(f"{j}/trace").create_dataset("step", data=np.arange(3)[:, None])
            f.create_group(f"{j}/history").create_dataset("step", data=np.arange(2)[:, None])
            s = cfg.members[i]
            rows.append(dict({c: 1.0 for c in E.COLUMNS}, member=i, batch=b.index,
                             batch_size=len(b.members), solo=False, contacts=10,
                             **dataclasses.asdict(s), porosity=0.38 + 0.01 * j,
                             mr_secant_Pa=1e8 * (1 + j), result={"porosity": 0.38}))
    summary = dict(batch=b.to_dict(), fingerprint=E.batch_fingerprint(cfg, b), solo=False,
                   members=rows, run_time_s=1.0, genesis_time_s=0.5, test_time_s=0.5, rebuilds=3)
    with open(os.path.join(bdir, "summary.json"), "w") as fh:
        json.dump(summary, fh)
    return summary


def test_resume_reads_a_finished_batch_back_without_running(tmp_path, monkeypatch):
    cfg = E.load_ensemble_config(_write(tmp_path, "[ensemble.vary]\nfric_ca = [0.0, 0.2]\n"))
    out = tmp_path / "out"
    (b,), _ = E.make_plan(cfg, check_memory=False)
    _stand_in_batch(cfg, b, str(out / "batches" / "0"))

    def never(*a, **k):
        raise AssertionError("a finished batch was run again")
    monkeypatch.setattr(ER, "run_batch", never)
    s = E.run_ensemble(cfg, str(out), check_memory=False, progress=False, say=lambda t: None)
    assert s["reused_batches"] == [0] and len(s["members"]) == 2
    assert [r["member"] for r in s["members"]] == [0, 1]
    with h5py.File(out / "results.h5") as f:
        assert sorted(f) == ["member_000", "member_001"]
        assert f["member_001"].attrs["fric_ca"] == 0.2
    lines = (out / "members.csv").read_text().splitlines()
    assert lines[0].split(",") == list(E.COLUMNS) and len(lines) == 3
    assert os.path.exists(out / "mr_porosity.png")
    # another config: refused, naming the field; --force reuses it and records why
    with open(out / "batches" / "0" / "summary.json") as fh:
        saved = json.load(fh)
    saved["fingerprint"]["config"]["test"]["confinement"] = 1.0
    with open(out / "batches" / "0" / "summary.json", "w") as fh:
        json.dump(saved, fh)
    from jaxdem.io.fingerprint import MismatchError
    with pytest.raises(MismatchError, match="config.test.confinement"):
        E.run_ensemble(cfg, str(out), check_memory=False, progress=False, say=lambda t: None)
    s = E.run_ensemble(cfg, str(out), check_memory=False, progress=False, force=True,
                       say=lambda t: None)
    assert "config.test.confinement" in s["forced_mismatch"][0][0]
    with open(out / "summary.json") as fh:
        assert "config.test.confinement" in json.load(fh)["forced_mismatch"]["0"][0]


def test_expelled_grains_rerun_the_batch_one_by_one(tmp_path, monkeypatch, capsys):
    """The batched genesis' GenesisError for expelled grains: the members run one by one
    (solo_<j>/), marked solo, and a rerun goes straight to them."""
    from jaxdem.procedures.genesis import GenesisError
    cfg = E.load_ensemble_config(_write(tmp_path, "[ensemble.vary]\nfric_ca = [0.0, 0.2]\n"))
    (b,), _ = E.make_plan(cfg, check_memory=False)
    seen = []

    def genesis(mcfg, members, gdir, progress, force):
        seen.append((len(members), gdir))
        if len(members) > 1:
            raise GenesisError("calm phase expelled [1, 2] grains from the ensemble members; ...")
        raise KeyboardInterrupt("solo genesis reached")
    monkeypatch.setattr(ER, "_genesis", genesis)
    bdir = str(tmp_path / "b")
    with pytest.raises(KeyboardInterrupt, match="solo genesis"):
        ER.run_batch(cfg, b, bdir, progress=False)
    assert seen[0][0] == 2 and seen[1] == (1, os.path.join(bdir, "solo_0", "genesis"))
    assert "one by one" in capsys.readouterr().out
    assert os.path.exists(os.path.join(bdir, "solo.json"))
    seen.clear()
    with pytest.raises(KeyboardInterrupt):
        ER.run_batch(cfg, b, bdir, progress=False)
    assert seen == [(1, os.path.join(bdir, "solo_0", "genesis"))]   # no batched try again

    def other(mcfg, members, gdir, progress, force):
        raise GenesisError("genesis phase 'calm' did not converge within n_lim")
    monkeypatch.setattr(ER, "_genesis", other)
    with pytest.raises(GenesisError, match="did not converge"):   # not a reason to go solo
        ER.run_batch(cfg, b, str(tmp_path / "c"), progress=False)


# -- a small batched run (validation tier) ------------------------------------------------------

# two members of one material whose test ends ~5x apart in steps (cycle strain 0.2 % vs 1 %)
EARLY = ("[[ensemble.members]]\ncycle_strain = 0.002\n"
         "[[ensemble.members]]\ncycle_strain = 0.01\n")


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    import time
    tmp = tmp_path_factory.mktemp("ensemble")
    cfg = E.load_ensemble_config(_write(tmp, EARLY))
    t0 = time.time()
    s = E.run_ensemble(cfg, str(tmp / "out"), progress=False, say=lambda t: None)
    return cfg, s, str(tmp / "out"), time.time() - t0


@pytest.mark.validation
def test_a_batched_run_gives_one_row_per_member_with_every_column(small_run):
    cfg, s, out, wall = small_run
    assert len(s["batches"]) == 1 and not s["batches"][0]["solo"]
    with open(os.path.join(out, "members.json")) as fh:
        rows = json.load(fh)
    assert [r["member"] for r in rows] == [0, 1]
    for r in rows:
        assert set(r) == set(E.COLUMNS)
        for c in E.COLUMNS:
            assert r[c] is not None or c == "dilation_onset_strain", (c, r)
        assert 0.2 < r["porosity"] < 0.6 and r["contacts"] > 0 and r["mr_secant_Pa"] > 0
        assert r["rebuilds_of_batch"] > 0 and r["run_time_s"] > 0
    assert rows[0]["cycle_strain"] == 0.002 and rows[1]["cycle_strain"] == 0.01
    lines = open(os.path.join(out, "members.csv")).read().splitlines()
    assert len(lines) == 3
    with h5py.File(os.path.join(out, "results.h5")) as f:
        assert sorted(f) == ["member_000", "member_001"]
        for k in f:
            assert "trace" in f[k] and "history" in f[k] and "cycle_strain" in f[k].attrs
    assert os.path.getsize(os.path.join(out, "mr_porosity.png")) > 1000
    assert "unavailable" in s["gain_factor"]           # no grid members here
    print(f"\nsmall batched ensemble (2 members, genesis + test): {wall:.0f} s")


@pytest.mark.validation
def test_resume_reads_the_finished_run_back(small_run, monkeypatch):
    cfg, s, out, _ = small_run

    def never(*a, **k):
        raise AssertionError("a finished batch was run again")
    monkeypatch.setattr(ER, "run_batch", never)
    again = E.run_ensemble(cfg, out, progress=False, say=lambda t: None)
    assert again["reused_batches"] == [0]
    assert again["members"] == s["members"]


@pytest.mark.validation
def test_members_finishing_early_equal_the_same_member_run_alone(small_run):
    """The early-finish policy: in one batch member 0 (0.2 % cycle) finishes ~5x earlier
    than member 1 (1 %); the batch keeps stepping it until member 1 ends, and its result is
    cut at the check where it finished. Each member run alone (a Triaxial of one, from its
    own saved material) gives the same result: the same finish step and the results to
    1e-9 relative (measured on this CPU: 0, bit-identical, for all six quantities; the
    vmapped step against the plain step of one specimen and the batch's shared list
    rebuilds could differ in round-off, hence the 1e-9). Without the cut the early member's
    `steps` would be the batch's end, so the test fails."""
    import jax
    import jax.numpy as jnp
    from jaxdem.procedures import genesis as G
    from jaxdem.procedures import triaxial as T
    cfg, s, out, _ = small_run
    done = s["batches"][0]["done_at"]
    loading = [s["results"][str(k)]["loading_steps"] for k in range(2)]
    assert loading[1] > 3 * loading[0]                 # very different finishing steps
    assert done[0] < done[1] == s["batches"][0]["batch_end_step"]
    test = T.load_triaxial_config(cfg.test).test
    worst = {}
    for k, spec in enumerate(cfg.members):
        path = os.path.join(out, "batches", "0", "genesis", f"material_{k}.h5")
        scene, system, mcfg, _ = G.load_material(path)
        systems = jax.tree_util.tree_map(lambda a: a[None], system)
        tri = T.Triaxial(test, T.scene_for_test(scene, False), systems, [spec.test()],
                         progress=False, regions=G.material_regions(mcfg, system.walls))
        tri.run()
        alone = T.analyse(tri.trace(), tri.records(), 0)
        batch = s["results"][str(k)]
        assert alone["steps"] == batch["steps"] == done[k]
        for key in ("porosity", "resilient_modulus_Pa", "resilient_modulus_slope_Pa",
                    "deviator_at_peak_Pa", "peak_axial_strain", "volumetric_strain_at_peak"):
            a, b = alone[key], batch[key]
            worst[key] = max(worst.get(key, 0.0), abs(a - b) / max(abs(a), 1e-300))
    print("\nearly-finish: largest relative difference batch vs alone:", worst)
    assert max(worst.values()) < 1e-9, worst


def test_the_plan_with_jaxdem_parallel_itself():
    """With the real jaxdem.parallel (where it is there): the small batches fit, and auto
    keeps one batch per material."""
    pytest.importorskip("jaxdem.parallel")
    cfg = E.load_ensemble_config(FIG47)
    batches, notes = E.make_plan(cfg)
    assert len(batches) == 2 and sum("fits the device memory" in n for n in notes) == 2
    batches, notes = E.make_plan(cfg, "auto")
    assert [b.members for b in batches] == [(0, 2, 4), (1, 3, 5)]


def test_gain_factor_at_the_target_or_the_middle_with_its_uncertainty():
    """gain(): at target_porosity inside the common range, else its middle; the ratio's
    standard error from the fits' residuals (None, with the reason, for 2-point sets)."""
    def rows(grid, n, mr):
        return [dict(grid=grid, porosity=a, mr_secant_Pa=b) for a, b in zip(n, mr)]
    ng = rows(False, [0.38, 0.40, 0.42], [2.0e8, 1.6e8, 1.25e8])
    g = rows(True, [0.37, 0.39, 0.41], [3.1e8, 2.4e8, 2.05e8])
    mid = E.gain(ng + g)
    assert mid["at"] == pytest.approx(0.395) and mid["at_from"].startswith("middle")
    at = E.gain(ng + g, target=0.40)
    assert at["at"] == 0.40 and at["at_from"] == "target_porosity"
    assert at["ratio"] == pytest.approx(at["mr_grid"] / at["mr_nogrid"])
    assert 0 < at["ratio_stderr"] < at["ratio"]
    out = E.gain(ng + g, target=0.30)
    assert "outside" in out["at_from"] and out["at"] == pytest.approx(0.395)
    two = E.gain(ng[:2] + g[:2])
    assert two["ratio_stderr"] is None and "exactly" in two["ratio_stderr_unavailable"]
    apart = E.gain(ng + rows(True, [0.45, 0.46], [1e8, 0.9e8]))
    assert apart["extrapolated"] and "no common porosity range" in apart["at_from"]
    assert "unavailable" in E.gain(ng)


@pytest.mark.validation
def test_an_interrupted_batch_continues_from_its_saved_materials(small_run, monkeypatch, tmp_path):
    """A batch whose genesis finished but whose test did not (its summary.json absent) reads
    its materials back (no genesis again) and gives the same results (bit-exact)."""
    import shutil
    cfg, s, out, _ = small_run
    copy = str(tmp_path / "out")
    shutil.copytree(out, copy)
    os.remove(os.path.join(copy, "batches", "0", "summary.json"))
    os.remove(os.path.join(copy, "batches", "0", "members.h5"))
    from jaxdem.procedures import genesis as G

    def never(*a, **k):
        raise AssertionError("the genesis was run again")
    monkeypatch.setattr(G, "run_genesis", never)
    again = E.run_ensemble(cfg, copy, progress=False, say=lambda t: None)
    assert again["reused_batches"] == []
    for k in ("0", "1"):
        assert again["results"][k] == s["results"][k]


def test_shipped_ensemble_configs_load():
    """Every ensemble TOML in configs/ensembles loads with its materials and test (the full
    memo Fig. 47 one: 6 frictions x 2 seeds x grid / no grid = 24 members)."""
    import glob
    import tomllib
    from jaxdem.procedures.ensemble import load_ensemble_config
    root = os.path.join(os.path.dirname(__file__), "..", "configs", "ensembles")
    found = {}
    for path in sorted(glob.glob(os.path.join(root, "*.toml"))):
        with open(path, "rb") as fh:
            if "ensemble" in tomllib.load(fh):
                found[os.path.basename(path)] = len(load_ensemble_config(path).members)
    assert found.get("fig47.toml") == 24 and "fig47_small.toml" in found, found
