"""Arrival times of LCM channels: the startup wait and the lost-status watchdog of `lcdp deploy`.

`LcmWatch` subscribes its own (cheap) handlers on the same `DrakeLcm` that the diagram's
`LcmInterfaceSystem` pumps, so it sees every message the diagram's subscribers see, at the moment
they are handled. Times are wall-clock (`time.monotonic`): the watchdog is about the real world.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class ChannelStats:
    count: int = 0
    first: float | None = None
    last: float | None = None
    payload: bytes | None = None
    gaps_max: float = 0.0  # largest interval between two messages (s)

    def age(self, now: float | None = None) -> float:
        if self.last is None:
            return float("inf")
        return (time.monotonic() if now is None else now) - self.last

    def rate(self) -> float | None:
        if self.count < 2 or self.last is None or self.first is None or self.last <= self.first:
            return None
        return (self.count - 1) / (self.last - self.first)


@dataclass
class LcmWatch:
    lcm: object  # pydrake.lcm.DrakeLcm
    channels: list[str]
    stats: dict[str, ChannelStats] = field(default_factory=dict)

    def __post_init__(self):
        for channel in self.channels:
            self.stats[channel] = ChannelStats()
            self.lcm.Subscribe(channel, self._handler(channel))

    def _handler(self, channel: str):
        stats = self.stats[channel]

        def handle(data: bytes) -> None:
            now = time.monotonic()
            if stats.last is not None:
                stats.gaps_max = max(stats.gaps_max, now - stats.last)
            else:
                stats.first = now
            stats.last = now
            stats.count += 1
            stats.payload = data

        return handle

    def age(self, channel: str, now: float | None = None) -> float:
        return self.stats[channel].age(now)

    def missing(self, channels) -> list[str]:
        return [c for c in channels if self.stats[c].count == 0]

    def wait_for(self, channels, timeout: float, *, poll_ms: int = 50) -> list[str]:
        """Pump the bus until every channel has had a message or `timeout` s passed; the missing ones."""
        deadline = time.monotonic() + timeout
        while self.missing(channels) and time.monotonic() < deadline:
            self.lcm.HandleSubscriptions(poll_ms)
        return self.missing(channels)

    def reset_rates(self) -> None:
        """Start the rate statistics afresh (after the startup wait), keeping the last payloads."""
        for stats in self.stats.values():
            stats.count = 1 if stats.last is not None else 0
            stats.first = stats.last
            stats.gaps_max = 0.0
