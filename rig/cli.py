"""The ``rig`` command line.

Every command lives in a module of ``rig/commands/`` with a ``register(app)`` function; this file
only builds the app and turns errors into exit codes:

- a project error (:class:`rigsim.errors.RigError`) prints ``error: <message>`` on one line to
  stderr and exits 2;
- a usage error (bad option, missing argument) is click's message and exit 2;
- Ctrl-C exits 130;
- anything else is a bug: exit 1, with the traceback only under ``--debug``.

Heavy imports (h5py, scipy, matplotlib) happen inside the commands, so ``rig --help`` is quick.
"""
from __future__ import annotations

import importlib
import sys
import traceback

import typer
from typer.exceptions import Abort, TyperException

from rigsim.errors import RigError
from rigsim.version import SOFTWARE

# One module per group of commands, each with ``register(app)``. Add yours here.
_COMMAND_MODULES: tuple[str, ...] = (
    "rig.commands.model",
    "rig.commands.can",
    "rig.commands.analyze",
    "rig.commands.report",
    "rig.commands.acquire",
    "rig.commands.session",
)

app = typer.Typer(
    name="rig",
    help="Data acquisition and analysis for spindle-bearing test rigs (bearing-rig).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _show_version(value: bool) -> None:
    if value:
        typer.echo(SOFTWARE)
        raise typer.Exit()


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_show_version, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(False, "--debug", help="Show the traceback of unexpected errors."),
) -> None:
    """Data acquisition and analysis for spindle-bearing test rigs."""


for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main(argv: list[str] | None = None) -> int:
    """Run the command line; return (and, as a console script, exit with) its exit code."""
    argv = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in argv
    command = typer.main.get_command(app)
    try:
        result = command.main(args=argv, prog_name="rig", standalone_mode=False)
    except RigError as exc:
        print(f"error: {exc}", file=sys.stderr)
        code = 2
    except Abort:
        print("aborted", file=sys.stderr)
        code = 130
    except TyperException as exc:  # usage errors: the parser's own message, exit 2
        exc.show()
        code = exc.exit_code
    except KeyboardInterrupt:
        print("aborted", file=sys.stderr)
        code = 130
    except Exception as exc:  # a bug: say so, and show where only when asked
        if debug:
            traceback.print_exc()
        else:
            print(f"internal error: {type(exc).__name__}: {exc} (run with --debug for the traceback)",
                  file=sys.stderr)
        code = 1
    else:
        code = result if isinstance(result, int) else 0
    return code


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
