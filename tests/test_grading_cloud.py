"""Grain size distributions and the overlapping grain cloud (docs/model.md §6.1 step 2, §9.5-9.6)."""
from __future__ import annotations

import numpy as np
import pytest

from jaxdem.grid.config import load_grid_config
from jaxdem.grid.geometry import generate_grid_set
from jaxdem.procedures.grading import C5Q_PROXY_BINS, Grading
from jaxdem.procedures.packing import (VesselShape, check_inside, grain_cloud,
                                       grid_exclusion_volume)
from jaxdem.validation import ConfigError

AG = Grading(d_lo=0.014, d_hi=0.020)                       # memo Table 4
C5Q = Grading(kind="binned", bins=C5Q_PROXY_BINS)          # fistPkg C5b proxy
AG_BOX = VesselShape.box((-0.06, -0.06, -0.12), (0.06, 0.06, 0.12))   # 120 x 120 x 240 mm


@pytest.fixture(scope="module")
def ag_grid():
    return generate_grid_set(load_grid_config("configs/grids/ss20_pb.toml"))


def _bin_stats(g):
    """Per bin: mean and variance of the grain volume for D ~ U(a, b) (exact moments)."""
    r = g.rows()
    a, b = r[:, 0], r[:, 1]
    e3 = (a + b) * (a * a + b * b) / 4.0                                   # E[D³]
    e6 = np.array([(bb ** 7 - aa ** 7) / (7 * (bb - aa)) if bb > aa else aa ** 6
                   for aa, bb in zip(a, b)])                               # E[D⁶]
    c = np.pi / 6.0
    return c * e3, c * c * (e6 - e3 ** 2)


# ----------------------------------------------------------------------------- grading

def test_ag_count_547():
    vs = 0.42 * 0.12 * 0.12 * 0.24
    # memo's mean grain volume 2.6526e-6 m³ is quoted to 5 digits -> rel 2e-5
    assert AG.mean_volume_per_bin()[0] == pytest.approx(2.6526e-6, rel=2e-5)
    assert AG.counts(vs).tolist() == [547]
    assert AG.draw(vs, np.random.default_rng(10000)).shape == (547,)
    assert AG.expected_mean_diameter() == pytest.approx(0.017, rel=1e-12)   # exact: (14+20)/2


def test_mono_size_bin_and_from_dict():
    g = Grading(d_lo=0.01, d_hi=0.01)
    assert g.mean_volume_per_bin()[0] == pytest.approx(np.pi / 6 * 1e-6, rel=1e-12)
    assert np.all(g.draw(1e-3, np.random.default_rng(0)) == 0.01)
    h = Grading.from_dict({"kind": "binned", "bins": [list(r) for r in C5Q_PROXY_BINS]})
    assert h == C5Q and isinstance(h.bins[0], tuple)
    with pytest.raises(ConfigError, match="unknown grading fields"):
        Grading.from_dict({"d_lo": 0.01, "d_hi": 0.02, "D_mult": 1.0})


def test_uniform_mean_diameter():
    d = AG.draw(0.5, np.random.default_rng(1))             # ~1.9e5 grains
    n = d.size
    assert n > 100_000 and np.all(np.diff(d) <= 0)          # sorted descending
    assert d.min() >= 0.014 and d.max() <= 0.020
    se = (0.006 / np.sqrt(12.0)) / np.sqrt(n)              # SD of U(14,20) mm over √n
    assert abs(d.mean() - 0.017) < 3 * se                   # 3 standard errors (brief)


def test_binned_volume_fractions_c5q():
    vs = 0.15                                              # ~8e5 grains, >= 2000 in the coarsest bin
    d = C5Q.draw(vs, np.random.default_rng(2))
    rows = C5Q.rows()
    edges = np.sort(np.unique(rows[:, :2]))
    k = np.digitize(d, edges[1:-1])                        # bins are contiguous in the proxy
    vol = np.bincount(k, weights=np.pi / 6 * d ** 3, minlength=len(edges) - 1)
    # rows are listed coarse -> fine; reorder to match ascending edges
    order = np.argsort(rows[:, 0])
    phi = rows[order, 2]
    mean_v, var_v = _bin_stats(C5Q)
    n = C5Q.counts(vs)[order]
    # tolerance per bin: count rounding (half a grain of mean volume) + 4 sampling SEs of the
    # bin's summed volume (√(n Var V)); both relative to V_s. Largest is ~1.5e-3.
    tol = (0.5 * mean_v[order] + 4 * np.sqrt(n * var_v[order])) / vs
    assert np.all(np.abs(vol / vs - phi) < tol), (vol / vs, phi, tol)
    assert tol.max() < 2e-3
    # normalised fractions (what a sieve analysis reports): within twice that
    assert np.all(np.abs(vol / vol.sum() - phi) < 2 * tol)


