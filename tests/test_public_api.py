"""The names jaxdem re-exports resolve to the objects of their defining modules, and
`import jaxdem` alone loads none of the engine."""
import importlib
import subprocess
import sys

import jaxdem


def test_every_public_name_resolves_to_its_definition():
    for name, module in jaxdem._EXPORTS.items():
        obj = getattr(jaxdem, name)
        assert obj is getattr(importlib.import_module(module), name), name
    assert sorted(jaxdem.__all__) == sorted(jaxdem._EXPORTS)


def test_import_is_lazy_and_unknown_names_raise():
    code = ("import sys, jaxdem; assert 'jaxdem.scene' not in sys.modules; "
            "assert 'jax' not in sys.modules; jaxdem.Scene; assert 'jaxdem.scene' in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)
    try:
        jaxdem.no_such_name
    except AttributeError as e:
        assert "no_such_name" in str(e)
    else:
        raise AssertionError("an unknown name must raise AttributeError")
