"""The fieldcal command line: a thin shell over the library.

Only typer, fieldcal.errors and the standard library are imported at module level here and
in every command module; the library, numpy, scipy, openpyxl and rich are imported inside the
command functions, each with a comment saying so, so that ``fieldcal --help`` and
``fieldcal --version`` stay fast (docs/architecture.md).
"""

from __future__ import annotations

import errno
import importlib
import inspect
import os
import sys
import time
import traceback

# Start-up (docs/startup-and-import.md): fieldcal's linear algebra is small (3x3 frames, a few
# hundred unknowns at most), where BLAS worker threads spin for more CPU than they save. Cap
# them at one before numpy is first imported, unless the user set them.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import typer  # noqa: E402

from fieldcal import __version__  # noqa: E402
from fieldcal.cli._output import guard_stdout, unguard_stdout  # noqa: E402
from fieldcal.errors import FieldcalError  # noqa: E402

# Every top-level command -> the module whose ``register(app)`` adds it; the modules' order is
# the order of --help. The one index of names: a single command (``fieldcal verify R``) imports
# and builds only its own module's command (docs/startup-and-import.md), and
# tests/test_cli_lazy.py checks that each module registers exactly the names given here.
COMMANDS = {
    "demo": "fieldcal.cli.demo",
    "campaign": "fieldcal.cli.campaign",
    "run": "fieldcal.cli.campaign",
    "batch": "fieldcal.cli.campaign",
    "guide": "fieldcal.cli.guide",
    "simulate": "fieldcal.cli.simulate",
    "procedures": "fieldcal.cli.procedures",
    "fit": "fieldcal.cli.fit",
    "import": "fieldcal.cli.imports",
    "selfcal": "fieldcal.cli.multilat",
    "multilaterate": "fieldcal.cli.multilat",
    "layout": "fieldcal.cli.multilat",
    "adjust": "fieldcal.cli.network",
    "export": "fieldcal.cli.network",
    "report": "fieldcal.cli.report",
    "sign": "fieldcal.cli.report",
    "verify": "fieldcal.cli.report",
    "drop-unrecorded": "fieldcal.cli.report",
    "keys": "fieldcal.cli.report",
}
# Command modules, each exposing ``register(app)``. Order is the order in --help.
COMMAND_MODULES = tuple(dict.fromkeys(COMMANDS.values()))

_ROOT_HELP = (
    "fieldcal: laser-tracker accuracy fields (external and internal), inside/outside "
    "consistency checks and multilateration self-calibration.\n\n"
    "Example: fieldcal demo"
)
# the root's own flags; none takes a value, so the first other word is the command's name
_ROOT_FLAGS = ("--debug", "--version")

_state = {"debug": False}


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"fieldcal {__version__}")
        raise typer.Exit(0)


def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
    debug: bool = typer.Option(False, "--debug", help="Show full tracebacks instead of one-line errors."),
) -> None:
    """fieldcal: laser-tracker accuracy fields and multilateration."""
    _state["debug"] = debug


def build_app(names: tuple[str, ...] | None = None) -> typer.Typer:
    """The typer app of fieldcal: every command (``names`` None), or only the top-level
    commands ``names`` (keys of :data:`COMMANDS`), importing only their modules.

    A module's ``register`` may add several commands; with ``names`` it registers into a
    scratch app and only the named ones are kept, so only they are built into click commands.
    """
    app = typer.Typer(name="fieldcal", help=_ROOT_HELP, no_args_is_help=True, add_completion=False,
                      pretty_exceptions_enable=False, rich_markup_mode=None)
    app.callback()(_root)
    if names is None:
        for module in COMMAND_MODULES:
            importlib.import_module(module).register(app)
    else:
        for module in dict.fromkeys(COMMANDS[n] for n in names):
            scratch = typer.Typer()
            importlib.import_module(module).register(scratch)
            app.registered_commands += [c for c in scratch.registered_commands if c.name in names]
            app.registered_groups += [g for g in scratch.registered_groups if g.name in names]
    _examples_last(app)
    app.info.help, app.info.epilog = _split_example(app.info.help)
    if app.registered_callback is not None:
        app.registered_callback.help, app.registered_callback.epilog = app.info.help, app.info.epilog
    return app


