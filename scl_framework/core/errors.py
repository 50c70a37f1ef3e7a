"""Errors a user can fix: the CLI prints them as one line and exits non-zero."""
from __future__ import annotations

from scl_framework.core.maps import MapError


class UserError(Exception):
    """Bad input named precisely (file, row, value) in the message."""


class UnknownNameError(UserError, LookupError):
    """An unknown strategy / predictor / environment / plugin name."""

    def __str__(self) -> str:  # LookupError would quote the message
        return str(self.args[0])


class DataError(UserError, ValueError):
    """Malformed input data: the message names the file, the row and the reason."""


# Errors raised by lower layers that are user errors too: the CLI reports all of these as one line.
USER_ERRORS: tuple[type[BaseException], ...] = (UserError, MapError, FileNotFoundError)
