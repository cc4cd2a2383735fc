"""The neighbor lists load jax-md's partition and space without its package __init__ (which
imports every jax-md module and builds rigid-body constants eagerly: seconds). A later
`import jax_md` must still give the whole package, sharing the modules already loaded."""
import subprocess
import sys

SCRIPT = """
import sys, time
from jaxdem.neighbors.pairs import _jax_md_lists
partition, space = _jax_md_lists()
assert "jax_md.rigid_body" not in sys.modules and "jax_md" not in sys.modules
assert _jax_md_lists() == (partition, space)      # a second finder: no package import either
assert "jax_md" not in sys.modules
import jax_md
assert jax_md.partition is partition and jax_md.space is space
assert hasattr(jax_md, "energy") and hasattr(jax_md, "rigid_body")
print("ok")
"""


def test_lists_load_without_the_jax_md_package_and_the_package_still_imports_whole():
    # a fresh process: the test session may have imported jax_md already
    r = subprocess.run([sys.executable, "-c", SCRIPT], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    assert r.stdout.strip().endswith("ok")
