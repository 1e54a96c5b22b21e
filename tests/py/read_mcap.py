"""Reads a run's MCAP file with independent readers from PyPI, `mcap` and
`mcap-protobuf-support` (protobuf messages decoded with the schemas the file embeds),
checks the decoded values against the run's `trace.csv`, and prints one JSON object:

- "indexed": the file has a summary with chunk indexes and statistics;
- "statistics_count": the message count the summary's statistics record;
- "file_order_monotonic": log times never decrease in file order (all channels);
- "channels": per topic, its schema name and encodings and its message count;
- "decoded": messages decoded (every one must be);
- "checked": values compared with trace.csv, "mismatches": the first few that differ;
- "schema_problems": what Foxglove's JSON-schema channel parser would refuse in an
  embedded JSON schema (an object without `properties`, a `type` that is not one
  string), and JSON messages that do not match their schema.

With `--payloads` it prints instead, per topic, each message's log time and its
bytes (base64), for comparison with what a live client received.

Usage: read_mcap.py RUN.mcap TRACE.csv DT_S | read_mcap.py --payloads RUN.mcap
"""

import base64
import csv
import json
import math
import struct
import sys

from mcap.decoder import DecoderFactory as McapDecoderFactory
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory


class JsonDecoderFactory(McapDecoderFactory):
    def decoder_for(self, message_encoding, schema):
        if message_encoding == "json":
            return lambda data: json.loads(data)
        return None


def foxglove_parser_problems(schema, path="$"):
    """What Foxglove's parseJsonSchema refuses: no properties, union/absent types."""
    t = schema.get("type")
    if not isinstance(t, str):
        return [f"{path}: unsupported type {json.dumps(t)}"]
    if t == "object":
        props = schema.get("properties")
        if not isinstance(props, dict):
            return [f"{path}: an object without properties"]
        out = []
        for k, v in props.items():
            out += foxglove_parser_problems(v, f"{path}.{k}")
        return out
    if t == "array":
        return foxglove_parser_problems(schema.get("items") or {}, f"{path}[]")
    if t in ("number", "integer", "boolean", "string"):
        return []
    return [f"{path}: unsupported type {t}"]


def validate(value, schema, path="$"):
    """A JSON value against the subset of JSON schema the project's schemas use."""
    t = schema["type"]
    if t == "object":
        if not isinstance(value, dict):
            return [f"{path}: not an object"]
        out = [f"{path}: missing {k}" for k in schema.get("required", []) if k not in value]
        for k, v in value.items():
            if k not in schema["properties"]:
                out.append(f"{path}: unexpected {k}")
            else:
                out += validate(v, schema["properties"][k], f"{path}.{k}")
        return out
    if t == "array":
        if not isinstance(value, list):
            return [f"{path}: not an array"]
        return [p for i, v in enumerate(value) for p in validate(v, schema["items"], f"{path}[{i}]")]
    if t == "integer":
        ok = isinstance(value, int) and not isinstance(value, bool)
    elif t == "number":
        ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value)
    elif t == "boolean":
        ok = isinstance(value, bool)
    else:
        ok = isinstance(value, str)
    return [] if ok else [f"{path}: {json.dumps(value)} is not {t}"]


def payloads(path):
    out = {}
    with open(path, "rb") as f:
        for _, channel, message in make_reader(f).iter_messages(log_time_order=False):
            out.setdefault(channel.topic, {})[str(message.log_time)] = base64.b64encode(message.data).decode()
    print(json.dumps(out))


class Checker:
    def __init__(self):
        self.checked = 0
        self.mismatches = []

    def eq(self, what, got, want, tol=0.0):
        self.checked += 1
        if isinstance(want, float) and isinstance(got, (int, float)) and not isinstance(got, bool):
            same = got == want if tol == 0.0 else abs(got - want) <= tol
        else:
            same = got == want
        if not same and len(self.mismatches) < 20:
            self.mismatches.append(f"{what}: got {got!r}, trace.csv {want!r}")


