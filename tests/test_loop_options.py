"""The XLA compile options of the chunk loop (jaxdem.simulate.loop_compiler_options) reach
the compiler and change no number of a small free packing in float64 (they may change the
floating-point order elsewhere: 5e-17 m after 500 calm steps of a genesis with walls).
benchmarks/kernel_speed.py measures what they buy."""
import jax
import jax.numpy as jnp
import numpy as np

from jaxdem import simulate as S

from helpers import packing


def _runner_and_args():
    scene, system = packing(n=60, porosity=0.8, dt=1e-6)
    sim = S.Simulation(scene, system, chunk=16)
    run, *_ = S._compiled(scene, None, 16, False)
    return run, (sim.systems, jnp.asarray(16, jnp.int32))


def test_the_chunk_loop_is_compiled_with_the_options():
    """The runner's optimized HLO is the one XLA makes with the options, and (on the CPU,
    where there are options) not the one it makes with its defaults: so the options are
    applied, and they do something."""
    run, args = _runner_and_args()
    opts = S.loop_compiler_options()
    ours = run.lower(*args).compile().as_text()
    raw = run.__wrapped__
    assert ours == jax.jit(raw, compiler_options=opts).lower(*args).compile().as_text()
    if jax.default_backend() == "cpu":
        assert opts == S.CPU_LOOP_OPTIONS
        assert ours != jax.jit(raw).lower(*args).compile().as_text()
    else:
        assert opts is None


def test_the_options_change_no_number_of_a_free_packing_in_float64():
    run, args = _runner_and_args()
    a = run(*args)
    b = jax.jit(run.__wrapped__)(*args)
    assert int(a[0]) == int(b[0]) == 16
    for x, y in zip(jax.tree_util.tree_leaves(a[1]), jax.tree_util.tree_leaves(b[1])):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
