"""Every notebook in notebooks/ executed: its code cells in order, in one namespace, with the
notebook folder as the working directory and matplotlib's Agg backend (no Jupyter needed:
the .ipynb JSON is parsed and each cell exec'd), then a check of what it computed."""
import glob
import json
import os

import pytest

HERE = os.path.dirname(os.path.abspath(__file__))
NOTEBOOKS = os.path.join(HERE, "..", "notebooks")


def check_calibrate(ns):
    """The calibrated SRT force is 127 N to 1e-3 relative (the prior leaves ~2.6e-4,
    benchmarks/results/calibrate.md, ss20_pb_srt2), from -5.3 % at the start; the optimiser
    stopped on its gradient norm; one singular value is zero (< 1e-10 of the other: one
    target, two parameters)."""
    assert abs(ns["residual"]) < 1e-3
    assert ns["result"]["stop"].startswith("grad_norm")
    assert abs(ns["problem"].report(ns["problem"].start)[0][0]["rel_residual"]) > 0.05
    s = ns["ident"]["singular_values"]
    assert s[0] > 0.5 and s[1] < 1e-10 * s[0]


def check_quickstart(ns):
    """The wet contact's equilibrium overlap R1 + R2 - (x1 - x0) matches the closed form the
    notebook prints (5.9463e-6 m) to 1 % (the run stops after 30,000 damped steps, not at
    exact rest); the gradient cell defines final_x, whose derivative is finite."""
    import math

    import jax
    x = ns["x"]
    overlap = ns["R1"] + ns["R2"] - (x[1, 0] - x[0, 0])
    assert overlap == pytest.approx(5.9463e-6, rel=1e-2)
    assert math.isfinite(float(jax.grad(ns["final_x"])(29e9)))


CHECKS = {"calibrate.ipynb": check_calibrate, "quickstart.ipynb": check_quickstart}
# notebooks whose execution takes longer than the default suite allows (~1 min)
SLOW = set()


def run_notebook(path):
    """Execute the code cells of the notebook at `path` in order in one namespace; returns it."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    nb = json.load(open(path, encoding="utf-8"))
    ns = {"__name__": "__main__"}
    cwd = os.getcwd()
    os.chdir(os.path.dirname(os.path.abspath(path)))
    try:
        for i, cell in enumerate(nb["cells"]):
            if cell["cell_type"] != "code":
                continue
            src = "".join(cell["source"])
            exec(compile(src, f"{os.path.basename(path)}[cell {i}]", "exec"), ns)
    finally:
        os.chdir(cwd)
        plt.close("all")
    return ns


def _cases():
    for p in sorted(glob.glob(os.path.join(NOTEBOOKS, "*.ipynb"))):
        name = os.path.basename(p)
        marks = [pytest.mark.slow] if name in SLOW else []
        yield pytest.param(p, id=name, marks=marks)


@pytest.mark.parametrize("path", list(_cases()))
def test_notebook_executes_and_computes_what_it_says(path):
    """Each notebook runs top to bottom without an error; a notebook with an entry in CHECKS
    also passes its check (every shipped notebook has one)."""
    name = os.path.basename(path)
    ns = run_notebook(path)
    assert name in CHECKS, f"{name}: add a check of what it computes to CHECKS"
    CHECKS[name](ns)
