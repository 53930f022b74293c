"""`armsight` commands for estimator (registered on cli.app.app)."""

from __future__ import annotations

from .app import app, handles_input_errors  # noqa: F401
