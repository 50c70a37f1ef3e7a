"""Errors a user can fix: the CLI prints them as one line and exits non-zero."""
from __future__ import annotations

from scl_framework.maps import MapError
from scl_framework.registry import UnknownNameError


class UserError(Exception):
    """Bad input named precisely (file, row, value) in the message."""


class DataError(UserError, ValueError):
    """Malformed input data: the message names the file, the row and the reason."""


# Errors raised by lower layers that are user errors too: the CLI reports all of these as one line.
USER_ERRORS: tuple[type[BaseException], ...] = (UserError, UnknownNameError, MapError, FileNotFoundError)
