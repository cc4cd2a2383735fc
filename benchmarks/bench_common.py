"""Shared pieces of the benchmark scripts."""
import os

RESULTS = os.path.join(os.path.dirname(os.path.abspath(__file__)), "results")


def write_report(name, lines):
    """Write the lines of a results file to benchmarks/results/<name> and print them."""
    os.makedirs(RESULTS, exist_ok=True)
    with open(os.path.join(RESULTS, name), "w") as fh:
        fh.write("\n".join(lines) + "\n")
    print("\n".join(lines))


def run_header(meta):
    """The line every results file opens with: machine, versions, commit (as the script
    loaded it), load, run time."""
    return (f"Machine: {meta['machine']}; jax {meta['jax']}; git {meta['git_head']}"
            + (f" with uncommitted engine changes in {', '.join(meta['engine_files_modified'])}"
               if meta["engine_files_modified"] else "")
            + (" (the engine on disk changed while it ran; these results are from the tree it "
               "started with)" if meta.get("engine_changed_during_run") else "")
            + f"; 1-min load average before / after {meta['load_before']} / {meta['load_after']} "
            f"(other jobs shared the 2 cores when above ~1); total script time {meta['total_s']:.0f} s. ")


def specimen(path, n=1, cfg=None):
    """(scene, systems, material cfg, regions) of a saved material: n stacked copies of its
    System and the measurement spheres it was measured with. cfg: the material config, if
    not the one stored in the file."""
    import jax
    import jax.numpy as jnp
    from jaxdem.procedures.genesis import load_material, material_regions
    scene, system, mcfg, _ = load_material(path, cfg)
    systems = jax.tree_util.tree_map(lambda a: jnp.stack([a] * n), system)
    return scene, systems, mcfg, material_regions(mcfg, system.walls)
