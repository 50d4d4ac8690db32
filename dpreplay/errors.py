"""Exceptions that the CLI turns into one-sentence messages.

``UsageError`` and ``ConfigError`` are the user's to fix (exit status 2);
``InputError`` is a data file that cannot be used at all (exit status 1).
"""


class DpreplayError(Exception):
    exit_code = 1


class UsageError(DpreplayError):
    exit_code = 2


class ConfigError(UsageError):
    """A configuration file or --set value that does not fit the schema."""

    def __init__(self, message: str, source: str | None = None, key: str | None = None):
        where = f"{source}: " if source else ""
        what = f"key '{key}': " if key else ""
        super().__init__(f"{where}{what}{message}")
        self.source = source
        self.key = key


class InputError(DpreplayError):
    exit_code = 1
