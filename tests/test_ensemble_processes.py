"""An ensemble split over processes: `--members-of h/H` (or `auto`, from jax.distributed)
runs one share of the members in its own folder, and `--merge` combines the folders into the
outputs one process would have written. The batches are stand-ins (files as `run_batch`
leaves them, values a function of the member index only), so only the bookkeeping runs;
two real processes joined by `jax.distributed.initialize` on this host take their shares
from `jax.process_index()`.
"""
import json
import os
import socket
import subprocess
import sys

import h5py
import pytest

from jaxdem import validation as V
from jaxdem.procedures import ensemble as E
from jaxdem.procedures.ensemble import run as ER

HERE = os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "configs", "ensembles")
ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BODY = "[ensemble.vary]\nfric_ca = [0.0, 0.1, 0.2]\ngrid = [false, true]\n"


def config_file(tmp_path):
    p = tmp_path / "ens.toml"
    p.write_text(f'[ensemble]\nname = "t"\nmaterial = "{HERE}/small_material.toml"\n'
                 f'grid_material = "{HERE}/small_grid_material.toml"\n'
                 f'test = "{HERE}/small_test.toml"\n' + BODY)
    return str(p)


def stand_in_batch(cfg, b, bdir, progress=False, force=False):
    """A finished batch as run_batch leaves it; each member's values depend on its index."""
    import dataclasses
    import numpy as np
    os.makedirs(bdir, exist_ok=True)
    rows = []
    with h5py.File(os.path.join(bdir, "members.h5"), "w") as f:
        for j, i in enumerate(b.members):
            f.create_group(f"{j}/trace").create_dataset("step", data=np.arange(3 + i)[:, None])
            f.create_group(f"{j}/history").create_dataset("step", data=np.arange(2)[:, None])
            s = cfg.members[i]
            rows.append(dict({c: 1.0 for c in E.COLUMNS}, member=i, batch=b.index,
                             batch_size=len(b.members), solo=False, contacts=10 + i,
                             **dataclasses.asdict(s), porosity=0.30 + 0.01 * i + 0.02 * s.grid,
                             mr_secant_Pa=1e8 * (3 - 0.1 * i) * (1.5 if s.grid else 1.0),
                             result={"porosity": 0.30 + 0.01 * i}))
    summary = dict(batch=b.to_dict(), fingerprint=E.batch_fingerprint(cfg, b), solo=False,
                   members=rows, run_time_s=1.0, genesis_time_s=0.5, test_time_s=0.5, rebuilds=3)
    with open(os.path.join(bdir, "summary.json"), "w") as fh:
        json.dump(summary, fh)
    return summary


def _run(cfg, out, share=None):
    return E.run_ensemble(cfg, str(out), check_memory=False, progress=False,
                          say=lambda t: None, share=share)


def _table(summary):
    """The members table without the columns that name the batch (renumbered by a merge)."""
    return [{k: v for k, v in r.items() if k not in ("batch", "batch_size")}
            for r in summary["members"]]


def test_shares_split_the_members_and_the_merge_equals_one_process(tmp_path, monkeypatch):
    monkeypatch.setattr(ER, "run_batch", stand_in_batch)
    cfg = E.load_ensemble_config(config_file(tmp_path))
    assert E.shared_members(cfg, (0, 2)) == [0, 2, 4] and E.shared_members(cfg, (1, 2)) == [1, 3, 5]
    whole = _run(cfg, tmp_path / "one")
    parts = [_run(cfg, tmp_path / f"proc{h}", (h, 2)) for h in range(2)]
    assert [sorted(r["member"] for r in p["members"]) for p in parts] == [[0, 2, 4], [1, 3, 5]]
    assert tuple(parts[0]["members_of"]) == (0, 2)
    merged = E.merge_ensemble(cfg, [str(tmp_path / "proc0"), str(tmp_path / "proc1")],
                              str(tmp_path / "all"))
    assert _table(merged) == _table(whole)
    assert merged["gain_factor"] == whole["gain_factor"]
    with h5py.File(tmp_path / "all" / "results.h5") as f, \
            h5py.File(tmp_path / "one" / "results.h5") as g:
        assert sorted(f) == sorted(g) == [f"member_{i:03d}" for i in range(6)]
        for k in f:
            assert (f[k]["trace/step"][()] == g[k]["trace/step"][()]).all()
    # the merged batches are renumbered, each row names its new batch
    assert sorted({r["batch"] for r in merged["members"]}) == list(range(len(merged["batches"])))


