"""Nothing lost, nothing silently wrong: atomic outputs and checkpoints, resumes that check
what they resume, every failure reported with its exit code.

Exit codes (jaxdem.cli): 0 done, 2 bad input, 3 not converged (state saved), 4 unstable
(state saved), 5 an output could not be written, 130 interrupted (resumable).

The material is the small genesis of test_genesis.py (about 50 grains, seconds to make).
"""
import errno
import json
import os
import signal
import subprocess
import sys

import h5py
import jax
import numpy as np
import pytest

from jaxdem.cli import main
from jaxdem.io import fingerprint as fp
from jaxdem.io.atomic import atomic_path
from jaxdem.io.hdf5 import StateFileError, load_tree, save_tree
from jaxdem.procedures import genesis as G
from jaxdem.procedures import triaxial as T
from jaxdem.simulate import InstabilityError

from helpers import stand_in_case
from test_genesis import SMALL_TOML, small_config

ROOT = os.path.join(os.path.dirname(__file__), "..")

# the small test of test_triaxial.py, as a case config
CASE_TOML = """
[triaxial]
name = "{name}"
material = "{material}"
[triaxial.test]
confinement = {pc}
strain_rate = 2.0
cycle_strain = 5.0e-3
seat_aratio = 1.0e-4
record_every = 25
check_every = 250
"""


def _datasets(path):
    """{name: array} of every dataset in an HDF5 file."""
    out = {}
    with h5py.File(path, "r") as f:
        f.visititems(lambda k, d: out.__setitem__(k, d[()]) if isinstance(d, h5py.Dataset) else None)
    return out


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    """The small material, made by a genesis that is interrupted (Ctrl-C) right after its
    summary.json is written, before material.h5, and then resumed: the end-of-genesis case."""
    root = tmp_path_factory.mktemp("made")
    cfg_path = root / "small.toml"
    cfg_path.write_text(SMALL_TOML)
    cfg = G.load_material_config(str(cfg_path))
    out = root / "material"
    from jaxdem.procedures.genesis import run as GR      # run_genesis looks save_material up there
    real = GR.save_material

    def interrupted(*a, **k):
        raise KeyboardInterrupt
    GR.save_material = interrupted
    try:
        with pytest.raises(KeyboardInterrupt):
            G.run_genesis(cfg, str(out), progress=False)
    finally:
        GR.save_material = real
    assert (out / "summary.json").exists() and not (out / "material.h5").exists()
    assert (out / "checkpoint.h5").exists()      # the finished phases' checkpoint
    summary, _ = G.run_genesis(cfg, str(out), progress=False, resume=True)
    assert summary["resumed_from_step"] > 0
    assert (out / "material.h5").exists() and not (out / "checkpoint.h5").exists()
    return dict(root=root, toml=str(cfg_path), dir=out, material=str(out / "material.h5"),
                summary=summary)


# -- atomic checkpoints ---------------------------------------------------------------------