def _split_example(text: str | None) -> tuple[str | None, str | None]:
    """Move the trailing 'Example: ...' paragraph of a help text into the epilog."""
    if not text or "Example:" not in text:
        return text, None

    body = inspect.cleandoc(text)
    head, _, example = body.rpartition("Example:")
    return head.rstrip(), "Example: " + " ".join(example.split())


def _examples_last(group: typer.Typer) -> None:
    """Every command's --help ends with its example (typer prints the epilog after the options).

    Building the app again (a second :func:`build_app` in one process) changes nothing more:
    a group's help that was split once has no example left to move."""
    for cmd in group.registered_commands:
        if cmd.epilog is None:
            cmd.help, cmd.epilog = _split_example(cmd.help or (cmd.callback.__doc__ if cmd.callback else None))
    for sub in group.registered_groups:
        info = sub.typer_instance.info
        help_text = sub.help if isinstance(sub.help, str) else info.help
        h, e = _split_example(help_text if isinstance(help_text, str) else None)
        if e:
            sub.help = info.help = h
            sub.epilog = info.epilog = e
        _examples_last(sub.typer_instance)


_whole_app = None


def whole_app() -> typer.Typer:
    """The app with every command, built once per process (``fieldcal --help`` and anything
    :func:`needed_commands` cannot narrow down)."""
    global _whole_app
    if _whole_app is None:
        _whole_app = build_app()
    return _whole_app


def __getattr__(name: str):
    # ``fieldcal.cli.app`` is the whole app, built on first use (PEP 562): importing this
    # module imports no command module
    if name == "app":
        return whole_app()
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def needed_commands(args: list[str]) -> tuple[str, ...] | None:
    """The top-level commands that ``fieldcal ARGS`` can reach, or None for all of them.

    The first word that is not one of the root's flags names the command: when it is a known
    one, only it is needed; with ``--version`` and no such word, none (the flag exits before
    any command is looked up). Anything else (``--help``, no arguments, an unknown or
    misspelt name, which click answers with its suggestions, an unknown option, ``--``)
    needs the whole tree, exactly as before.
    """
    for word in args:
        if word in _ROOT_FLAGS:
            continue
        return (word,) if word in COMMANDS else None
    return () if "--version" in args else None


def _crash_log(exc: BaseException) -> str:
    import tempfile  # only when crashing: not on every command's start-up path

    folder = os.environ.get("FIELDCAL_CRASH_DIR") or tempfile.gettempdir()
    path = os.path.join(folder, f"fieldcal-crash-{time.strftime('%Y%m%dT%H%M%S')}-{os.getpid()}.log")
    with open(path, "w", encoding="utf-8") as fh:
        fh.write(f"fieldcal {__version__}\nargv: {sys.argv!r}\n\n")
        fh.write("".join(traceback.format_exception(exc)))
    return path


def report_error(exc: FieldcalError) -> int:
    """Print a FieldcalError as one line plus its hint on stderr; return the exit code."""
    sys.stderr.write(f"error: {exc.one_line()}\n")
    if exc.hint:
        sys.stderr.write(f"hint: {exc.hint}\n")
    return exc.exit_code


_click_commands: dict = {}


def _command(names: tuple[str, ...] | None = None):
    """The click command tree of :func:`build_app` ``(names)``, built once per process.

    Start-up (docs/startup-and-import.md): every ``--help`` flag that was not given would
    otherwise reach the command with the value None, and typer builds a pydantic validator
    for it (importing pydantic, about 60 ms) just to coerce that None; with a default of False
    a ``--help`` of any subcommand needs no pydantic at all.
    """
    cmd = _click_commands.get(names)
    if cmd is None:
        cmd = typer.main.get_command(whole_app() if names is None else build_app(names))
        plain = _plain_text_coercion()
        stack = [cmd]
        while stack:
            c = stack.pop()
            opt = c.get_help_option(c.context_class(c))
            if opt is not None and opt.default is None:
                opt.default = False
            if plain is not None:
                plain(c.params)
            stack.extend(getattr(c, "commands", {}).values())
        _click_commands[names] = cmd
    return cmd


