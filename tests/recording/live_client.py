"""A Foxglove WebSocket client written from the protocol's description (the `websockets` package
from PyPI, not the Foxglove SDK the recorder serves with): it connects to the live view, lists
the channels the server advertises, subscribes to the given topics, counts the messages that
arrive for each in SECONDS and keeps the last payload of each, and prints one JSON object.

    python live_client.py ws://127.0.0.1:8765 SECONDS TOPIC...
"""

import json
import struct
import sys
import time

from websockets.sync.client import connect

MESSAGE_DATA = 0x01  # binary opcode: u32 subscription id, u64 log time, payload (little-endian)


def main(url, seconds, topics):
    report = {"subprotocol": None, "server": None, "channels": {}, "received": {}, "last": {}}
    with connect(url, subprotocols=["foxglove.sdk.v1"], open_timeout=10) as ws:
        report["subprotocol"] = ws.subprotocol
        deadline = time.monotonic() + 5
        subscribed = {}
        # Advertisements come first; subscribe as soon as every wanted topic is known.
        while time.monotonic() < deadline and len(subscribed) < len(topics):
            frame = ws.recv(timeout=5)
            if isinstance(frame, bytes):
                continue
            op = json.loads(frame)
            if op["op"] == "serverInfo":
                report["server"] = op.get("name")
            elif op["op"] == "advertise":
                for ch in op["channels"]:
                    report["channels"][ch["topic"]] = {
                        "encoding": ch["encoding"],
                        "schemaName": ch["schemaName"],
                        "schemaEncoding": ch.get("schemaEncoding"),
                    }
                    if ch["topic"] in topics and ch["topic"] not in subscribed.values():
                        sub = len(subscribed) + 1
                        subscribed[sub] = ch["topic"]
                        ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": ch["id"]}]}))
        report["received"] = {t: 0 for t in topics}
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            try:
                frame = ws.recv(timeout=max(0.01, end - time.monotonic()))
            except TimeoutError:
                break
            if isinstance(frame, bytes) and frame[0] == MESSAGE_DATA:
                sub, log_time = struct.unpack_from("<IQ", frame, 1)
                topic = subscribed.get(sub)
                if topic is None:
                    continue
                report["received"][topic] += 1
                payload = frame[13:]
                encoding = report["channels"][topic]["encoding"]
                report["last"][topic] = json.loads(payload) if encoding == "json" else len(payload)
    print(json.dumps(report, indent=1, sort_keys=True))


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]), sys.argv[3:])
