"""Game time for the bridge's poses: the last ``clock`` Tick plus elapsed wall time times the speed."""

from __future__ import annotations

from collections import deque


# --------------------------------------------------------------------------- game clock
class GameClock:
    """Game time from the ``clock`` Ticks: last tick + elapsed wall time * speed.

    ``speed`` given: used as is. Otherwise estimated as the slope of game time over wall
    time across the last ``window`` ticks (1.0 until two ticks are seen). The estimate never
    runs more than ``max_extrapolation_s`` past the last tick (a paused game stops the
    clock), and never goes backwards while ticks arrive.
    """

    def __init__(self, start_s: float, speed: float | None = None, max_extrapolation_s: float = 2.0,
                 window: int = 20) -> None:
        self.start_s = start_s
        self.speed = speed
        self.max_extrapolation_s = max_extrapolation_s
        self._ticks: deque[tuple[float, float]] = deque(maxlen=window)  # (wall, game)
        self._last_out = 0.0

    def on_tick(self, t_game_s: float, now_s: float) -> None:
        if self._ticks and t_game_s < self._ticks[-1][1]:
            self._ticks.clear()  # a new game (or a restarted sim): start over
            self._last_out = 0.0
        self._ticks.append((now_s, t_game_s))

    def estimated_speed(self) -> float:
        if self.speed is not None:
            return self.speed
        if len(self._ticks) < 2:
            return 1.0
        (w0, g0), (w1, g1) = self._ticks[0], self._ticks[-1]
        if w1 - w0 < 1e-3 or g1 <= g0:
            return 1.0
        return (g1 - g0) / (w1 - w0)

    def now(self, now_s: float) -> float:
        if not self._ticks:
            return max(0.0, now_s - self.start_s)
        w, g = self._ticks[-1]
        ahead = min(max(0.0, (now_s - w) * self.estimated_speed()), self.max_extrapolation_s)
        t = max(g + ahead, self._last_out)
        self._last_out = t
        return t

    @property
    def has_ticks(self) -> bool:
        return bool(self._ticks)