def _plain_text_coercion():
    """A setter giving text parameters (``str``, ``List[str]``) a coercion without pydantic,
    or None when the installed typer has no such hook.

    Start-up (docs/startup-and-import.md): typer (0.2x) builds a pydantic validator for every
    parameter it coerces, so ``fieldcal verify REPORT`` or ``fieldcal import FILE`` would import
    pydantic (about 60 ms) to pass strings through unchanged. Text needs no validation: the
    value is returned as typer's validator would return it (a list for ``List[str]``); anything
    else still goes through typer's own coercion. This uses typer's internal RuntimeParam: with
    a typer that lacks it nothing is changed, only slower.
    """
    try:
        from typing import List

        from typer._coercion import RuntimeParam, build_runtime_param
    except ImportError:
        return None
    text_types = (str, List[str], list[str])

    class _Text(RuntimeParam):
        def _coerce_value(self, value, param, ctx):
            if isinstance(value, str):
                return value
            if isinstance(value, (list, tuple)) and all(isinstance(v, str) for v in value):
                return list(value)
            return build_runtime_param(param.type_descriptor).coerce(value, param=param, ctx=ctx)

    def set_plain(params) -> None:
        for p in params:
            desc = getattr(p, "type_descriptor", None)
            if (desc is None or getattr(p, "_runtime_param", False) is not None
                    or desc.annotation not in text_types or desc.file_annotation is not None
                    or getattr(desc.parameter_info, "parser", None) is not None):
                continue
            p._runtime_param = _Text(parameter_info=desc.parameter_info, annotation=desc.annotation)

    return set_plain


def main(argv: list[str] | None = None) -> int:
    """Console entry point. Exit codes: 0 ok, 1 failed check, 2 bad input, 3 internal error."""
    args = list(sys.argv[1:] if argv is None else argv)
    # a closed pipe (`| head -1`) discards the rest of the output; the command still finishes
    # and exits with its own code (docs/operator.md, Output that survives a pipe)
    original = guard_stdout()
    try:
        return _main(args)
    finally:
        unguard_stdout(original)


def _main(args: list[str]) -> int:
    debug = "--debug" in args
    try:
        rc = _command(needed_commands(args)).main(args=args, prog_name="fieldcal", standalone_mode=False)
    except FieldcalError as exc:
        if debug:
            traceback.print_exc()
        return report_error(exc)
    except typer.Exit as exc:
        return int(exc.exit_code or 0)
    except typer.Abort:
        sys.stderr.write("aborted\n")
        return 130
    except KeyboardInterrupt:
        sys.stderr.write("interrupted\n")
        return 130
    except BrokenPipeError:
        return _closed_pipe()
    except SystemExit:
        # typer turns an EPIPE from echo into sys.exit(1) after wrapping sys.stdout: that is a
        # closed pipe (``fieldcal verify R | head -1``), not a failed check
        if type(sys.stdout).__name__ == "PacifyFlushWrapper":
            return _closed_pipe()
        raise
    except Exception as exc:  # noqa: BLE001 - the last line of defence
        if _is_broken_pipe(exc):
            return _closed_pipe()
        if _is_usage_error(exc):
            exc.show()  # type: ignore[attr-defined]
            return 2
        if debug:
            traceback.print_exc()
        path = _crash_log(exc)
        sys.stderr.write(f"internal error: {type(exc).__name__}: {exc}\n")
        sys.stderr.write(f"the traceback is in {path}; rerun with --debug to see it here\n")
        return 3
    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return _closed_pipe()
    except (OSError, ValueError):
        pass
    return rc if isinstance(rc, int) else 0


def _is_broken_pipe(exc: BaseException) -> bool:
    """A closed pipe, possibly wrapped (rich and click re-raise OSError EPIPE)."""

    while exc is not None:
        if isinstance(exc, BrokenPipeError) or (isinstance(exc, OSError) and exc.errno == errno.EPIPE):
            return True
        exc = exc.__cause__ or exc.__context__
    return False


def _closed_pipe() -> int:
    """The reader of stdout went away (``fieldcal run X | head -1``): not a failed check and not
    a crash. Exit 0 quietly; stdout is pointed at /dev/null so that the interpreter's final
    flush does not fail again."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    except (OSError, ValueError):
        pass
    return 0


def _is_usage_error(exc: BaseException) -> bool:
    # typer vendors click; its usage errors have .show() and exit_code 2.
    return hasattr(exc, "show") and getattr(exc, "exit_code", None) == 2


def run() -> None:
    sys.exit(main())