@pytest.mark.validation
def test_a_failed_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    """A checkpoint write that fails half-way (here: the disk fills while the records are
    written) leaves the previous checkpoint whole and loadable, and no partial file; saving
    again does not grow the file; a leftover corrupt checkpoint neither breaks a fresh run's
    first save nor is silently resumed (a clear error naming the file)."""
    ckpt = str(tmp_path / "checkpoint.h5")
    gen = G.Genesis(small_config(), progress=False)       # saved by hand below
    gen.run(max_steps=250)
    gen.save(ckpt)
    size = os.path.getsize(ckpt)
    before = _datasets(ckpt)
    gen.save(ckpt)
    assert os.path.getsize(ckpt) == size          # rewritten whole, not appended to

    import jaxdem.io.hdf5 as H

    def full_disk(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    gen.run(max_steps=250)
    monkeypatch.setattr(H, "save_records", full_disk)
    with pytest.raises(OSError, match="No space"):
        gen.save(ckpt)
    monkeypatch.undo()
    after = _datasets(ckpt)
    assert before.keys() == after.keys()
    assert all(np.array_equal(before[k], after[k]) for k in before)
    assert [p.name for p in tmp_path.iterdir()] == ["checkpoint.h5"]      # no partial file
    back = G.Genesis.resume(ckpt, small_config(), progress=False)
    assert int(back.sim.systems.step[0]) == 250

    with open(ckpt, "wb") as fh:                  # a corrupt leftover
        fh.write(b"\x89HDF\r\n\x1a\n" + b"\0" * 100)
    with pytest.raises(StateFileError, match="checkpoint.h5"):
        G.Genesis.resume(ckpt, small_config(), progress=False)
    gen.save(ckpt)                                # a fresh run's save replaces it
    assert int(G.Genesis.resume(ckpt, small_config(), progress=False).sim.systems.step[0]) == 500


def test_atomic_path_removes_the_partial_file_and_keeps_the_old_one(tmp_path):
    p = tmp_path / "a.json"
    p.write_text("old")
    with pytest.raises(RuntimeError):
        with atomic_path(str(p)) as tmp:
            open(tmp, "w").write("half")
            raise RuntimeError("killed")
    assert p.read_text() == "old" and os.listdir(tmp_path) == ["a.json"]


def test_load_tree_refuses_another_precision_or_layout(tmp_path):
    p = str(tmp_path / "t.h5")
    save_tree(p, {"x": np.zeros((3, 2), np.float32)}, "system", mode="w")
    with pytest.raises(StateFileError, match="float32"):
        load_tree(p, {"x": np.zeros((3, 2), np.float64)}, "system")
    with pytest.raises(StateFileError, match="the template has 2"):
        load_tree(p, {"x": np.zeros(2), "y": np.zeros(2)}, "system")
    with pytest.raises(StateFileError, match="no 'state' group"):
        load_tree(p, {"x": np.zeros(2)}, "state")


# -- interruptions and resumes --------------------------------------------------------------

@pytest.mark.validation
def test_ctrl_c_during_genesis_saves_and_resumes_to_the_same_material(made, tmp_path):
    """`jaxdem genesis` in its own process, Ctrl-C during the calm phase: exit 130, a
    checkpoint and a message naming --resume. A resume with an edited config is refused
    (exit 2, the field named); the right one (here in this process) ends in a material equal
    in every dataset to the one made above, with the whole run's rebuild count."""
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    proc = subprocess.Popen([sys.executable, "-m", "jaxdem.cli", "genesis", made["toml"],
                             "--out", str(out), "--checkpoint-every", "1000"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    try:
        for line in proc.stderr:                  # the first progress line: the loop runs
            if "small calm:" in line:
                proc.send_signal(signal.SIGINT)
                break
        _, err = proc.communicate(timeout=600)
    finally:
        proc.kill()
    assert proc.returncode == 130, err
    assert "interrupted at step" in err and "--resume" in err
    assert (out / "checkpoint.h5").exists() and not (out / "material.h5").exists()

    edited = tmp_path / "edited.toml"
    edited.write_text(SMALL_TOML.replace("pressure = 2.0e5", "pressure = 2.5e5"))
    assert main(["genesis", str(edited), "--out", str(out), "--resume"]) == 2
    assert (out / "checkpoint.h5").exists()
    assert main(["genesis", made["toml"], "--out", str(out), "--resume"]) == 0
    a, b = _datasets(made["material"]), _datasets(str(out / "material.h5"))
    assert a.keys() == b.keys()
    assert all(np.array_equal(a[k], b[k]) for k in a), [k for k in a if not np.array_equal(a[k], b[k])]
    s = json.loads((out / "summary.json").read_text())
    assert s["resumed_from_step"] > 0
    assert s["rebuilds"] == made["summary"]["rebuilds"]
    assert s["reallocations"] == made["summary"]["reallocations"]


def test_an_edited_config_is_named_when_resume_refuses_it(made, tmp_path, capsys):
    """The refusal names each field that differs, with both values; --force continues and
    records the differences."""
    saved = G.material_fingerprint(G.load_material_config(made["toml"]))
    cfg = G.with_packing(G.load_material_config(made["toml"]), pressure=2.5e5, seed=4)
    now = G.material_fingerprint(cfg)
    with pytest.raises(fp.MismatchError) as exc:
        fp.require_same(saved, now, "the checkpoint X")
    msg = str(exc.value)
    assert "config.material.packing.pressure: saved 200000.0, now 250000.0" in msg
    assert "config.material.packing.seed" in msg and "config.members" in msg
    assert "--force" in msg
    assert fp.require_same(saved, now, "x", force=True) == exc.value.differences
    other_code = dict(saved, code=dict(saved["code"], source_sha256="0" * 64))
    assert fp.compare(other_code, saved) == [
        f"code.source_sha256: saved {'0' * 64!r}, now {saved['code']['source_sha256']!r}"]


@pytest.mark.validation
def test_a_study_refuses_a_case_edited_after_it_ran(made, tmp_path, capsys):
    """A finished study rerun after editing a case's confinement is refused with the field
    named (not printed as if it were the case that ran); --force reuses it and records that;
    the untouched case is still read back."""
    for name, pc in (("a", "2.0e5"), ("b", "2.5e5")):
        (tmp_path / f"{name}.toml").write_text(CASE_TOML.format(name=name, pc=pc,
                                                                material=made["material"]))
    study = tmp_path / "study.toml"
    study.write_text('[study]\nname = "small"\ncases = ["a.toml", "b.toml"]\n')
    out = tmp_path / "out"
    assert main(["study", str(study), "--out", str(out)]) == 0
    capsys.readouterr()
    (tmp_path / "a.toml").write_text(CASE_TOML.format(name="a", pc="1.5e5", material=made["material"]))
    assert main(["study", str(study), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert "case a" in err and "config.test.confinement: saved 200000.0, now 150000.0" in err
    assert main(["study", str(study), "--out", str(out), "--force"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert list(s["forced_mismatch"]) == ["a"]
    assert capsys.readouterr().out.count("done earlier") == 2


def test_a_saved_material_made_by_another_config_is_not_reused(made, tmp_path):
    """A material folder whose material.h5 came from another config is refused by the test
    that would reuse it (the field named), unless forced."""
    import shutil
    mdir = tmp_path / "m"
    shutil.copytree(made["dir"], mdir)
    edited = tmp_path / "edited.toml"
    edited.write_text(SMALL_TOML.replace("fric = 0.4", "fric = 0.5"))
    case = T.TriaxialConfig("c", str(edited), T.TestConfig())
    with pytest.raises(fp.MismatchError, match="config.material.grains.fric"):
        T.prepare_material(case, str(mdir), progress=False)
    *_, msum = T.prepare_material(case, str(mdir), progress=False, force=True)
    assert any("grains.fric" in d for d in msum["forced_mismatch"])


def test_an_instability_exits_4_with_the_failed_state_saved(tmp_path, monkeypatch, capsys):
    """A body that goes unstable: exit 4, failed_state.h5 next to the last good checkpoint,
    and a message naming both."""
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    calls = []
    real = G.Genesis._advance

    def unstable(self, n):
        calls.append(n)
        if len(calls) == 3:
            real(self, n)
            raise InstabilityError("non-finite force", 1, int(self.sim.systems.step[0]), 7, None)
        real(self, n)
    monkeypatch.setattr(G.Genesis, "_advance", unstable)
    out = tmp_path / "out"
    assert main(["genesis", str(cfg), "--out", str(out)]) == 4
    err = capsys.readouterr().err
    assert "unstable" in err and "failed_state.h5" in err
    assert (out / "failed_state.h5").exists()
    with h5py.File(out / "failed_state.h5", "r") as f:
        assert f["system"].attrs["kind"] == "genesis-checkpoint"


# -- bad command lines and input files ------------------------------------------------------

@pytest.mark.parametrize("args, says", [
    (["genesis", "{toml}", "--n-lim", "0"], "--n-lim"),
    (["genesis", "{toml}", "--n-lim", "-5"], "--n-lim"),
    (["genesis", "{toml}", "--n-lim", "1e3"], "--n-lim"),
    (["genesis", "{toml}", "--checkpoint-every", "0"], "--checkpoint-every"),
    (["genesis", "{toml}", "--checkpoint-every", "-1"], "--checkpoint-every"),
    (["genesis", "{toml}", "--out", "{file}/sub"], "--out"),
    (["genesis", "{missing}"], "not found"),
    (["triaxial", "{case}", "--material", "{missing}"], "not found"),
    (["triaxial", "{case}", "--material", "{garbage}"], "not an HDF5 file"),
    (["triaxial", "{case}", "--material", "{truncated}"], "truncated or corrupt"),
    (["triaxial", "{case}", "--material", "{checkpoint}"], "expected material"),
    (["grid-test", "configs/grids/ss20_pb.toml", "--test", "srt", "--out", "{file}/sub"], "--out"),
    (["study", "{missing}"], "not found"),
])
def test_bad_command_lines_and_input_files_exit_2_naming_them(args, says, made, tmp_path, capsys):
    """Each is refused before anything runs, with exit 2 and a message naming the option or
    the file and what is wrong with it."""
    garbage = tmp_path / "garbage.h5"
    garbage.write_text("not hdf5 at all")
    truncated = tmp_path / "truncated.h5"
    data = open(made["material"], "rb").read()
    truncated.write_bytes(data[:len(data) // 2])
    ckpt = tmp_path / "ckpt.h5"
    save_tree(str(ckpt), {"x": np.zeros(2)}, "system", attrs=dict(kind="genesis-checkpoint"), mode="w")
    afile = tmp_path / "file"
    afile.write_text("")
    case = tmp_path / "case.toml"
    case.write_text(CASE_TOML.format(name="c", pc="2.0e5", material=made["material"]))
    names = dict(toml=made["toml"], file=afile, missing=tmp_path / "missing.toml", case=case,
                 garbage=garbage, truncated=truncated, checkpoint=ckpt)
    argv = [a.format(**names) for a in args]
    if "--out" not in argv:
        argv += ["--out", str(tmp_path / "out")]
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        assert main(argv) == 2
    finally:
        os.chdir(cwd)
    err = capsys.readouterr().err
    assert says in err, err
    assert "Traceback" not in err


def test_a_material_is_recognised_by_its_content_not_its_name(made, tmp_path):
    import shutil
    odd = tmp_path / "material.dat"
    shutil.copy(made["material"], odd)
    assert T.is_material_file(str(odd)) and not T.is_material_file(made["toml"])
    assert T.material_precision(str(odd)) == "float64" == T.material_precision(made["toml"])


def test_a_grid_test_out_of_steps_exits_3_with_its_state(tmp_path, capsys):
    """max_steps reached is a convergence failure (exit 3), not a config error, and the
    state is saved."""
    grid = os.path.join(ROOT, "configs", "grids", "ss20_pb.toml")
    from jaxdem.procedures import grid_tests as GT
    out = tmp_path / "out"
    with pytest.raises(GT.GridTestError) as exc:
        GT.run_grid_test(str(grid), "srt", str(out), max_steps=10)
    assert exc.value.path == str(out / "failed_state.h5") and os.path.exists(exc.value.path)


def test_a_study_runs_each_case_at_its_own_precision(tmp_path, monkeypatch):
    """A study mixing float32 and float64 materials sets each case's precision (not the
    first case's for all) and restores the caller's afterwards."""
    from jaxdem.procedures import study as S
    for prec in ("float32", "float64"):
        (tmp_path / f"{prec}.toml").write_text(SMALL_TOML.replace(
            'name = "small"', f'name = "small"\nprecision = "{prec}"'))
        (tmp_path / f"case_{prec}.toml").write_text(
            CASE_TOML.format(name=prec, pc="2.0e5", material=f"{prec}.toml"))
    (tmp_path / "study.toml").write_text('[study]\nname = "mixed"\n'
                                         'cases = ["case_float32.toml", "case_float64.toml"]\n')
    seen = []

    def fake_test(t, case_dir, **kw):
        seen.append((t.name, bool(jax.config.jax_enable_x64)))
        return stand_in_case(case_dir)
    monkeypatch.setattr(S, "run_triaxial", fake_test)
    monkeypatch.setattr(S, "write_study_figures", lambda out, names: [])
    before = bool(jax.config.jax_enable_x64)
    S.run_study(S.load_study_config(str(tmp_path / "study.toml")), str(tmp_path / "out"),
                progress=False)
    assert seen == [("float32", False), ("float64", True)]
    assert bool(jax.config.jax_enable_x64) == before


def test_a_full_disk_exits_5_saying_the_files_there_are_whole(tmp_path, monkeypatch, capsys):
    """An output that cannot be written (ENOSPC from a write; the writes themselves are
    tested above) ends the command with exit 5 and says that what is on disk is whole."""
    def full_disk(*a, **k):
        raise OSError(errno.ENOSPC, "No space left on device")
    monkeypatch.setattr(G, "run_genesis", full_disk)
    cfg = tmp_path / "small.toml"
    cfg.write_text(SMALL_TOML)
    assert main(["genesis", str(cfg), "--out", str(tmp_path / "out")]) == 5
    err = capsys.readouterr().err
    assert "No space left on device" in err and "whole" in err