def test_merge_refuses_missing_doubled_or_unfinished_parts(tmp_path, monkeypatch):
    monkeypatch.setattr(ER, "run_batch", stand_in_batch)
    cfg = E.load_ensemble_config(config_file(tmp_path))
    for h in range(3):
        _run(cfg, tmp_path / f"p{h}", (h, 3))
    p = [str(tmp_path / f"p{h}") for h in range(3)]
    with pytest.raises(V.ConfigError, match=r"members \[2, 5\] are in none"):
        E.merge_ensemble(cfg, p[:2], str(tmp_path / "m"))
    with pytest.raises(V.ConfigError, match="member 0 is in both"):
        E.merge_ensemble(cfg, [p[0], p[0], p[1], p[2]], str(tmp_path / "m"))
    with pytest.raises(V.ConfigError, match="no summary.json"):
        E.merge_ensemble(cfg, p + [str(tmp_path / "nothing")], str(tmp_path / "m"))
    with pytest.raises(V.ConfigError, match="selects no member"):
        _run(cfg, tmp_path / "p9", (6, 7))
    for bad in ("2/2", "x", "1/0", "-1/2"):
        with pytest.raises(V.ConfigError, match="--members-of"):
            E.parse_share(bad)


def test_cli_merges_the_parts_and_refuses_merge_with_a_share(tmp_path, monkeypatch, capsys):
    from jaxdem.cli import main
    monkeypatch.setattr(ER, "run_batch", stand_in_batch)
    cfg_path = config_file(tmp_path)
    for h in range(2):
        assert main(["ensemble", cfg_path, "--out", str(tmp_path / f"p{h}"), "--members-of",
                     f"{h}/2", "--quiet"]) == 0
    assert main(["ensemble", cfg_path, "--out", str(tmp_path / "all"), "--merge",
                 str(tmp_path / "p0"), str(tmp_path / "p1")]) == 0
    with open(tmp_path / "all" / "members.json") as fh:
        assert [r["member"] for r in json.load(fh)] == list(range(6))
    capsys.readouterr()
    assert main(["ensemble", cfg_path, "--out", str(tmp_path / "x"), "--merge",
                 str(tmp_path / "p0"), "--members-of", "0/2"]) == 2
    assert "--merge and --members-of" in capsys.readouterr().err
    assert main(["ensemble", cfg_path, "--out", str(tmp_path / "x"), "--members-of", "3"]) == 2


WORKER = r"""
import json, sys
sys.path.insert(0, {tests!r})
import jax
jax.distributed.initialize({addr!r}, num_processes=2, process_id=int(sys.argv[1]),
                           initialization_timeout=60)
from jaxdem.procedures import ensemble as E
from jaxdem.procedures.ensemble import run as ER
import test_ensemble_processes as T
ER.run_batch = T.stand_in_batch
cfg = E.load_ensemble_config({cfg!r})
s = E.run_ensemble(cfg, {out!r} + sys.argv[1], check_memory=False, progress=False,
                   say=lambda t: None, share="auto")
print(json.dumps(dict(index=jax.process_index(), count=jax.process_count(),
                      members=[r["member"] for r in s["members"]])))
jax.distributed.shutdown()
"""


def test_two_jax_distributed_processes_take_their_shares_from_the_process_index(tmp_path):
    """Two processes joined by jax.distributed (a coordinator on this host, as on a cluster
    where each host runs one): with --members-of auto each runs the members of its process
    index in its own folder, and the merge of the two folders holds every member once."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    cfg_path = config_file(tmp_path)
    script = tmp_path / "worker.py"
    script.write_text(WORKER.format(tests=os.path.dirname(os.path.abspath(__file__)),
                                    addr=f"127.0.0.1:{port}", cfg=cfg_path,
                                    out=str(tmp_path / "proc")))
    env = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""))
    procs = [subprocess.Popen([sys.executable, str(script), str(i)], stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True, env=env) for i in range(2)]
    outs = [p.communicate(timeout=240) for p in procs]
    for p, (o, e) in zip(procs, outs):
        assert p.returncode == 0, e[-3000:]
    got = [json.loads(o.strip().splitlines()[-1]) for o, _ in outs]
    assert [(g["index"], g["count"]) for g in got] == [(0, 2), (1, 2)]
    assert [sorted(g["members"]) for g in got] == [[0, 2, 4], [1, 3, 5]]
    cfg = E.load_ensemble_config(cfg_path)
    merged = E.merge_ensemble(cfg, [str(tmp_path / "proc0"), str(tmp_path / "proc1")],
                              str(tmp_path / "all"))
    assert [r["member"] for r in merged["members"]] == list(range(6))
