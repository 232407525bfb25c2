"""The engine's user-facing errors: a mistake in what was asked for, printed without a traceback.

They live here, below every module that raises them, so the library, its command line and the service
all import them from one place that imports nothing of its own.
"""

from __future__ import annotations


class UserError(Exception):
    """A mistake in what the user asked for; the command line prints it and exits with code 2."""


class ConfigError(UserError):
    """An invalid config. `issues` holds one (dotted key path, message) pair per offending key.

    The text lists them one per line, so a person reads the same thing a program reads from `issues`.
    A problem that is not about one key (an unreadable file, an unknown preset) has the path "", and
    `source` says which input it is about: "config", "overrides" or "preset".
    """

    def __init__(self, issues: list[tuple[str, str]] | str, *, source: str = "config") -> None:
        if isinstance(issues, str):
            issues = [("", issues)]
        self.issues: list[tuple[str, str]] = list(issues)
        self.source = source
        title = "invalid config"
        keyed = [(path, message) for path, message in self.issues if path]
        if len(self.issues) == 1 and not keyed:
            text = self.issues[0][1]
        else:
            text = f"{title}:\n" + "\n".join(f"  {path or '(top level)'}: {message}" for path, message in self.issues)
        super().__init__(text)


class DatasetError(ValueError):
    """A sequence on disk is missing, malformed or inconsistent; the message names the file and the fix."""
