"""The ``pinpose`` command line: a thin typer layer over the Python API.

Each area of the package registers its own sub-commands from a small module listed in
``_PLUGINS`` (a function ``register(app)``); heavy imports (torch, Open3D) happen inside the
command functions so that ``pinpose --help`` stays fast.
"""

from __future__ import annotations

import functools
import importlib
import json
import os
import sys
from contextlib import contextmanager
from typing import Callable

import typer
from rich.console import Console

from .errors import PinposeError, exit_code

app = typer.Typer(
    name="pinpose",
    help="Pose of derrick pin end faces from one structured-light point cloud (mm, deg).",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
err_console = Console(stderr=True)

#: Modules that add sub-commands; each has ``register(app: typer.Typer) -> None``.
_PLUGINS: tuple[str, ...] = (
    "pinpose.commands.locate",
    "pinpose.commands.label",
    "pinpose.commands.segment",
    "pinpose.commands.cell",
    "pinpose.commands.synth",
    "pinpose.commands.bench",
)


@contextmanager
def stdout_to_stderr():
    """Send everything written to file descriptor 1 (including Open3D's C++ prints) to stderr.

    Yields a text stream on the *real* stdout, so that a ``--json`` reply is the only thing there.
    """
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    real = os.fdopen(os.dup(saved), "w")
    try:
        yield real
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)
        real.flush()
        real.close()


def fail(exc: PinposeError, as_json: bool, out=None) -> None:
    """Report a :class:`PinposeError` (JSON or a red line) and exit with its code."""
    if as_json:
        print(json.dumps(exc.to_dict()), file=out or sys.stdout, flush=True)
    else:
        err_console.print(f"[bold red]error[/] [{exc.code}] {exc.message}")
    raise typer.Exit(exit_code(exc.code))


def handle_errors(func: Callable) -> Callable:
    """Decorator for commands: a :class:`PinposeError` becomes a message and an exit code."""

    @functools.wraps(func)
    def wrapper(*args, **kwargs):
        try:
            return func(*args, **kwargs)
        except PinposeError as exc:
            fail(exc, as_json=False)

    return wrapper


@app.callback()
def _root() -> None:
    """Pose of derrick pin end faces from one structured-light point cloud (mm, deg)."""


def _register_plugins() -> None:
    for name in _PLUGINS:
        importlib.import_module(name).register(app)


_register_plugins()


def main() -> None:  # console-script entry point
    app()
