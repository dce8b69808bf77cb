"""Errors the library raises for bad input, so adapters can name the field at fault."""

from __future__ import annotations


class InputError(ValueError):
    """A caller's argument is wrong; `field` names it the way the HTTP APIs spell it."""

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}")
        self.field = field
        self.message = message
