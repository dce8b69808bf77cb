"""The object words of a prompt, as the wire and the library both read them (no tokenizer needed)."""

from __future__ import annotations


def split_objects(prompt: str) -> list[str]:
    """The default object list: the comma-separated entries of the prompt."""
    return [p.strip() for p in prompt.split(",") if p.strip()]
