"""Reads a station log with the reference `mcap` reader, independently of the
station's own code, and prints what it found as JSON for the Rust test to check.

Usage: python read_station_log.py LOG.mcap

The Foxglove payloads are decoded with the minimal protobuf wire-format reader
below, so the check needs only the `mcap` package.
"""

import json
import struct
import sys

from mcap.reader import make_reader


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
    """Field number -> list of raw values: ints for varints, bytes otherwise."""
    out = {}
    i = 0
    while i < len(buf):
        key, i = varint(buf, i)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, i = varint(buf, i)
        elif wire in (1, 5):
            size = 8 if wire == 1 else 4
            value = bytes(buf[i : i + size])
            i += size
        elif wire == 2:
            length, i = varint(buf, i)
            value = bytes(buf[i : i + length])
            i += length
        else:
            raise ValueError(f"wire type {wire} in field {number}")
        out.setdefault(number, []).append(value)
    return out


def double(m, number):
    raw = m.get(number)
    return struct.unpack("<d", raw[0])[0] if raw else 0.0


def vector3(buf):
    m = fields(buf)
    return [double(m, 1), double(m, 2), double(m, 3)]


def point_cloud(buf):
    m = fields(buf)
    stride = struct.unpack("<I", m[4][0])[0]
    data = m.get(6, [b""])[0]
    points = [list(struct.unpack_from("<3f", data, i)) for i in range(0, len(data), stride)]
    names = [fields(f)[1][0].decode() for f in m.get(5, [])]
    return {"frame_id": m[2][0].decode(), "stride": stride, "fields": names, "points": points}


def scene_update(buf):
    entities = []
    for e in fields(buf).get(2, []):
        m = fields(e)
        cylinders = [vector3(fields(c)[2][0]) for c in m.get(10, [])]
        texts = [fields(t)[6][0].decode() for t in m.get(13, [])]
        entities.append(
            {
                "id": m[3][0].decode(),
                "arrows": len(m.get(7, [])),
                "cylinder_sizes": cylinders,
                "texts": texts,
            }
        )
    return {"entities": entities}


def main(argv):
    channels = {}
    messages = []
    with open(argv[1], "rb") as f:
        for schema, channel, message in make_reader(f).iter_messages(log_time_order=False):
            channels[channel.topic] = {
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": channel.message_encoding,
                "schema_bytes": len(schema.data),
            }
            entry = {"topic": channel.topic, "log_time": message.log_time, "publish_time": message.publish_time}
            if schema.name == "foxglove.PointCloud":
                entry["cloud"] = point_cloud(message.data)
            elif schema.name == "foxglove.SceneUpdate":
                entry["scene"] = scene_update(message.data)
            else:
                entry["hex"] = message.data.hex()
            messages.append(entry)
    json.dump({"channels": channels, "messages": messages}, sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
