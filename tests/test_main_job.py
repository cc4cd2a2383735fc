"""The README's main command on a small config: runs, writes its outputs, and the
reported pressure/porosity come from the final state."""
import json
import subprocess
import sys

import numpy as np
import pytest


@pytest.mark.validation
def test_compress_cli_small(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[compress]\nn_grains = 60\ntarget_porosity = 0.5\nrelax_steps = 500\n")
    out = tmp_path / "out"
    r = subprocess.run([sys.executable, "-m", "jaxdem.cli", "compress", str(cfg), "--out", str(out)],
                       capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "wall pressure" in r.stdout and "porosity" in r.stdout
    s = json.loads((out / "summary.json").read_text())
    assert s["n_grains"] == 60 and s["pressure_Pa"] > 0
    assert 0.3 < s["porosity_box"] <= 0.5 + 0.02
    assert (out / "state.h5").exists() and (out / "pressure.png").exists()


def test_bad_config_is_a_clear_error(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[compress]\nn_grains = 60\nporosityy = 0.5\n")
    r = subprocess.run([sys.executable, "-m", "jaxdem.cli", "compress", str(cfg), "--out",
                        str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 2 and "porosityy" in r.stderr
