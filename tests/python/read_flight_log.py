"""Reads an edge flight log with the reference `mcap` reader, independently of the
edge's own code, and checks what a person opening it would rely on.

Usage: python read_flight_log.py LOG.mcap [--allow-truncated]

The protobuf payloads are decoded with the minimal wire-format reader below, so
the check needs only the `mcap` package.
"""

import struct
import sys

from mcap.reader import NonSeekingReader, make_reader

TOPICS = {
    "/edge/cycle": "edge.log.Cycle",
    "/edge/input": "edge.log.CycleInput",
    "/edge/event": "edge.log.Event",
    "/edge/targets": "edge.log.Targets",
    "/edge/command": "edge.log.Command",
    "/edge/config": "edge.log.Config",
    "/edge/stats": "edge.log.Stats",
}


def varint(buf, i):
    value = shift = 0
    while True:
        b = buf[i]
        i += 1
        value |= (b & 0x7F) << shift
        if b < 0x80:
            return value, i
        shift += 7


def fields(buf):
    """Field number -> list of raw values (ints, bytes, or doubles)."""
    out = {}
    i = 0
    while i < len(buf):
        key, i = varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire == 1:
            value = struct.unpack_from("<d", buf, i)[0]
            i += 8
        elif wire == 2:
            length, i = varint(buf, i)
            value = bytes(buf[i : i + length])
            i += length
        elif wire == 5:
            value = struct.unpack_from("<f", buf, i)[0]
            i += 4
        else:
            raise ValueError(f"wire type {wire} in field {number}")
        out.setdefault(number, []).append(value)
    return out


def doubles(values):
    """A repeated double, packed (proto3's default) or not."""
    result = []
    for v in values:
        if isinstance(v, bytes):
            result.extend(struct.unpack(f"<{len(v) // 8}d", v))
        else:
            result.append(v)
    return result


def main(argv):
    path = argv[1]
    allow_truncated = "--allow-truncated" in argv
    counts = {}
    cycles = []
    with open(path, "rb") as f:
        # A killed edge leaves no summary or footer: read such a log front to back.
        reader = NonSeekingReader(f) if allow_truncated else make_reader(f)
        try:
            for schema, channel, message in reader.iter_messages(log_time_order=False):
                assert channel.topic in TOPICS, f"unexpected topic {channel.topic}"
                assert schema.encoding == "protobuf", schema.encoding
                assert channel.message_encoding == "protobuf"
                assert schema.name == TOPICS[channel.topic], (schema.name, channel.topic)
                assert len(schema.data) > 0, "schema carries no descriptors"
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                if channel.topic == "/edge/cycle":
                    m = fields(message.data)
                    q = doubles(m.get(3, []))
                    assert len(q) == 7, f"q has {len(q)} values"
                    t_ns = m.get(2, [0])[0]
                    assert t_ns == message.log_time, "log time is not the robot time"
                    cycles.append((m.get(1, [0])[0], t_ns))
        except Exception as e:  # noqa: BLE001 - a truncated log ends in any of several errors
            if not allow_truncated or isinstance(e, AssertionError):
                raise
            print(f"log ends early: {type(e).__name__}: {e}")
    assert cycles, "no /edge/cycle messages"
    indices = [c for c, _ in cycles]
    assert indices == list(range(indices[0], indices[0] + len(indices))), "cycles are not contiguous"
    times = [t for _, t in cycles]
    assert all(a <= b for a, b in zip(times, times[1:])), "robot time goes backwards"
    assert counts.get("/edge/input") == counts.get("/edge/cycle") or allow_truncated
    for topic in sorted(counts):
        print(f"{topic:16} {counts[topic]:8}")
    print(f"cycles {indices[0]}..{indices[-1]}, robot time {times[0] * 1e-9:.3f}..{times[-1] * 1e-9:.3f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
