"""Command-line usage errors as one line: what is wrong and what is valid, exit code 2.

Click reports an unknown option, a missing argument or a value of the wrong type with a usage
block and a boxed message over several lines. The suite's rule for every bad input is one line
on stderr, so the root command group turns click's usage errors into that line; ``--help`` and
a bare command (which prints its help) keep click's behaviour.
"""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

import typer
from typer.core import TyperGroup

# Recent typer releases vendor click (``typer._click``), older ones use the ``click`` package;
# the exception classes are found through typer's public ``BadParameter`` so both work.
_exceptions = sys.modules[next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError").__module__]
UsageError: type[Exception] = _exceptions.UsageError
NoSuchOption: type[Exception] = _exceptions.NoSuchOption
NoArgsIsHelpError: type[Exception] = _exceptions.NoArgsIsHelpError


def usage_error_line(err: Any) -> str:
    """One line for a click usage error, with the valid choices where click knows them."""
    message = " ".join(err.format_message().split()).rstrip(".")
    ctx = err.ctx
    if ctx is None:
        return message
    command = ctx.command
    if isinstance(err, NoSuchOption):
        flags = [p for p in command.params if p.param_type_name == "option"]
        options = sorted(o for p in flags for o in (*p.opts, *p.secondary_opts))
        options.append("--help")
        return f"{message}; valid options of '{ctx.command_path}': {', '.join(options)}"
    if hasattr(command, "list_commands") and "command" in message.lower():
        names = command.list_commands(ctx)
        return f"{message}; valid commands of '{ctx.command_path}': {', '.join(names)}"
    return f"{message} (see '{ctx.command_path} --help')"


@contextmanager
def _one_line_usage_errors() -> Iterator[None]:
    try:
        yield
    except NoArgsIsHelpError:
        raise  # a bare command prints its help, as click intends
    except UsageError as err:
        print(f"error: {usage_error_line(err)}", file=sys.stderr)
        raise typer.Exit(2) from None


def _refuse_empty_arguments(args: list[str]) -> None:
    """An empty argument (``--out ''``, or ``$OUT`` of an unset shell variable) is never meant:
    as a path it would be the current folder, as a selection everything. One line, exit code 2."""
    for i, arg in enumerate(args):
        flag, eq, value = arg.partition("=")
        if eq and flag.startswith("--") and not value.strip():
            name = flag
        elif not arg.strip():
            name = args[i - 1] if i and args[i - 1].startswith("-") else f"argument {i + 1}"
        else:
            continue
        print(f"error: {name}: an empty value is not valid (an unset shell variable?); give a path, name or "
              "number, or leave the option out", file=sys.stderr)
        raise SystemExit(2)


class OneLineErrorGroup(TyperGroup):
    """The root group: argument parsing of itself and of every subcommand runs inside ``invoke``
    or ``make_context``, so both catch the usage errors of the whole command tree."""

    def make_context(self, info_name: Any, args: list[str], *rest: Any, **kwargs: Any) -> Any:
        _refuse_empty_arguments(args)
        with _one_line_usage_errors():
            return super().make_context(info_name, args, *rest, **kwargs)

    def invoke(self, ctx: Any) -> Any:
        with _one_line_usage_errors():
            return super().invoke(ctx)
