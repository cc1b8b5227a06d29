"""The app itself: help, version, and the exit-code contract for errors."""
from __future__ import annotations

import subprocess
import sys

import pytest
import typer

from rig import cli
from rigsim.errors import RigError
from rigsim.version import SOFTWARE


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rig.cli", *args], capture_output=True, text=True)


def test_help_lists_commands() -> None:
    result = _run("--help")
    assert result.returncode == 0
    assert "Usage" in result.stdout


def test_version() -> None:
    result = _run("--version")
    assert result.returncode == 0
    assert result.stdout.strip() == SOFTWARE


def test_unknown_option_is_usage_error() -> None:
    result = _run("--no-such-option")
    assert result.returncode == 2
    assert "Traceback" not in result.stderr


@pytest.fixture
def probe_commands(monkeypatch):
    """Two throwaway commands: one raising a project error, one raising a bug."""
    probe = typer.Typer()

    @probe.command("user-error")
    def user_error() -> None:
        raise RigError("the plan file has no steps")

    @probe.command("bug")
    def bug() -> None:
        raise ZeroDivisionError("division by zero")

    monkeypatch.setattr(cli, "app", probe)
    return probe


def test_project_error_is_one_line_exit_2(probe_commands, capsys) -> None:
    assert cli.main(["user-error"]) == 2
    err = capsys.readouterr().err
    assert err == "error: the plan file has no steps\n"


def test_bug_exits_1_without_traceback_unless_debug(probe_commands, capsys) -> None:
    assert cli.main(["bug"]) == 1
    err = capsys.readouterr().err
    assert "Traceback" not in err and "ZeroDivisionError" in err
