import jax
import pytest

# float64 for validation; float32 systems are made explicitly with dtype=jnp.float32
jax.config.update("jax_enable_x64", True)

from jaxdem.simulate import free_compiled  # noqa: E402  (after the precision is set)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code():
    """Drop every compiled executable after each test module. One pytest process compiles
    thousands of XLA programs, and each keeps memory maps: a single module adds up to about
    20,000 of them (measured in /proc/PID/maps), against the kernel's limit of 65,530
    (vm.max_map_count). Without this the suite's process grew to 5.3 GB and crashed inside
    an XLA compile near its end, twice at the same compile (once SIGSEGV, once SIGABRT); with
    it, the maps fall back to about 3,000 after each module and the process stays at 2.7 GB."""
    yield
    free_compiled()
