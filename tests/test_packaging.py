"""The installed packages: everything under jaxdem's namespace, calibrate/ as jaxdem.calibrate
and no generic top-level `calibrate`."""
import importlib.metadata
import os

import pytest

ROOT = os.path.join(os.path.dirname(__file__), "..")


def _setuptools_config():
    tomllib = pytest.importorskip("tomllib")
    with open(os.path.join(ROOT, "pyproject.toml"), "rb") as fh:
        return tomllib.load(fh)["tool"]["setuptools"]


def test_every_package_folder_is_listed():
    """The package list is explicit (a mapped subpackage cannot be found by packages.find):
    a new subpackage missing from it would be absent from a regular install."""
    cfg = _setuptools_config()
    folders = {"jaxdem.calibrate"}
    for dirpath, _, files in os.walk(os.path.join(ROOT, "jaxdem")):
        if "__init__.py" in files:
            folders.add(os.path.relpath(dirpath, ROOT).replace(os.sep, "."))
    listed = set(cfg["packages"])
    assert listed == folders, (f"pyproject.toml [tool.setuptools] packages: add "
                               f"{sorted(folders - listed)}, drop {sorted(listed - folders)}")
    assert cfg["package-dir"] == {"jaxdem.calibrate": "calibrate"}


def test_calibrate_is_installed_under_jaxdem():
    import jaxdem.calibrate
    import jaxdem.calibrate.run
    here = os.path.realpath(os.path.join(ROOT, "calibrate"))
    assert os.path.dirname(os.path.realpath(jaxdem.calibrate.__file__)) == here
    assert jaxdem.calibrate.run.Bounded.__module__ == "jaxdem.calibrate.transforms"
    top = importlib.metadata.distribution("jaxdem").read_text("top_level.txt")
    if top is not None:
        assert top.split() == ["jaxdem"]
