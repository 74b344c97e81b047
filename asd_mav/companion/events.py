"""The companion's events: logged on ``/events`` (vehicle time) and, when said, told to the operator."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from asd_mav.mcaplog.writer import SessionLog

Notify = Callable[[str, str], None]  # (kind, text)


class Events:
    """``event`` logs; ``say`` logs at the latest vehicle time (``now_us``) and notifies; rejected inputs are
    counted per ``MESSAGE:reason`` and logged the first 5 times and every 100th."""

    def __init__(self, log: SessionLog | None, notify: Notify | None, now_us: Callable[[], int]) -> None:
        self._log = log
        self._notify = notify
        self._now_us = now_us
        self.rejected: dict[str, int] = {}

    def event(self, kind: str, text: str, t_us: int, **fields: Any) -> None:
        if self._log is not None:
            self._log.event(kind, text, publish_time_ns=t_us * 1000, **fields)

    def notify(self, kind: str, text: str) -> None:
        if self._notify is not None:
            self._notify(kind, text)

    def say(self, kind: str, text: str) -> None:
        self.event(kind, text, self._now_us())
        self.notify(kind, text)

    def reject(self, msg_type: str, why: str) -> None:
        key = f"{msg_type}:{why}"
        n = self.rejected.get(key, 0) + 1
        self.rejected[key] = n
        if n <= 5 or n % 100 == 0:
            self.event("rejected_input", f"{msg_type} rejected ({why}), {n} so far", self._now_us())
