"""A Foxglove WebSocket client written from the published protocol, independent of
the station's code and of Foxglove's SDK: it connects to a live view, lists the
advertised channels with their schemas, subscribes to all of them, decodes
protobuf messages from the advertised FileDescriptorSets (Python's `protobuf`)
and JSON ones as JSON, fetches an asset, and prints one JSON report.

Usage: python foxglove_client.py PORT [--topics T1,T2,...] [--seconds S] [--asset URI]

It waits until every topic of --topics has given a message, or S seconds.
"""

import argparse
import asyncio
import base64
import json
import struct
import sys
import time

import websockets
from google.protobuf import descriptor_pb2, descriptor_pool, json_format, message_factory

SUBPROTOCOL = "foxglove.sdk.v1"
MESSAGE_DATA = 0x01
FETCH_ASSET_RESPONSE = 0x04


def protobuf_class(channel):
    fds = descriptor_pb2.FileDescriptorSet.FromString(base64.b64decode(channel["schema"]))
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    # Add files once their imports are in, whatever order the set lists them.
    while pending:
        added = [f for f in pending if all(_known(pool, d) for d in f.dependency)]
        if not added:
            raise ValueError(f"{channel['topic']}: unresolvable imports")
        for f in added:
            pool.Add(f)
            pending.remove(f)
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(channel["schemaName"]))


def _known(pool, name):
    try:
        pool.FindFileByName(name)
        return True
    except KeyError:
        return False


async def run(port, topics, seconds, asset):
    report = {"server": None, "channels": {}, "messages": {}, "asset": None}
    async with websockets.connect(
        f"ws://127.0.0.1:{port}", subprotocols=[SUBPROTOCOL], max_size=None
    ) as ws:
        decoders = {}
        subscribed = {}
        deadline = time.monotonic() + seconds
        asked_asset = False
        while time.monotonic() < deadline:
            try:
                frame = await asyncio.wait_for(ws.recv(), timeout=1.0)
            except asyncio.TimeoutError:
                frame = None
            if isinstance(frame, str):
                op = json.loads(frame)
                if op.get("op") == "serverInfo":
                    report["server"] = {
                        "name": op.get("name"),
                        "capabilities": op.get("capabilities", []),
                    }
                    if asset and "assets" in op.get("capabilities", []) and not asked_asset:
                        await ws.send(json.dumps({"op": "fetchAsset", "uri": asset, "requestId": 1}))
                        asked_asset = True
                elif op.get("op") == "advertise":
                    subscriptions = []
                    for ch in op["channels"]:
                        report["channels"][ch["topic"]] = {
                            "encoding": ch["encoding"],
                            "schemaName": ch["schemaName"],
                            "schemaEncoding": ch.get("schemaEncoding"),
                        }
                        if ch["encoding"] == "protobuf":
                            decoders[ch["id"]] = (ch["topic"], protobuf_class(ch))
                        else:
                            decoders[ch["id"]] = (ch["topic"], None)
                        sub = len(subscribed) + 1
                        subscribed[sub] = ch["id"]
                        subscriptions.append({"id": sub, "channelId": ch["id"]})
                    await ws.send(json.dumps({"op": "subscribe", "subscriptions": subscriptions}))
            elif isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                topic, cls = decoders[subscribed[sub]]
                payload = frame[13:]
                if cls is None:
                    message = json.loads(payload)
                else:
                    message = json_format.MessageToDict(
                        cls.FromString(payload), preserving_proto_field_name=True
                    )
                    if topic.endswith("points"):
                        # Raw point bytes say little as base64: keep their size.
                        message["data_bytes"] = len(base64.b64decode(message.pop("data", "")))
                seen = report["messages"].setdefault(topic, {"count": 0})
                seen["count"] += 1
                seen["last"] = message
                seen["log_time"] = log_time
            elif isinstance(frame, bytes) and frame[0] == FETCH_ASSET_RESPONSE:
                request_id, status, error_len = struct.unpack_from("<IBI", frame, 1)
                error = frame[10 : 10 + error_len].decode()
                data = frame[10 + error_len :]
                report["asset"] = {"status": status, "error": error, "bytes": len(data),
                                   "text": data.decode(errors="replace")}
            have_all = all(t in report["messages"] for t in topics)
            if have_all and (not asset or report["asset"] is not None):
                break
    json.dump(report, sys.stdout)


def main():
    p = argparse.ArgumentParser()
    p.add_argument("port", type=int)
    p.add_argument("--topics", default="")
    p.add_argument("--seconds", type=float, default=60.0)
    p.add_argument("--asset", default=None)
    a = p.parse_args()
    topics = [t for t in a.topics.split(",") if t]
    asyncio.run(run(a.port, topics, a.seconds, a.asset))


if __name__ == "__main__":
    main()
