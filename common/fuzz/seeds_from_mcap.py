#!/usr/bin/env python3
"""Seeds the wire fuzz corpora with real messages from MCAP recordings.

    seeds_from_mcap.py [--per-schema N] [--out corpus] FILE.mcap...

A station recording (`station run --record station.mcap`, or the demo's
`station.mcap`) stores every wire message as it arrived, under its schema
`debris.wire.<Message>`; an edge flight log (`edge --record run.mcap`) stores
`edge.log.<Record>`. Each message becomes `OUT/<target>/<schema>-<hash>`, at
most N per schema (default 50), duplicates once. Needs the `mcap` package
(tools/requirements.txt).
"""

import argparse
import hashlib
import pathlib
import sys

from mcap.reader import make_reader

WIRE_TARGETS = {
    "DepthFrame": "wire_depth_frame",
    "GroundTruth": "wire_ground_truth",
    "EdgeState": "wire_edge_state",
    "Heartbeat": "wire_heartbeat",
    "EdgeEvent": "wire_edge_event",
    "EventHistory": "wire_event_history",
    "CommandRequest": "wire_command_request",
    "TargetsRequest": "wire_targets_request",
    "ParamsRequest": "wire_params_request",
    "Ack": "wire_ack",
    "SequenceReport": "wire_sequence_report",
    "ReducedCloud": "wire_reduced_cloud",
}

# The byte `flight_log_records` picks a record type by (bodies.rs).
FLIGHT_LOG_RECORDS = [
    "Cycle",
    "CycleInput",
    "Event",
    "Targets",
    "Command",
    "Config",
    "ParamChange",
    "Stats",
]


def seed_for(schema: str, data: bytes):
    """The target and input a message of `schema` seeds, or None."""
    package, _, name = schema.rpartition(".")
    if package == "debris.wire" and name in WIRE_TARGETS:
        return WIRE_TARGETS[name], data
    if package == "edge.log" and name in FLIGHT_LOG_RECORDS:
        return "flight_log_records", bytes([FLIGHT_LOG_RECORDS.index(name)]) + data
    return None


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("recordings", nargs="+", type=pathlib.Path)
    parser.add_argument("--out", type=pathlib.Path, default=pathlib.Path("corpus"))
    parser.add_argument("--per-schema", type=int, default=50)
    args = parser.parse_args()
    taken: dict[str, int] = {}
    for recording in args.recordings:
        with recording.open("rb") as f:
            for schema, _channel, message in make_reader(f).iter_messages():
                if schema is None or taken.get(schema.name, 0) >= args.per_schema:
                    continue
                seed = seed_for(schema.name, message.data)
                if seed is None:
                    continue
                target, data = seed
                folder = args.out / target
                folder.mkdir(parents=True, exist_ok=True)
                path = folder / f"{schema.name}-{hashlib.sha1(data).hexdigest()[:16]}"
                if not path.exists():
                    path.write_bytes(data)
                    taken[schema.name] = taken.get(schema.name, 0) + 1
    for schema, count in sorted(taken.items()):
        print(f"{count:4} {schema}")
    if not taken:
        print("no wire or flight-log messages found", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
