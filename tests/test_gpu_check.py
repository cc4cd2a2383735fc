"""benchmarks/gpu_check.{sh,py}: the Python part of its smoke mode at tiny size writes a complete
results file; the report records failed and timed-out stages; the CUDA extra pins the tested
jax. (The GPU run itself: bash benchmarks/gpu_check.sh on a machine with an NVIDIA GPU.)"""
import copy
import json
import os
import re
import subprocess
import sys

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, os.path.join(ROOT, "benchmarks"))
import gpu_check  # noqa: E402


@pytest.fixture(scope="module")
def smoke_run(tmp_path_factory):
    work = str(tmp_path_factory.mktemp("gpu_check_smoke"))
    res = gpu_check.smoke(work, n=500, steps=20, members=2)
    return work, res


def test_smoke_results_file_has_every_field(smoke_run):
    work, res = smoke_run
    with open(os.path.join(work, "gpu_check.json")) as fh:
        on_disk = json.load(fh)
    assert gpu_check.check_results(on_disk) == []
    assert on_disk["smoke"] is True
    assert on_disk["jax_version"] and on_disk["device"]["platform"] == "cpu"
    assert [s["status"] for s in on_disk["stages"]] == ["ok"] * len(on_disk["stages"])
    (case,) = on_disk["throughput"]["cases"]
    assert case["n"] == 500 and case["steps"] == 20
    assert case["body_steps_per_s"] == pytest.approx(500 * 20 / case["wall_s"])
    assert case["baseline"] == case["case"] and case["ratio"] == 1.0
    b = on_disk["batch"]
    assert b["status"] == "ok" and b["members"] == 2 and b["single"]["members"] == 1
    assert b["ratio"] == pytest.approx(b["batch"]["member_steps_per_s"]
                                       / b["single"]["member_steps_per_s"])
    assert b["single"]["steps"] == b["batch"]["steps"] == 20
    md = open(os.path.join(work, "gpu_check.md")).read()
    assert "| tp_cpu_500 | 500 | cpu | float32 | 20 |" in md
    assert "## Batch: vmapped AG-size packings" in md


def test_check_results_finds_missing_fields(smoke_run):
    _, res = smoke_run
    bad = copy.deepcopy(res)
    del bad["jax_version"]
    del bad["device"]["name"]
    del bad["throughput"]["cases"][0]["body_steps_per_s"]
    del bad["batch"]["single"]["wall_s"]
    del bad["genesis"]["status"]
    assert sorted(gpu_check.check_results(bad)) == sorted([
        "jax_version", "device.name", "throughput.cases[0].body_steps_per_s",
        "batch.single.wall_s", "genesis.status"])


def test_report_records_failed_and_timed_out_stages(tmp_path):
    """A run whose stages failed, timed out or were skipped still gives a complete file, with
    the test counts read from the -v log when pytest was killed before its junit file."""
    w = tmp_path
    (w / "stages.tsv").write_text(
        "setup\t1\t12\t150\tfailed (rc 1)\nenv\t0\t3\t30\tok\n"
        "tests_main\t124\t110\t110\ttimeout (110 s)\ntp_50000\t124\t45\t45\ttimeout (45 s)\n"
        "batch\t-1\t0\t60\tskipped (no time left)\n")
    (w / "setup.json").write_text(json.dumps(dict(pinned="0.10.1", attempted=True, ok=False,
                                                  message="INSTALL FAILED")))
    (w / "env.json").write_text(json.dumps(dict(platform="gpu", name="NVIDIA H100", devices="[CudaDevice(id=0)]",
                                                jax_version="0.10.1", jaxlib_version="0.10.1")))
    (w / "meta.json").write_text(json.dumps(dict(total_s=300.0, deadline_s=530,
                                                 test_groups={"main": ["tests/test_a.py"]})))
    (w / "main.log").write_text("tests/test_a.py::test_x PASSED [ 33%]\n"
                                "tests/test_a.py::test_y[1] FAILED [ 66%]\n"
                                "tests/test_a.py::test_z PASSED [100%]\n")
    res = gpu_check.build_report(str(w))
    assert gpu_check.check_results(res) == []
    t = res["tests"][0]
    assert (t["status"], t["passed"], t["failed"]) == ("timeout (110 s)", 2, 1)
    assert res["throughput"]["missing"] == [dict(case="tp_50000", status="timeout (45 s)")]
    assert res["batch"] == dict(status="skipped (no time left)")
    assert res["install"]["ok"] is False and res["install"]["message"] == "INSTALL FAILED"
    gpu_check.write_markdown(str(w / "gpu_check.md"), res)
    assert "| tests_main | timeout (110 s) | 124 |" in (w / "gpu_check.md").read_text()


def test_cuda_extra_pins_the_tested_jax_and_script_parses():
    text = open(os.path.join(ROOT, "pyproject.toml")).read()
    pin = re.search(r'^\s*"jax==([0-9.]+)"', text, re.M).group(1)
    extra = re.search(r'^cuda12\s*=\s*\[\s*"jax\[cuda12\]==([0-9.]+)"\s*\]', text, re.M)
    assert extra and extra.group(1) == pin
    sh = os.path.join(ROOT, "benchmarks", "gpu_check.sh")
    assert subprocess.run(["bash", "-n", sh]).returncode == 0
    # the per-stage budgets of the early stages fit the deadline (they always get theirs)
    src = open(sh).read()
    assert "DEADLINE=520" in src and "REPORT_RESERVE=15" in src
