"""How every tool runs: parse its dataclass with tyro, then turn failures into one line.

A user who passes a wrong path or interrupts a run sees ``error: ...`` and an exit status
(2 for bad input, 130 for an interrupt, 1 for anything unexpected), not a traceback; ``--debug``
anywhere on the command line shows the traceback instead.

A config's own checks (a dataclass's ``__post_init__``) end in that line too: tyro would draw
its usage box for an error raised while it builds the config, and :func:`run_tool` turns it
into the tool's one-line error through tyro's parse-error hook.
"""

from __future__ import annotations

import contextlib
import logging
import signal
import sys
from collections.abc import Callable
from typing import TypeVar

import tyro

T = TypeVar("T")

BAD_INPUT = 2
INTERRUPTED = 130
UNEXPECTED = 1

# Errors that describe what the user asked for: a wrong value, a missing or unusable path, a
# run or dataset that does not match. The project's own errors (DatasetError, CheckpointError,
# ...) derive from ValueError.
USER_ERRORS: tuple[type[BaseException], ...] = (ValueError, TypeError, OSError)

RESUME_HINT = "rerun the same command to resume where it can"
"""What an interrupt says by default: right for the tools that resume by themselves; a tool
that needs a flag to continue passes its own ``interrupt_hint`` to :func:`run_tool`."""


def exit_status(error: BaseException) -> int:
    """The exit status a tool ends with after ``error``."""
    if isinstance(error, KeyboardInterrupt):
        return INTERRUPTED
    return BAD_INPUT if isinstance(error, USER_ERRORS) else UNEXPECTED


def message(error: BaseException, interrupt_hint: str = RESUME_HINT) -> str:
    """The one line a tool prints for ``error``."""
    if isinstance(error, KeyboardInterrupt):
        return f"error: interrupted ({interrupt_hint})"
    text = str(error) or type(error).__name__
    filename = getattr(error, "filename", None)
    if isinstance(error, OSError) and filename is not None and str(filename) not in text:
        text = f"{text}: {filename}"
    if not isinstance(error, USER_ERRORS):
        text = f"{type(error).__name__}: {text} (rerun with --debug for the traceback)"
    return f"error: {text}"


def run_tool(main: Callable[[T], object], config_type: type[T], description: str | None = None,
             log_level: int = logging.WARNING, config: tuple = (),
             parse: Callable[[list[str]], T] | None = None,
             interrupt_hint: str = RESUME_HINT) -> None:
    """Parse ``config_type`` from the command line and call ``main`` with it.

    Args:
        main: the tool's entry point, taking its parsed config.
        config_type: the dataclass that is the tool's command line.
        description: the ``--help`` text (the tool's module docstring).
        log_level: level of the root logger for the run.
        config: tyro markers for the whole command line (e.g. subcommand layout).
        parse: builds the config from the arguments instead (e.g. on top of a preset); its
            errors end in the one-line form too.
        interrupt_hint: how to continue after Ctrl-C (e.g. "rerun with --resume to
            continue").
    """
    debug = "--debug" in sys.argv[1:]
    argv = [a for a in sys.argv[1:] if a != "--debug"]
    logging.basicConfig(level=logging.DEBUG if debug else log_level)
    if description:
        description = f"{description.rstrip()}\n\nAdd --debug to see tracebacks."
    previous = signal.signal(signal.SIGTERM, _interrupt)
    try:
        with _config_errors_as_exceptions():
            parsed = parse(argv) if parse is not None else tyro.cli(
                config_type, args=argv, description=description, config=config)
        main(parsed)
    except (Exception, KeyboardInterrupt) as error:
        if debug:
            raise
        print(message(error, interrupt_hint), file=sys.stderr)
        sys.exit(exit_status(error))
    finally:
        signal.signal(signal.SIGTERM, previous)


def _config_errors_as_exceptions():
    """A context in which tyro raises a ValueError for a value a config refuses (its
    ``__post_init__`` raised while tyro built it) instead of drawing its box and exiting.
    The hook is tyro's internal one (``tyro._errors.on_parse_error``, tyro 1.0); without it
    the box stays."""
    errors = getattr(tyro, "_errors", None)
    hook = getattr(errors, "on_parse_error", None)
    if hook is None:
        return contextlib.nullcontext()

    def refused(event) -> None:
        if isinstance(event, errors.InstantiationFailure):
            raise ValueError(event.message)
    return hook(refused)


def _interrupt(signum: int, frame: object) -> None:
    """SIGTERM (``kill``, a scheduler's stop) ends a tool as Ctrl-C does: its cleanup runs
    (workers stopped, temporaries removed) and it prints its one line, status 130."""
    raise KeyboardInterrupt


class StepBar:
    """A tqdm bar fed by a training loop's ``progress(step, record)`` callback.

    Opened at the first report, so a refused run prints no empty bar; use as a context
    manager so it closes when the run ends or fails.
    """

    def __init__(self, total: int, desc: str):
        self.total, self.desc, self.bar = total, desc, None

    def __call__(self, step: int, record: dict[str, float]) -> None:
        from tqdm import tqdm  # the tools that draw no bar do not import it
        if self.bar is None:
            self.bar = tqdm(total=self.total, desc=self.desc, unit="step")
        self.bar.n = step
        self.bar.set_postfix({k.split("/")[-1]: f"{v:.4g}" for k, v in record.items()},
                             refresh=False)
        self.bar.refresh()

    def __enter__(self) -> StepBar:
        return self

    def __exit__(self, *exc) -> None:
        if self.bar is not None:
            self.bar.close()