def test_multiplier_scales_sizes():
    g2 = Grading(d_lo=0.014, d_hi=0.020, multiplier=2.0)
    np.testing.assert_allclose(g2.rows()[:, :2], 2 * AG.rows()[:, :2], rtol=1e-15)
    np.testing.assert_allclose(g2.mean_volume_per_bin(), 8 * AG.mean_volume_per_bin(), rtol=1e-14)
    assert g2.expected_mean_diameter() == pytest.approx(0.034, rel=1e-12)
    # 8x the volume gives the same counts, and the same seed the same uniforms -> D exactly x2
    d1 = AG.draw(1e-3, np.random.default_rng(3))
    d2 = g2.draw(8e-3, np.random.default_rng(3))
    np.testing.assert_allclose(d2, 2 * d1, rtol=1e-14)


def test_seed_reproducibility():
    a = grain_cloud(AG, AG_BOX, 0.58, np.random.default_rng(7))
    b = grain_cloud(AG, AG_BOX, 0.58, np.random.default_rng(7))
    c = grain_cloud(AG, AG_BOX, 0.58, np.random.default_rng(8))
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])
    assert a[2] == b[2]
    assert c[1].shape == a[1].shape == (547,)               # count independent of the seed
    assert not np.allclose(a[0], c[0])


# ----------------------------------------------------------------------------- cloud

def test_cloud_inside_box_and_cylinder():
    x, r, info = grain_cloud(AG, AG_BOX, 0.58, np.random.default_rng(10000))
    assert info["n_grains"] == 547 and info["n_dropped"] == 0
    assert np.all(AG_BOX.contains(x, r))
    cyl = VesselShape.cylinder((0.0, 0.0, 0.12), radius=0.085, height=0.24)   # fistPkg 240 x 170
    x, r, info = grain_cloud(C5Q, cyl, 0.6, np.random.default_rng(4))
    assert np.all(cyl.contains(x, r))
    # contains() is not trivial: pushed radially 1 µm past the wall-touching radius R − r
    u = x[:, :2] / np.hypot(x[:, 0], x[:, 1])[:, None]
    out = np.column_stack([u * (cyl.radius - r + 1e-6)[:, None], x[:, 2]])
    assert not np.any(cyl.contains(out, r))
    # centres uniform over the disc of radius R − r: half inside (R − r)/√2; binomial SD 0.5/√n
    rho = np.hypot(x[:, 0], x[:, 1]) / (cyl.radius - r)
    assert abs(np.mean(rho < 2 ** -0.5) - 0.5) < 4 * 0.5 / np.sqrt(r.size)


def test_cloud_porosity_actual():
    for g, n_c in ((AG, 0.58), (C5Q, 0.5)):
        x, r, info = grain_cloud(g, AG_BOX, n_c, np.random.default_rng(5))
        vv = AG_BOX.volume()
        assert info["cloud_porosity_actual"] == pytest.approx(
            1 - np.sum(4 / 3 * np.pi * r ** 3) / vv, rel=1e-12)
        mean_v, var_v = _bin_stats(g)
        n = g.counts(info["solid_volume"])
        # expectation: count rounding only, at most half a mean grain volume per bin
        assert abs(np.sum(n * mean_v) - info["solid_volume"]) <= np.sum(0.5 * mean_v) * (1 + 1e-12)
        # draw: rounding + 4 sampling SEs of the summed grain volume (AG: ~0.02, C5Q: ~0.005)
        tol = (np.sum(0.5 * mean_v) + 4 * np.sqrt(np.sum(n * var_v))) / vv
        assert abs(info["cloud_porosity_actual"] - n_c) < tol


