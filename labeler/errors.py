"""The one exception type armsight raises for bad input."""

from __future__ import annotations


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
        super().__init__(where + message)
        self.path = path
        self.frame = frame
        self.problem = message
