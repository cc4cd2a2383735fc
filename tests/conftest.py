import gc

import jax
import pytest

# float64 for validation; float32 systems are made explicitly with dtype=jnp.float32
jax.config.update("jax_enable_x64", True)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_code():
    """Drop every compiled executable after each test module. One pytest process compiles
    thousands of XLA programs; each maps memory regions, and near the end of the suite the
    process ran into the kernel's limit of 65,530 maps (vm.max_map_count), which LLVM meets
    as a failed allocation inside a compile (segfault / abort)."""
    yield
    jax.clear_caches()
    gc.collect()
