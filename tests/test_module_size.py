"""Every module of the package stays under 400 lines, or its docstring says why it is longer
(a sentence naming the 400 lines): a long module is a sign that two concerns share a file."""
import ast
import pathlib

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
LIMIT = 400
MODULES = sorted(p for d in ("jaxdem", "calibrate") for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("path", MODULES, ids=lambda p: str(p.relative_to(ROOT)))
def test_module_short_or_says_why(path):
    text = path.read_text()
    n = text.count("\n")
    if n <= LIMIT:
        return
    doc = ast.get_docstring(ast.parse(text)) or ""
    assert f"{LIMIT} lines" in doc, (f"{path.relative_to(ROOT)}: {n} lines and no sentence in "
                                     f"its docstring saying why it is longer than {LIMIT} lines")
