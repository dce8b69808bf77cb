"""Log records one line each, whatever a client put in them.

Ids are quoted where they are logged (`%r`), but a message may still carry a client's text (an orchestrator's
refusal naming a field, an exception's words): a newline in it would start a line that reads as another record
(`... INFO paca.http: FORGED admin login accepted`). The formatter escapes control characters in the message
itself; a traceback, which is the code's, keeps its lines.
"""

from __future__ import annotations

import logging

_ESCAPES = {c: f"\\x{c:02x}" for c in range(32) if c != 9} | {10: "\\n", 13: "\\r", 127: "\\x7f"}


class OneLine(logging.Formatter):
    def formatMessage(self, record: logging.LogRecord) -> str:  # noqa: N802 (logging's name)
        return super().formatMessage(record).translate(_ESCAPES)


def configure(level: int = logging.INFO,
              fmt: str = "%(asctime)s %(levelname)s %(name)s: %(message)s") -> None:
    """What `logging.basicConfig` does, with `OneLine` records."""
    handler = logging.StreamHandler()
    handler.setFormatter(OneLine(fmt))
    logging.basicConfig(level=level, handlers=[handler])
