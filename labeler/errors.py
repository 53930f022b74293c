"""The one exception type armsight raises for bad input.

A message names a setting the caller can change as ``$name`` (the parameter's name, e.g. ``$overwrite``):
``str(error)`` shows it as the name, the CLI as its flag (``--overwrite``), so library messages are worded
for whoever called, not for one front end.
"""

from __future__ import annotations

import re
from collections.abc import Callable

_SETTING = re.compile(r"\$([a-z][a-z0-9_]*)")


def default_flag(name: str) -> str:
    """The CLI flag of a setting by the CLI's convention: ``joint_noise_deg`` -> ``--joint-noise-deg``."""
    return "--" + name.replace("_", "-")


class InputError(ValueError):
    """Bad input: the message names the file (and frame) and the problem, in one line."""

    def __init__(self, message: str, *, path: object | None = None, frame: int | None = None):
        where = ""
        if path is not None:
            where = f"{path}"
            if frame is not None:
                where += f" (frame {frame})"
            where += ": "
        elif frame is not None:
            where = f"frame {frame}: "
        self.where = where
        self.template = message
        self.problem = _SETTING.sub(r"\1", message)
        super().__init__(where + self.problem)
        self.path = path
        self.frame = frame

    def worded(self, flag: Callable[[str], str] = default_flag) -> str:
        """The message with each ``$setting`` as ``flag(setting)`` (the CLI: its option)."""
        return self.where + _SETTING.sub(lambda m: flag(m.group(1)), self.template)
