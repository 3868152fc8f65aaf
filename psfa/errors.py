"""Errors the user can act on. Each carries a stable ``code`` the API maps to a problem type."""

from __future__ import annotations


class UserError(Exception):
    """Bad input or a missing prerequisite; the message says what to do. ``code`` is stable."""

    code = "bad-input"

    def __init__(self, message: str, code: str | None = None) -> None:
        super().__init__(message)
        if code:
            self.code = code


class InputMediaError(UserError):
    """A media file cannot be used (unreadable, no audio, too short, no face ...)."""

    code = "invalid-media"
