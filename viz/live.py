"""A live Foxglove WebSocket server fed with a game's messages (display only).

:class:`LiveServer` starts ``foxglove.start_server`` on its own ``foxglove.Context`` and a
worker thread. Whoever observes the game (the ``python -m viz`` process on Zenoh, or a
thread of the in-process ``sim play``) hands it every message with :meth:`LiveServer.put`,
which only queues: the game never waits for the view. The worker

* logs each message on its raw JSON channel (topic = the relative key, same schema and
  payload as ``record.mcap``'s raw channels), for the Plot and Raw Messages panels, when a
  client subscribed to it;
* folds it into a :class:`viz.convert.GameView` and logs that view's ``foxglove.*`` frames,
  at most ``max_rate_hz`` per wall second (a lockstep game runs faster than anyone
  watches), every tick's events, and the static world again every few seconds for viewers
  who connect late;
* at :meth:`stop`, drains the queue, logs the last frame and keeps showing it for
  ``linger_s`` (re-sent every second) before closing the server.

Log times are game time (ns), as in the record, so a live view and a recorded one line up.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from typing import Any

from protocol import keys
from protocol.bus import MemoryHub
from protocol.cli import StopFlag
from protocol.errors import MttError
from protocol.messages import Envelope
from protocol.scenario import Scenario
from sim.record import RecordError, json_schema, payload_json
from viz.address import FoxgloveAddressError, parse_address, port_free, ws_url
from viz.convert import SCENE_TOPICS, T_EVENTS, T_METRICS, T_TF, GameView, ViewMessage, map_topic, metrics_schema

log = logging.getLogger(__name__)

__all__ = ["FoxgloveServerError", "LiveServer", "serve_in_process"]

WORLD_EVERY_S = 2.0    # the static world again, for viewers who connect late
LINGER_RESEND_S = 1.0  # while lingering after the game, the last frame again


class FoxgloveServerError(MttError, ConnectionError):
    """The Foxglove WebSocket server could not start on ``host``:``port`` (``reason`` says why)."""

    def __init__(self, host: str, port: int, reason: str) -> None:
        super().__init__(f"--foxglove {host}:{port}: cannot start the Foxglove WebSocket server: {reason}")
        self.host = host
        self.port = port
        self.reason = reason


class LiveServer:
    """Foxglove WebSocket server + the worker that turns game messages into its channels.

    Parameters
    ----------
    scenario : Scenario
    host, port : str, int
        Where to listen (port 0: any free port; see :attr:`port`).
    max_rate_hz : float
        At most this many scene frames per wall second.
    raw : bool
        Also publish the raw messages as JSON channels.
    """

    def __init__(self, scenario: Scenario, host: str, port: int, *, max_rate_hz: float = 15.0, raw: bool = True,
                 name: str = "mtt-sensornet") -> None:
        import foxglove  # noqa: PLC0415 - the Rust extension only where a live view is asked for
        from foxglove import channels as fch  # noqa: PLC0415 - same

        self._fox = foxglove
        self._fch = fch
        self.scenario = scenario
        self.context = foxglove.Context()
        try:
            self.server = foxglove.start_server(name=f"{name} ({scenario.name})", host=host, port=port,
                                                context=self.context)
        except Exception as exc:  # the SDK raises its own error type with the OS reason in the text
            raise FoxgloveServerError(host, port, str(exc).splitlines()[0][:200] if str(exc) else type(exc).__name__) \
                from None
        self.host = host
        self.port = int(self.server.port)
        self.url = ws_url(host, self.port)
        self.view = GameView(scenario)
        self.period_s = 1.0 / max_rate_hz if max_rate_hz > 0 else 0.0
        self.raw = raw
        self._channels: dict[str, Any] = {}
        self._raw_channels: dict[str, Any] = {}
        self._queue: queue.Queue[tuple[str, Envelope] | None] = queue.Queue()
        self._last_frame: list[ViewMessage] = []
        self._world = self.view.world(0.0)
        self._last_world = 0.0
        self._last_frame_wall = 0.0
        self.stats = {"messages": 0, "frames": 0, "raw_logged": 0}
        self._lock = threading.Lock()
        # advertise what every game has from the start: a client sees the schemas at once
        for topic in (*SCENE_TOPICS, T_TF):
            self._channel(topic, "SceneUpdate" if topic != T_TF else "FrameTransforms")
        self._channel(T_EVENTS, "Log")
        for s in scenario.sensors:
            self._channel(map_topic("sensor", s.id), "LocationFix")
        self._json_channel(T_METRICS, metrics_schema())
        self._stopped = False
        self._thread = threading.Thread(target=self._run, name="viz-live", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ channels
    def _channel(self, topic: str, schema_name: str) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            cls = getattr(self._fch, f"{schema_name}Channel")
            ch = cls(topic, context=self.context)
            self._channels[topic] = ch
        return ch

    def _json_channel(self, topic: str, schema: dict[str, Any]) -> Any:
        ch = self._channels.get(topic)
        if ch is None:
            ch = self._fox.Channel(topic, schema=schema, message_encoding="json", context=self.context)
            self._channels[topic] = ch
        return ch

    def _log(self, vm: ViewMessage) -> None:
        if vm.json_schema is not None:
            self._json_channel(vm.topic, vm.json_schema).log(vm.message, log_time=vm.log_time_ns)
        else:
            self._channel(vm.topic, type(vm.message).__name__).log(vm.message, log_time=vm.log_time_ns)

    def _log_raw(self, rel: str, env: Envelope) -> None:
        ch = self._raw_channels.get(rel)
        if ch is None:
            ch = self._fox.Channel(rel, schema=json_schema(type(env.msg)), message_encoding="json",
                                   context=self.context, metadata={"key": rel})
            self._raw_channels[rel] = ch
        if not ch.has_sinks():
            return
        try:
            ch.log(payload_json(env), log_time=int(round(env.t_s * 1e9)))
        except RecordError:
            return
        self.stats["raw_logged"] += 1

    # ------------------------------------------------------------------ input
    def put(self, rel: str, env: Envelope) -> None:
        """Hand over one game message (any thread; never blocks)."""
        self._queue.put((rel, env))

    def _wants_frames(self) -> bool:
        return any(ch.has_sinks() for t, ch in self._channels.items() if t != T_EVENTS)

    def _emit(self, outs: list[ViewMessage]) -> None:
        frame = [vm for vm in outs if vm.topic != T_EVENTS]
        for vm in outs:
            self._log(vm)
        if frame:
            with self._lock:
                self._last_frame = frame
            self.stats["frames"] += 1
            self._last_frame_wall = time.monotonic()

    def _run(self) -> None:
        while True:
            now = time.monotonic()
            if now - self._last_world >= WORLD_EVERY_S:
                for vm in self._world:
                    self._log(vm)
                self._last_world = now
            try:
                item = self._queue.get(timeout=0.05)
            except queue.Empty:
                if self.view.pending and now - self._last_frame_wall >= self.period_s:
                    self._emit(self.view.flush())
                continue
            if item is None:
                break
            rel, env = item
            self.stats["messages"] += 1
            if self.raw:
                self._log_raw(rel, env)
            due = now - self._last_frame_wall >= self.period_s and self._wants_frames()
            try:
                outs = self.view.feed(rel, env, frame=due)
            except Exception:  # a view bug must not stop the game's observer; it is logged with its traceback
                log.exception("viz: could not draw %s", rel)
                continue
            if outs:
                self._emit(outs)

    # ------------------------------------------------------------------ end
    def stop(self, linger_s: float = 0.0, stop_event: threading.Event | StopFlag | None = None) -> None:
        """Drain what was put, draw the last frame, keep it up ``linger_s`` seconds, close (idempotent)."""
        if self._stopped:
            return
        self._stopped = True
        self._queue.put(None)
        self._thread.join()
        self._emit(self.view.flush() or self.view.frame())
        deadline = time.monotonic() + max(0.0, linger_s)
        while time.monotonic() < deadline and not (stop_event is not None and stop_event.is_set()):
            for vm in self._world + self._last_frame:
                self._log(vm)
            time.sleep(min(LINGER_RESEND_S, max(0.0, deadline - time.monotonic())))
        self.server.stop()


def serve_in_process(scenario: Scenario, address: str, game: str = keys.DEFAULT_GAME) -> tuple[LiveServer, MemoryHub]:
    """A live view of an in-process game: the server and the hub to play on (``play_in_process(hub=...)``).

    An observer endpoint ``viz`` on the hub hands every message but the acks to the server's
    queue, in the game's thread; the server's worker thread does the rest.
    """
    host, port = parse_address(address)
    if not port_free(host, port):
        raise FoxgloveAddressError(address, f"{host}:{port} is in use (another live view?)")
    live = LiveServer(scenario, host, port)
    hub = MemoryHub()

    def observe(rel: str, env: Envelope) -> None:
        if not rel.startswith("ack/"):
            live.put(rel, env)

    hub.endpoint(game, "viz").subscribe("**", observe)
    print(f"viz: Foxglove live view at {live.url}", flush=True)
    return live, hub
