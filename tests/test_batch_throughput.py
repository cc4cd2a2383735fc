"""benchmarks/batch_throughput.py at tiny size: B = 1, 2 members run as one vmapped Simulation
end in the states the same members reach alone (batching changes no number beyond
round-off), and its report has a row per batch size."""
import os
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import batch_throughput as bt  # noqa: E402


def test_batched_members_equal_sequential(monkeypatch):
    # fast walls: within 300 steps member 0 rebuilds twice, member 1 alone once (in the
    # batch twice, with member 0): a rebuild at another step must change no number either
    monkeypatch.setattr(bt, "V_HI", 6.0)
    monkeypatch.setattr(bt, "V_LO", 0.5)
    res = bt.measure(sizes=(1, 2), steps=300, warm=5, repeats=1, progress=False)
    assert [r["B"] for r in res["rows"]] == [1, 2]
    assert [m["member"] for m in res["members"]] == [0, 1]
    # the test means something only if member 1 rebuilt at other steps in the batch
    assert res["rows"][1]["member_rebuilds"][1] < res["rows"][1]["batch_rebuilds"]
    for r in res["rows"]:
        # measured (float64, CPU, 300 steps): B = 2 bit-identical to the members alone; B = 1 (the
        # vmapped step with a member axis of one vs the plain step) |dx| 3.5e-17 m,
        # |dv| / max |v| 1.9e-13; that round-off grows with the steps (the benchmark's B = 1 row)
        assert r["max_abs_dx_m"] < 1e-12, r
        assert r["max_abs_dv_rel"] < 1e-9, r
        assert r["batch_rebuilds"] >= 0 and len(r["member_rebuilds"]) == r["B"]
        assert r["batch_wall_s"] > 0 and r["seq_wall_s"] > 0
    lines = bt.report_lines(res, dict(machine="test", jax="x", git_head="x",
                                      engine_files_modified=[], load_before="0",
                                      load_after="0", total_s=0.0))
    assert sum(1 for ln in lines if ln.startswith("| 1 |") or ln.startswith("| 2 |")) >= 2
