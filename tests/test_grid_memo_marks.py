"""The memo's targets in the grid configs: checked on load (the output must be one the test
gives, the value positive) and drawn on the test's force-extension figure."""
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from jaxdem import validation as V  # noqa: E402
from jaxdem.procedures import grid_tests as GT  # noqa: E402
from jaxdem.procedures.grid_tests.figures import _mark_memo  # noqa: E402

GRIDS = os.path.join(os.path.dirname(__file__), "..", "configs", "grids")


def _with_tests(tmp_path, text):
    src = open(os.path.join(GRIDS, "ss20_beam.toml")).read()
    src = src[:src.index("# Loading of the calibration tests")]
    p = tmp_path / "g.toml"
    p.write_text(src + text)
    return str(p)


@pytest.mark.parametrize("name", ["ss20_pb", "ss20_beam", "tx160_beam"])
def test_shipped_grids_name_a_memo_target_for_every_test(name):
    for test in GT.TESTS:
        _, t = GT.load_test_setup(os.path.join(GRIDS, name + ".toml"), test)
        assert t.memo_output in GT.MEMO_OUTPUTS[test] and t.memo_value > 0


def test_a_memo_output_the_test_does_not_give_is_refused_with_its_field(tmp_path):
    path = _with_tests(tmp_path, '[tests.srt]\nmemo_output = "stiffness_Nm_per_deg"\n'
                                 'memo_value = 0.15\n')
    with pytest.raises(V.ConfigError, match=r"tests\.srt\.memo_output.*force_at_1pct_N"):
        GT.load_test_setup(path, "srt")


def test_a_memo_output_without_a_positive_value_is_refused(tmp_path):
    path = _with_tests(tmp_path, '[tests.srt]\nmemo_output = "force_at_1pct_N"\n')
    with pytest.raises(V.ConfigError, match="memo_value"):
        GT.load_test_setup(path, "srt")


def test_the_memo_target_is_drawn_where_it_belongs():
    strain = np.linspace(0.0, 0.012, 13)
    out = dict(strain=strain, force_N=1e4 * strain, gauge_length_m=0.08,
               stiffness_N_per_m=1e4 / 0.08, effective_modulus_Pa=2.0e7)
    force = GT.GridTestConfig(memo_output="force_at_1pct_N", memo_value=127.0)
    stiff = GT.GridTestConfig(memo_output="stiffness_N_per_m", memo_value=2e5)
    modulus = GT.GridTestConfig(memo_output="effective_modulus_Pa", memo_value=4.0e7)
    for cfg, slope in ((force, None), (stiff, 2e5 * 0.08), (modulus, 2 * 1e4)):
        fig, ax = plt.subplots()
        _mark_memo(ax, out, cfg)
        (line,) = ax.lines
        x, y = line.get_data()
        assert line.get_label().startswith("memo: ")
        if slope is None:                      # a point at 1 % and the target force
            assert (x[0], y[0]) == (1.0, 127.0)
        else:                                  # F = k eps L, eps in % on the axis
            np.testing.assert_allclose(y[-1] / (x[-1] / 100), slope, rtol=1e-12)
        plt.close(fig)
    fig, ax = plt.subplots()
    _mark_memo(ax, out, GT.GridTestConfig())
    assert not ax.lines
    plt.close(fig)
