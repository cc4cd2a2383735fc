"""The command line is built from one table (jaxdem.cli.COMMANDS): every entry parses, its
run function resolves, and the help text lists exactly the table's commands."""
import subprocess
import sys

import pytest

from jaxdem import cli


def test_command_names_unique_and_in_docstring():
    names = [c.name for c in cli.COMMANDS]
    assert len(set(names)) == len(names)
    listed = cli.__doc__.split("(", 1)[1].split(")", 1)[0]
    assert [n.strip() for n in listed.split(",")] == names


@pytest.mark.parametrize("command", cli.COMMANDS, ids=lambda c: c.name)
def test_each_command_parses_and_resolves(command, capsys):
    assert callable(command.function())
    with pytest.raises(SystemExit) as exc:
        cli.parser().parse_args([command.name, "--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for o in command.options:
        assert o.flags[0] in text


def test_help_loads_no_jax():
    code = ("import sys, contextlib, io\nfrom jaxdem import cli\n"
            "with contextlib.redirect_stdout(io.StringIO()) as f:\n"
            "    rc = cli.main(['--help'])\n"
            "names = [c.name for c in cli.COMMANDS]\n"
            "assert rc == 0 and all(n in f.getvalue() for n in names), f.getvalue()\n"
            "assert 'jax' not in sys.modules, 'jax imported by --help'\n")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_unknown_command_is_bad_input():
    assert cli.main(["no-such-command"]) == cli.BAD_INPUT