def test_cloud_with_ag_grid(ag_grid):
    check_inside(*ag_grid.bounds(), AG_BOX)
    v_ex = grid_exclusion_volume(ag_grid, AG_BOX)
    assert 0 < v_ex < 0.05 * AG_BOX.volume()                 # three 4 mm slabs over ~83 mm square
    no_grid = grain_cloud(AG, AG_BOX, 0.427, np.random.default_rng(10000))
    drop = grain_cloud(AG, AG_BOX, 0.427, np.random.default_rng(10000), exclusion=ag_grid.exclusion_contains,
                       exclusion_volume=v_ex)
    res = grain_cloud(AG, AG_BOX, 0.427, np.random.default_rng(10000), exclusion=ag_grid,
                      mode="resample")
    for x, r, info in (drop, res):
        assert not np.any(ag_grid.exclusion_contains(x, r))
        assert np.all(AG_BOX.contains(x, r))
    assert drop[2]["n_drawn"] == no_grid[2]["n_grains"] == 747
    assert drop[2]["n_grains"] == 747 - drop[2]["n_dropped"] < res[2]["n_grains"]
    assert res[2]["n_grains"] == no_grid[2]["n_grains"]
    np.testing.assert_array_equal(res[1], no_grid[1])       # same diameters, only moved
    # the memo lowers n_c to 0.427 to keep the count near AG's 547 [MEMO Table 4]
    assert abs(drop[2]["n_grains"] - 547) < 0.1 * 547


# ----------------------------------------------------------------------------- errors

def test_errors():
    with pytest.raises(ConfigError, match=r"grading\.bins.*sum 0\.9"):
        Grading(kind="binned", bins=((0.01, 0.02, 0.5), (0.02, 0.03, 0.4)))
    with pytest.raises(ConfigError, match=r"grading\.bins\[0\]: d_lo must be <= d_hi"):
        Grading(kind="binned", bins=((0.03, 0.02, 1.0),))
    with pytest.raises(ConfigError, match=r"grading\.bins\[0\] volume_fraction"):
        Grading(kind="binned", bins=((0.01, 0.02, -0.1), (0.02, 0.03, 1.1)))
    with pytest.raises(ConfigError, match=r"grading\.d_lo must be <= grading\.d_hi"):
        Grading(d_lo=0.02, d_hi=0.014)
    with pytest.raises(ConfigError, match=r"grading\.d_lo"):
        Grading(d_lo=-0.01, d_hi=0.014)
    with pytest.raises(ConfigError, match=r"grading\.multiplier"):
        Grading(d_lo=0.01, d_hi=0.014, multiplier=0.0)
    with pytest.raises(ConfigError, match=r"grading\.kind"):
        Grading(kind="gaussian", d_lo=0.01, d_hi=0.014)
    with pytest.raises(ConfigError, match=r"porosity must lie in \(0\.0, 1\.0\)"):
        grain_cloud(AG, AG_BOX, 1.2, np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"grading: the largest grain diameter"):
        grain_cloud(AG, VesselShape.box((0, 0, 0), (0.5, 0.5, 0.019)), 0.5, np.random.default_rng(0))
    with pytest.raises(ConfigError, match=r"cloud porosity .* cannot be reached"):
        grain_cloud(AG, AG_BOX, 0.1, np.random.default_rng(0), exclusion_volume=0.2 * AG_BOX.volume())
    with pytest.raises(ConfigError, match=r"max_tries: .* still intrude"):
        grain_cloud(AG, AG_BOX, 0.58, np.random.default_rng(0), exclusion=lambda x, r: x[:, 2] > -1.0,
                    mode="resample", max_tries=3)
    with pytest.raises(ConfigError, match=r"vessel\.hi must exceed"):
        VesselShape.box((0, 0, 0), (1, 1, 0))
    with pytest.raises(ConfigError, match=r"vessel\.radius"):
        VesselShape.cylinder((0, 0, 0), -1.0, 1.0)
    with pytest.raises(ConfigError, match=r"vessel\.radius is not used"):
        VesselShape(kind="box", lo=(0, 0, 0), hi=(1, 1, 1), radius=1.0)


def test_grid_outside_vessel(ag_grid):
    lo, hi = ag_grid.bounds()
    with pytest.raises(ConfigError, match=r"grid: the grid set \(bounds .*does not fit inside"):
        check_inside(lo, hi, VesselShape.box((-0.03, -0.06, -0.12), (0.06, 0.06, 0.12)))
    check_inside(lo, hi, VesselShape.cylinder((0, 0, 0), 0.085, 0.24))
    # half-width 41 mm < 50 mm but the corners sit at 58 mm from the axis
    with pytest.raises(ConfigError, match=r"grid: the grid set"):
        check_inside(lo, hi, VesselShape.cylinder((0, 0, 0), 0.05, 0.24))
    with pytest.raises(ConfigError, match=r"grid: the grid set"):       # z out of the cylinder
        check_inside(lo, hi, VesselShape.cylinder((0, 0, 0.1), 0.085, 0.24))
