"""The project's errors: small, on builtins, with the failing data as attributes."""

from __future__ import annotations


class ConfigError(ValueError):
    """A configuration (or mission) file that cannot be used.

    ``path`` is the dotted field, ``value`` what was found, ``source`` the file
    and line when known.
    """

    def __init__(self, path: str, value: object, reason: str, source: str | None = None):
        self.path = path
        self.value = value
        self.reason = reason
        self.source = source
        where = f"{source}: " if source else ""
        shown = "" if value is None else f" = {value!r}"
        super().__init__(f"{where}{path}{shown}: {reason}")