def main(path, trace_path, dt_s):
    with open(trace_path) as f:
        rows = {(r["method"], int(r["tick"])): r for r in csv.DictReader(f)}
    n_agents = sum(1 for k in next(iter(rows.values())) if k.startswith("true_x_"))
    c = Checker()
    problems = []
    report = {"channels": {}, "decoded": 0, "file_order_monotonic": True}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[ProtobufDecoderFactory(), JsonDecoderFactory()])
        summary = reader.get_summary()
        json_schemas = {}
        for ch in summary.channels.values():
            schema = summary.schemas[ch.schema_id]
            report["channels"][ch.topic] = {
                "schema": schema.name,
                "schema_encoding": schema.encoding,
                "message_encoding": ch.message_encoding,
                "count": 0,
            }
            if schema.encoding == "jsonschema":
                js = json.loads(schema.data)
                json_schemas[ch.topic] = js
                problems += [f"{schema.name}: {p}" for p in foxglove_parser_problems(js)]
        last = None
        for schema, channel, message, m in reader.iter_decoded_messages(log_time_order=False):
            report["decoded"] += 1
            report["channels"][channel.topic]["count"] += 1
            if last is not None and message.log_time < last:
                report["file_order_monotonic"] = False
            last = message.log_time
            method, topic = channel.topic[1:].split("/", 1)
            tick = round(message.log_time / (dt_s * 1e9))
            row = rows[(method, tick)]
            num = lambda k: float(row[k])
            where = f"{channel.topic} tick {tick}"
            if channel.topic in json_schemas:
                problems += [f"{where}: {p}" for p in validate(m, json_schemas[channel.topic])]
            if topic == "particles":
                pts = [struct.unpack_from("<4f", m.data, o) for o in range(0, len(m.data), m.point_stride)]
                wsum = sum(p[3] for p in pts)
                c.eq(f"{where} weighted mean x", sum(p[0] * p[3] for p in pts) / wsum, num("target_x"), 1e-3)
                c.eq(f"{where} weighted mean y", sum(p[1] * p[3] for p in pts) / wsum, num("target_y"), 1e-3)
                c.eq(f"{where} fields", [x.name for x in m.fields], ["x", "y", "z", "weight"])
            elif topic in ("poses/true", "poses/estimated"):
                col = "true" if topic == "poses/true" else "est"
                want = [(num(f"{col}_x_{i}"), num(f"{col}_y_{i}")) for i in range(n_agents)]
                want = [p for p in want if math.isfinite(p[0]) and math.isfinite(p[1])]
                c.eq(f"{where} positions", [(p.position.x, p.position.y) for p in m.poses], want)
            elif topic == "transforms":
                got = {t.child_frame_id: (t.translation.x, t.translation.y) for t in m.transforms}
                for i in range(n_agents):
                    c.eq(f"{where} agent {i} estimated frame", got.get(f"{method}/agent{i}/estimated"),
                         (num(f"est_x_{i}"), num(f"est_y_{i}")))
                    true_xy = (num(f"true_x_{i}"), num(f"true_y_{i}"))
                    c.eq(f"{where} agent {i} true frame", got.get(f"{method}/agent{i}/true"),
                         true_xy if all(map(math.isfinite, true_xy)) else None)
            elif topic == "scene":
                est = [e for e in m.entities if e.id == "target/estimate"][0].spheres[0].pose.position
                c.eq(f"{where} estimate", (est.x, est.y), (num("target_x"), num("target_y")))
            elif topic == "errors":
                c.eq(f"{where} tick", m["tick"], tick)
                for k in ("target_err_m", "agent_err_m", "n_eff"):
                    want = num(k)
                    c.eq(f"{where} {k}", m.get(k), want if math.isfinite(want) else None)
                c.eq(f"{where} resampled", m["resampled"], row["resampled"] == "1")
            elif topic == "controls":
                want = [(i, num(f"u_{i}")) for i in range(n_agents) if math.isfinite(num(f"u_{i}"))]
                c.eq(f"{where} controls", [(u["agent"], u["bank_rad"]) for u in m["controls"]], want)
            elif topic == "samples":
                c.eq(f"{where} tick", m["tick"], tick)
    report["indexed"] = bool(summary.chunk_indexes and summary.statistics)
    report["statistics_count"] = summary.statistics.message_count
    report["checked"] = c.checked
    report["mismatches"] = c.mismatches
    report["schema_problems"] = problems[:20]
    print(json.dumps(report))


if __name__ == "__main__":
    if sys.argv[1] == "--payloads":
        payloads(sys.argv[2])
    else:
        main(sys.argv[1], sys.argv[2], float(sys.argv[3]))
