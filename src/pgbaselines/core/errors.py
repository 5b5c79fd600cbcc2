"""The suite's one user-error type (re-exported by ``config_tools``, where most code finds it)."""

from __future__ import annotations


class ConfigError(ValueError):
    """A user-facing configuration problem. The message is one line, naming what is wrong and
    what is valid; the CLI prints it and exits with code 2."""


def one_line(err: BaseException, limit: int = 300) -> str:
    """``Type: message`` of an exception on one line of at most ``limit`` characters, to quote a
    plug-in's error inside a ``ConfigError``."""
    text = " ".join(f"{type(err).__name__}: {err}".split())
    return text if len(text) <= limit else text[: limit - 1] + "…"
