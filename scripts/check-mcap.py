#!/usr/bin/env python3
"""check-mcap.py FILE...: reads each MCAP file with the official Python reader (chunk and data
CRCs validated), decodes every message with its embedded protobuf schema
(mcap-protobuf-support), checks the counts against the file's summary statistics, and prints
one JSON object: {file: {"topics": {topic: count}, "messages": n, "schemas": {topic: name}}}.
Exits 1 with a one-line reason on the first problem."""
import json
import sys

from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

out = {}
for path in sys.argv[1:]:
    try:
        with open(path, "rb") as f:
            reader = make_reader(f, validate_crcs=True, decoder_factories=[DecoderFactory()])
            summary = reader.get_summary()
            if summary is None or summary.statistics is None:
                raise ValueError("no summary statistics")
            counts, schemas = {}, {}
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                if decoded is None:
                    raise ValueError(f"message on {channel.topic} did not decode")
                if type(decoded).DESCRIPTOR.full_name != schema.name:
                    raise ValueError(f"{channel.topic}: decoded as {type(decoded).DESCRIPTOR.full_name}")
                counts[channel.topic] = counts.get(channel.topic, 0) + 1
                schemas[channel.topic] = schema.name
            stats = summary.statistics
            by_topic = {}
            for cid, n in stats.channel_message_counts.items():
                topic = summary.channels[cid].topic
                by_topic[topic] = by_topic.get(topic, 0) + n
            if {t: n for t, n in by_topic.items() if n} != counts:
                raise ValueError(f"decoded counts {counts} differ from the summary statistics {by_topic}")
            if stats.message_count != sum(counts.values()):
                raise ValueError(f"statistics message_count {stats.message_count} != {sum(counts.values())}")
            out[path] = {"topics": counts, "messages": sum(counts.values()), "schemas": schemas}
    except Exception as e:  # one line per problem, naming the file
        print(f"{path}: {type(e).__name__}: {e}".replace("\n", " "), file=sys.stderr)
        sys.exit(1)
print(json.dumps(out))
