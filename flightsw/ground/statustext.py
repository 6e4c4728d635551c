"""STATUSTEXT: the link's own texts and the vehicle's operator texts, sent in MAVLink's chunks.

The link's own events (`flightsw.ground.events`) wait in its `EventReporter`'s
queue, the vehicle's in `flightsw.ground.vehicle.Vehicle.take_event`; the link's
go first. A text longer than one STATUSTEXT (50 bytes) goes in chunks that
share an id, the last ending in a NUL (MAVLink's rule), so a ground station
puts it together again.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable

from pymavlink.dialects.v20 import common as mavlink

from flightsw.ground.context import LinkContext

STATUSTEXT_CHUNK = 50         # STATUSTEXT.text bytes
STATUSTEXT = mavlink.MAVLink_statustext_message


class StatusTexts:
    """The STATUSTEXT queue: texts to chunks, one chunk a call.

    Parameters
    ----------
    ctx : LinkContext
        Its `LinkContext.events` queue holds the link's own texts.
    take_event : callable
        ``take_event() -> (severity, text) or None``: the vehicle's next operator text.
    """

    def __init__(self, ctx: LinkContext, take_event: Callable[[], tuple[int, str] | None]) -> None:
        self._ctx = ctx
        self._own = ctx.events.queue
        self._take_event = take_event
        self._chunks: deque[tuple[int, bytes, int, int]] = deque()
        self._statustext_id = 0

    def send_one(self) -> bool:
        """Send the next chunk (of the next text, when the last one is all sent).

        Returns
        -------
        bool
            False when there was nothing to send.
        """
        chunks = self._chunks
        if not chunks:
            event = self._own.popleft() if self._own else self._take_event()
            if event is None:
                return False
            self._queue(*event)
        severity, chunk, text_id, seq = chunks.popleft()
        self._ctx.write(self._ctx.pack(STATUSTEXT, severity, chunk, text_id, seq))
        return True

    def send(self, limit: int) -> None:
        """Send up to ``limit`` chunks now.

        Parameters
        ----------
        limit : int
            Most chunks to send; the rest go out with later calls.
        """
        for _ in range(limit):
            if not self.send_one():
                return

    def _queue(self, severity: int, text: str) -> None:
        data = text.encode("utf-8", "replace")
        n = STATUSTEXT_CHUNK
        if len(data) <= n:
            self._chunks.append((severity, data, 0, 0))
            return
        self._statustext_id = self._statustext_id % 0xFFFF + 1
        parts = [data[i:i + n] for i in range(0, len(data), n)]
        if len(parts[-1]) == n:
            parts.append(b"")  # the last chunk must end with a NUL (MAVLink STATUSTEXT)
        for seq, part in enumerate(parts):
            self._chunks.append((severity, part, self._statustext_id, seq))
