"""An independent reader of a run's recording: the `mcap` package from PyPI (not our writer's
crate) reads the file record by record, validates every JSON message against its channel's JSON
Schema (`jsonschema`), decodes every protobuf message with its channel's descriptor set
(`mcap-protobuf-support`), checks each message's log and publish time against its own stamp,
and prints what it found as one JSON object. It reads a file cut short by a killed recorder up
to where the writing stopped.

    python check_mcap.py RUN.mcap
"""

import json
import struct
import sys

import jsonschema
from mcap.exceptions import EndOfFile, RecordLengthLimitExceeded
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap_protobuf.decoder import DecoderFactory

# The stamp each of the system's messages is logged under (its own time, CLOCK_MONOTONIC ns).
STAMPS = {
    "/robot/mocap/pose": ("publish_time_ns",),
    "/robot/mocap/bodies": ("publish_time_ns",),
    "/robot/daemon/command": ("publish_time_ns",),
    "/robot/daemon/status": ("time_ns",),
    "/robot/plant/feedback": ("time_ns",),
    "/robot/plant/truth": ("time_ns",),
}
END_OF_STREAM = 2


def field(message, path):
    for key in path:
        message = message[key]
    return message


def main(path):
    schemas, channels, validators, decoders = {}, {}, {}, {}
    protobuf = DecoderFactory()
    report = {"channels": {}, "metadata": {}, "error": None}
    offset = None
    with open(path, "rb") as f:
        try:
            for record in StreamReader(f, validate_crcs=True).records:
                if isinstance(record, Schema):
                    schemas[record.id] = record
                elif isinstance(record, Channel):
                    # The summary section repeats the channels: the first one counts.
                    if record.id in channels:
                        continue
                    channels[record.id] = record
                    schema = schemas.get(record.schema_id)
                    report["channels"][record.topic] = dict(
                        schema=schema.name if schema else None,
                        schema_encoding=schema.encoding if schema else None,
                        message_encoding=record.message_encoding,
                        count=0,
                        invalid=0,
                        first_error=None,
                        not_at_stamp=0,
                        first_log_time=None,
                        last_log_time=None,
                        seq=[],
                        end_of_stream=0,
                    )
                    if schema and schema.encoding == "jsonschema":
                        text = json.loads(schema.data)
                        jsonschema.Draft202012Validator.check_schema(text)
                        validators[record.id] = jsonschema.Draft202012Validator(text)
                    elif schema and schema.encoding == "protobuf":
                        decoders[record.id] = protobuf.decoder_for(record.message_encoding, schema)
                elif isinstance(record, Metadata):
                    report["metadata"][record.name] = sorted(record.metadata)
                    if record.name == "clock":
                        offset = int(record.metadata["unix_minus_monotonic_ns"])
                elif isinstance(record, Message):
                    if offset is None:
                        raise ValueError("a message before the clock metadata record")
                    check(report, channels[record.channel_id], record, validators, decoders, offset)
        # A file cut short ends mid-record, or in the chunk being written, whose length the
        # writer fills in only when it closes it (all ones until then); anything else (a bad
        # CRC, a message of an unknown channel) fails the script.
        except (EndOfFile, struct.error, RecordLengthLimitExceeded) as e:
            report["error"] = f"{type(e).__name__}: {e}"
    for entry in report["channels"].values():
        seq = entry.pop("seq")
        entry["seq_ones_to_n"] = bool(seq) and seq == list(range(1, len(seq) + 1))
        entry["seq_min"] = min(seq) if seq else None
        entry["seq_nonzero"] = sum(1 for s in seq if s != 0)
        entry["seq_zero"] = sum(1 for s in seq if s == 0)
    print(json.dumps(report, indent=1, sort_keys=True))


def check(report, channel, record, validators, decoders, offset):
    entry = report["channels"][channel.topic]
    entry["count"] += 1
    entry["first_log_time"] = entry["first_log_time"] or record.log_time
    entry["last_log_time"] = record.log_time
    try:
        if channel.id in validators:
            message = json.loads(record.data)
            validators[channel.id].validate(message)
            at = field(message, STAMPS[channel.topic]) + offset
            if (record.log_time, record.publish_time) != (at, at):
                entry["not_at_stamp"] += 1
            if "seq" in message:
                entry["seq"].append(message["seq"])
            if channel.topic == "/robot/mocap/pose" and message["quality"] & END_OF_STREAM:
                entry["end_of_stream"] += 1
        elif channel.id in decoders:
            decoders[channel.id](record.data)
        else:
            raise ValueError("no schema to check the message against")
    except Exception as e:
        entry["invalid"] += 1
        entry["first_error"] = entry["first_error"] or f"{type(e).__name__}: {e}"[:300]


if __name__ == "__main__":
    main(sys.argv[1])
