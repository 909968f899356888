"""Optional extras (pyproject's [project.optional-dependencies]): a missing one is named, with the command that
installs it, in one sentence; our CLIs print that sentence and exit non-zero instead of showing a traceback."""

from __future__ import annotations

import functools
import importlib
from collections.abc import Callable
from types import ModuleType
from typing import TypeVar

DISTRIBUTION = "lerobot_policy_quest"
F = TypeVar("F", bound=Callable)


class MissingExtra(ImportError):
    """An optional dependency is not installed; the message says which extra installs it, and how."""

    def __init__(self, what: str, extra: str, error: ImportError):
        extras = "extras" if "," in extra else "extra"
        # A missing module is named by its top package; LeRobot's own checks raise an ImportError whose first
        # sentence names the package (the rest is LeRobot's install command, which would be a second one).
        reason = (f"no module named {error.name.split('.')[0]!r}" if isinstance(error, ModuleNotFoundError)
                  and error.name else str(error).split(". ")[0].rstrip("."))
        super().__init__(f"{what} needs the {extra} {extras} ({reason}): pip install '{DISTRIBUTION}[{extra}]'")


def require(module: str, extra: str, what: str) -> ModuleType:
    """Import `module` (of the `extra` extra) for `what` (the feature a user asked for: a CLI flag, an env)."""
    try:
        return importlib.import_module(module)
    except ImportError as error:  # it, or something it imports, is missing (or blocked in sys.modules)
        raise MissingExtra(what, extra, error) from error


def pyplot(what: str) -> ModuleType:
    """matplotlib's pyplot on the file-only Agg backend (plots are written, never shown)."""
    require("matplotlib", "viz", what).use("Agg")
    return require("matplotlib.pyplot", "viz", what)


def exits_on_missing_extra(program: str) -> Callable[[F], F]:
    """Decorate a CLI entry point: a MissingExtra ends it with `<program>: <the sentence>` and exit status 1."""

    def decorate(main: F) -> F:
        @functools.wraps(main)
        def run(*args, **kwargs):
            try:
                return main(*args, **kwargs)
            except MissingExtra as error:
                raise SystemExit(f"{program}: {error}") from error

        return run  # type: ignore[return-value]

    return decorate
