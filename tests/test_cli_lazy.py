"""The lazy command tree: a single command imports and builds only its own command
(docs/startup-and-import.md), and says exactly what the whole tree says."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
import typer

import fieldcal.cli as cli
from fieldcal.cli import COMMAND_MODULES, COMMANDS, main, needed_commands


def _registered(module: str) -> list[str]:
    scratch = typer.Typer()
    __import__(module, fromlist=["register"]).register(scratch)
    return [c.name for c in scratch.registered_commands] + [g.name for g in scratch.registered_groups]


def test_the_index_is_what_the_modules_register():
    for module in COMMAND_MODULES:
        assert sorted(_registered(module)) == sorted(n for n, m in COMMANDS.items() if m == module), module
    top = typer.main.get_command(cli.app).commands
    assert sorted(top) == sorted(COMMANDS)


@pytest.mark.parametrize("args, needed", [
    (["verify", "r.xlsx"], ("verify",)),
    (["--debug", "campaign", "verify", "x"], ("campaign",)),
    (["import", "--help"], ("import",)),
    (["--version"], ()),
    (["--debug", "--version"], ()),
    (["--version", "run", "x"], ("run",)),
    ([], None),
    (["--help"], None),
    (["--help", "verify"], None),
    (["verfy"], None),
    (["--", "verify"], None),
    (["--debug"], None),
    (["--bogus", "verify"], None),
    (["--debug=1", "verify"], None),
    (["-h"], None),
])
def test_which_commands_are_needed(args, needed):
    assert needed_commands(args) == needed


def _paths() -> list[list[str]]:
    out: list[list[str]] = [[]]

    def walk(c, path):
        for name, sub in getattr(c, "commands", {}).items():
            out.append(path + [name])
            walk(sub, path + [name])

    walk(typer.main.get_command(cli.app), [])
    return out


def _both(argv, capsys, monkeypatch) -> tuple:
    """(rc, stdout, stderr) of ``fieldcal ARGV`` with the lazy tree and with the whole tree."""
    lazy = (main(argv), *capsys.readouterr())
    with monkeypatch.context() as m:
        m.setattr(cli, "needed_commands", lambda args: None)
        full = (main(argv), *capsys.readouterr())
    return lazy, full


@pytest.mark.parametrize("path", _paths(), ids=lambda p: " ".join(p) or "(root)")
def test_help_of_every_command_is_the_same_as_with_the_whole_tree(path, capsys, monkeypatch):
    lazy, full = _both(path + ["--help"], capsys, monkeypatch)
    assert lazy == full and lazy[0] == 0 and "Usage: fieldcal" in lazy[1]


@pytest.mark.parametrize("argv", [
    ["verify"], ["verify", "--nope"], ["--debug", "verify"], ["run", "a", "b"], ["import"],
    ["campaign"], ["campaign", "nosuch"], ["campaign", "verify"], ["keys"], ["keys", "lst"],
    ["layout"], ["export"], ["verfy"], ["--debug"], ["--bogus", "verify"], ["--version"],
    ["--debug", "--version"], ["--version", "verify"], ["import", "x.csv", "--units", "furlong"],
    ["procedures", "show"], ["fit", "--bogus"], ["selfcal", "--mc", "many"],
])
def test_usage_errors_and_flags_are_the_same_as_with_the_whole_tree(argv, capsys, monkeypatch):
    lazy, full = _both(argv, capsys, monkeypatch)
    assert lazy == full


def _modules_after(argv: list[str]) -> list[str]:
    code = ("import json, sys\nfrom fieldcal.cli import main\n"
            f"rc = main({argv!r})\n"
            f"print(json.dumps([rc] + [m for m in {list(COMMAND_MODULES)!r} if m in sys.modules]))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_a_single_command_imports_only_its_own_module():
    assert _modules_after(["verify", "--help"]) == [0, "fieldcal.cli.report"]
    assert _modules_after(["--debug", "campaign", "status", "--help"]) == [0, "fieldcal.cli.campaign"]
    assert _modules_after(["--version"]) == [0]
    # the root's --help and an unknown name (click's suggestions) need every command
    assert _modules_after(["--help"]) == [0, *COMMAND_MODULES]
    assert _modules_after(["verfy"]) == [2, *COMMAND_MODULES]


def test_only_the_named_command_is_built():
    assert list(cli._command(("verify",)).commands) == ["verify"]
    assert list(cli._command(("keys",)).commands) == ["keys"]
    assert list(cli._command(()).commands) == []
