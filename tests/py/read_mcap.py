"""Reads an MCAP file with the `mcap` package from PyPI (an independent reader) and
prints what the MCAP tests check, as one JSON object:

- "indexed": the file has a summary with chunk indexes and statistics;
- "channels": per topic, its schema name and encoding, message encoding, the count
  of messages, whether log times never decrease, the first and last log time, and
  the first message's decoded JSON keys (plus, for a point cloud, its point count);
- "statistics_count": the message count the summary's statistics record.
"""

import base64
import json
import sys

from mcap.reader import make_reader


def main(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        channels = {}
        schemas = summary.schemas if summary else {}
        for ch in (summary.channels.values() if summary else []):
            schema = schemas.get(ch.schema_id)
            channels[ch.topic] = {
                "schema": schema.name if schema else None,
                "schema_encoding": schema.encoding if schema else None,
                "schema_title": json.loads(schema.data).get("title") if schema else None,
                "message_encoding": ch.message_encoding,
                "count": 0,
                "monotonic": True,
                "first_ns": None,
                "last_ns": None,
                "first_keys": None,
            }
        for schema, channel, message in reader.iter_messages(log_time_order=False):
            c = channels[channel.topic]
            if c["last_ns"] is not None and message.log_time < c["last_ns"]:
                c["monotonic"] = False
            if c["first_ns"] is None:
                c["first_ns"] = message.log_time
                body = json.loads(message.data)
                c["first_keys"] = sorted(body.keys())
                if schema.name == "foxglove.PointCloud":
                    data = base64.b64decode(body["data"])
                    c["points"] = len(data) // body["point_stride"]
                    c["fields"] = [x["name"] for x in body["fields"]]
            c["last_ns"] = message.log_time
            c["count"] += 1
        print(
            json.dumps(
                {
                    "indexed": bool(summary and summary.chunk_indexes and summary.statistics),
                    "channels": channels,
                    "statistics_count": summary.statistics.message_count if summary and summary.statistics else None,
                }
            )
        )


if __name__ == "__main__":
    main(sys.argv[1])
