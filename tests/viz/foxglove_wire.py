"""Test helpers: decode Foxglove's protobuf messages from their schema, and speak Foxglove's WebSocket protocol.

Independent of the code under test: protobuf classes are built with google.protobuf from
the FileDescriptorSet the schema carries (what Foxglove itself does), and the WebSocket
client follows the protocol's spec (JSON ``serverInfo`` / ``advertise`` / ``subscribe``;
binary message data: opcode 0x01, uint32 subscription id, uint64 log time, payload).
"""

from __future__ import annotations

import asyncio
import base64
import json
import struct
from collections.abc import Callable
from typing import Any, cast

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from google.protobuf.json_format import MessageToDict

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
OP_MESSAGE_DATA = 0x01


Decoder = Callable[[bytes], dict[str, Any]]


def protobuf_decoder(schema_name: str, schema_data: bytes) -> Decoder:
    """bytes -> dict (protobuf JSON names, defaults included) for one ``foxglove.*`` schema."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(schema_data)
    pool = descriptor_pool.DescriptorPool()
    for f in fds.file:
        pool.Add(f)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema_name))

    def decode(data: bytes) -> dict[str, Any]:
        return cast(dict[str, Any], MessageToDict(cls.FromString(data), always_print_fields_with_no_presence=True))

    return decode


def decode_view(vm: Any) -> dict[str, Any]:
    """A viz.convert.ViewMessage as a dict, through its protobuf encoding (or JSON)."""
    if vm.json_schema is not None:
        return cast(dict[str, Any], json.loads(json.dumps(vm.message)))
    schema = type(vm.message).get_schema()
    return protobuf_decoder(schema.name, bytes(schema.data))(vm.message.encode())


async def connect_and_collect(url: str, want_topics: Callable[[dict[str, Any]], list[str]], n_messages: int,
                              timeout_s: float) -> tuple[str | None, Any, dict[str, Any], dict[str, list[Any]]]:
    """Connect, wait until every topic of ``want_topics(channels)`` is advertised, subscribe, and
    collect ``n_messages`` decoded messages per subscribed topic. Returns (subprotocol, channels, messages)."""
    protocols = [websockets.Subprotocol(p) for p in SUBPROTOCOLS]
    async with websockets.connect(url, subprotocols=protocols, max_size=None) as ws:
        channels: dict[str, dict[str, Any]] = {}
        server_info = None
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout_s
        topics: list[str] = []
        while not topics:
            frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - loop.time()))
            if isinstance(frame, bytes):
                continue
            d = json.loads(frame)
            if d["op"] == "serverInfo":
                server_info = d
            elif d["op"] == "advertise":
                for c in d["channels"]:
                    channels[c["topic"]] = c
                topics = want_topics(channels)
        subs = {i + 1: channels[t] for i, t in enumerate(topics)}
        await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": i, "channelId": c["id"]}
                                                                      for i, c in subs.items()]}))
        decoders: dict[int, Decoder] = {}
        for i, c in subs.items():
            if c["encoding"] == "protobuf":
                decoders[i] = protobuf_decoder(c["schemaName"], base64.b64decode(c["schema"]))
            else:
                decoders[i] = json.loads
        got: dict[str, list[Any]] = {c["topic"]: [] for c in subs.values()}
        while any(len(v) < n_messages for v in got.values()):
            frame = await asyncio.wait_for(ws.recv(), max(0.1, deadline - loop.time()))
            if not isinstance(frame, bytes) or frame[0] != OP_MESSAGE_DATA:
                continue
            sub_id, log_time = struct.unpack_from("<IQ", frame, 1)
            got[subs[sub_id]["topic"]].append((log_time, decoders[sub_id](bytes(frame[13:]))))
        return ws.subprotocol, server_info, channels, got
