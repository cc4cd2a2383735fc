"""The XLA compile options of the chunk loop (jaxdem.simulate.loop_compiler_options): none
by default; options set in `simulate.CPU_LOOP_OPTIONS` reach the compiler, and the fast CPU
options change no number of a small free packing in float64 (they do change round-off with
the timing of list rebuilds elsewhere: jaxdem/simulate.py). benchmarks/kernel_speed.py
measures what they buy."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import simulate as S

from helpers import packing


def _runner_and_args():
    scene, system = packing(n=60, porosity=0.8, dt=1e-6)
    sim = S.Simulation(scene, system, chunk=16)
    # not through the cache: it may hold a runner compiled with other options
    run, *_ = S._compiled.__wrapped__(scene, None, 16, False)
    return run, (sim.systems, jnp.asarray(16, jnp.int32))


def test_no_options_by_default():
    assert S.loop_compiler_options() is None


def test_options_set_reach_the_compiler(monkeypatch):
    """The runner's optimized HLO is the one XLA makes with the options, and (on the CPU)
    not the one it makes with its defaults: the options are applied, and they do something."""
    if jax.default_backend() != "cpu":
        return
    monkeypatch.setattr(S, "CPU_LOOP_OPTIONS", dict(S.FAST_CPU_OPTIONS))
    run, args = _runner_and_args()
    ours = run.lower(*args).compile().as_text()
    raw = run.__wrapped__
    assert ours == jax.jit(raw, compiler_options=S.FAST_CPU_OPTIONS).lower(*args).compile().as_text()
    assert ours != jax.jit(raw).lower(*args).compile().as_text()


def test_the_fast_options_change_no_number_of_a_free_packing_in_float64(monkeypatch):
    monkeypatch.setattr(S, "CPU_LOOP_OPTIONS", dict(S.FAST_CPU_OPTIONS))
    run, args = _runner_and_args()
    a = run(*args)
    b = jax.jit(run.__wrapped__)(*args)
    assert int(a[0]) == int(b[0]) == 16
    for x, y in zip(jax.tree_util.tree_leaves(a[1]), jax.tree_util.tree_leaves(b[1])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
