"""User-facing errors: bad input is reported as one line naming the field, never a traceback."""

from __future__ import annotations


class InputError(ValueError):
    """A user input is out of range. ``field`` names it, ``accepted`` says what is allowed."""

    def __init__(self, field: str, accepted: str, got: object = None):
        self.field = field
        self.accepted = accepted
        self.got = got
        shown = "" if got is None else f" (got {got!r})"
        super().__init__(f"{field}: expected {accepted}{shown}")
