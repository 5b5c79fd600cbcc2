"""The suite's one user-error type (re-exported by ``config_tools``, where most code finds it)."""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-facing configuration problem. The message is one line, naming what is wrong and
    what is valid; the CLI prints it and exits with code 2."""
