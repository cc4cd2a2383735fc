"""free_compiled_if_crowded: clears jax's compiled code only when the process holds more
than the given fraction of the kernel's memory maps (drivers call it between cases)."""
import os

import pytest

from jaxdem.simulate import free_compiled_if_crowded


@pytest.mark.skipif(not os.path.exists("/proc/self/maps"), reason="needs Linux /proc")
def test_compiled_code_is_freed_only_above_the_threshold(monkeypatch):
    import jax
    cleared = []
    monkeypatch.setattr(jax, "clear_caches", lambda: cleared.append(1))
    n = free_compiled_if_crowded(fraction=1e9)        # never crowded
    assert n > 0 and cleared == []
    assert free_compiled_if_crowded(fraction=0.0) > 0   # always crowded
    assert cleared == [1]
