"""The shared typer app, consoles and error handling; commands live in cli/main.py and cli/*_cmd.py."""

from __future__ import annotations

import functools
import os
import traceback
from enum import Enum
from typing import Optional

import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from armsight.labeler.errors import InputError

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="armsight: see a robot arm in a colour image (label, calibrate, train, predict).")
console = Console(stderr=True)
out_console = Console()

DEBUG_ENV = "ARMSIGHT_DEBUG"


class TransferLayers(str, Enum):
    """estimator.transfer.TRANSFER_LAYERS: the layers a transfer trains."""
    last = "last"
    all = "all"


class Backend(str, Enum):
    """OpenGL platform of the renderer (labeler.render.BACKENDS)."""
    egl = "egl"
    osmesa = "osmesa"


def backend_option():
    """``--backend``: None lets the renderer choose (labeler.render.default_backend)."""
    return typer.Option(None, help="OpenGL platform", show_default="$ARMSIGHT_RENDER_BACKEND, $PYOPENGL_PLATFORM "
                                                                   "or egl")


def choice_value(choice: Optional[Enum]) -> Optional[str]:
    """The library's string for an Enum option (None stays None)."""
    return None if choice is None else choice.value


def debug_enabled() -> bool:
    """True when ARMSIGHT_DEBUG is set to anything but empty, 0, false or no (``--debug`` sets it)."""
    return os.environ.get(DEBUG_ENV, "").strip().lower() not in ("", "0", "false", "no")


@app.callback()
def _options(debug: bool = typer.Option(False, "--debug", help=f"show the traceback of input errors too "
                                                                f"(same as {DEBUG_ENV}=1)")) -> None:
    """Options given before the command."""
    if debug:
        os.environ[DEBUG_ENV] = "1"


def _fail(message: str, code: int = 2) -> None:
    """One line on stderr, non-zero exit, no traceback."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(code)


def handles_input_errors(fn):
    """Turn InputError (bad input) into a one-line message and exit code 2, with its traceback first when
    debugging. Anything else is a bug and propagates: cli.main.main prints its traceback and exits 1."""

    @functools.wraps(fn)
    def wrapper(*args, **kwargs):
        try:
            return fn(*args, **kwargs)
        except InputError as exc:
            if debug_enabled():
                traceback.print_exc()
            _fail(str(exc).splitlines()[0] if str(exc) else type(exc).__name__)
        except KeyboardInterrupt:
            _fail("interrupted; nothing was written", 130)

    return wrapper


def _progress() -> Progress:
    return Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
                    console=console)
