#!/usr/bin/env python3
"""Check a knr recording with readers we did not write; print what they saw as JSON.

    check_bag.py BAG --msg-dir msg            a complete file: validate, list, decode all
    check_bag.py BAG --truncated              a file whose writer was killed: read what is there
    check_bag.py BAG --rewrite DIR            copy every message into a rosbag2 bag written by
                                              rosbags (storage mcap); prints the .mcap path

Complete files:
- the `mcap` package's StreamReader with validate_crcs=True reads every record (chunk CRCs,
  data-section CRC); its SeekingReader reads the summary (statistics, chunk indexes) and every
  message through the indexes; the two counts and the statistics must agree;
- the `rosbags` package's AnyReader, with the ROS 2 Jazzy typestore plus the knr_msgs
  definitions registered from msg/, lists every connection with its ROS type and deserializes
  every message; each connection's own schema text (the bag's msgdef) is parsed into a fresh
  typestore and must decode the first message to the same values.

Truncated files: StreamReader reads records until the file ends mid-record; the JSON lists the
complete chunks and their messages per topic (the mcap CLI's `recover` does the same).

Exit status 0 when every check passes, 1 with the reason on stderr otherwise.
"""

import argparse
import json
import sys
from pathlib import Path


def fail(msg):
    print(f"check_bag: {msg}", file=sys.stderr)
    sys.exit(1)


def check_mcap(path):
    from mcap.reader import make_reader
    from mcap.records import Channel, Chunk, DataEnd, Footer, Header, MessageIndex, Schema
    from mcap.stream_reader import StreamReader

    out = {"profile": None, "chunks": 0, "message_indexes": 0, "stream_messages": 0}
    schemas, channels = {}, {}
    with open(path, "rb") as f:
        for rec in StreamReader(f, validate_crcs=True, emit_chunks=False).records:
            if isinstance(rec, Header):
                out["profile"] = rec.profile
                out["library"] = rec.library
            elif isinstance(rec, Schema):
                schemas[rec.id] = rec
            elif isinstance(rec, Channel):
                channels[rec.id] = rec
            elif isinstance(rec, MessageIndex):
                out["message_indexes"] += 1
            elif isinstance(rec, DataEnd):
                out["data_section_crc"] = rec.data_section_crc
            elif isinstance(rec, Footer):
                out["footer"] = True
            elif type(rec).__name__ == "Message":
                out["stream_messages"] += 1
                if not rec.data.startswith(b"\x00\x01\x00\x00"):
                    fail(f"message on channel {rec.channel_id} lacks the CDR_LE header")
    with open(path, "rb") as f:
        for rec in StreamReader(f, validate_crcs=True, emit_chunks=True).records:
            if isinstance(rec, Chunk):
                out["chunks"] += 1
    if out["profile"] != "ros2":
        fail(f"profile is {out['profile']!r}, not 'ros2'")
    if not out.get("footer"):
        fail("no footer")
    with open(path, "rb") as f:
        reader = make_reader(f, validate_crcs=True)
        summary = reader.get_summary()
        if summary is None or summary.statistics is None:
            fail("no summary section / statistics")
        st = summary.statistics
        indexed = sum(1 for _ in reader.iter_messages())
        out["summary"] = {
            "message_count": st.message_count,
            "channel_count": st.channel_count,
            "schema_count": st.schema_count,
            "chunk_count": st.chunk_count,
            "chunk_indexes": len(summary.chunk_indexes),
            "metadata_records": st.metadata_count,
            "indexed_messages": indexed,
        }
        metas = {m.name: m.metadata for m in reader.iter_metadata()}
    if not (st.message_count == indexed == out["stream_messages"]):
        fail(f"message counts differ: statistics {st.message_count}, indexed {indexed}, stream {out['stream_messages']}")
    if len(summary.chunk_indexes) != out["chunks"] or st.chunk_count != out["chunks"]:
        fail(f"{out['chunks']} chunks, {len(summary.chunk_indexes)} chunk indexes, statistics {st.chunk_count}")
    if "rosbag2" not in metas or "serialized_metadata" not in metas["rosbag2"]:
        fail("no rosbag2 metadata record")
    out["metadata"] = sorted(metas)
    out["channels"] = {}
    for c in channels.values():
        s = schemas.get(c.schema_id)
        if c.message_encoding != "cdr" or s is None or s.encoding != "ros2msg":
            fail(f"{c.topic}: encoding {c.message_encoding}, schema {s and s.encoding}")
        if "offered_qos_profiles" not in c.metadata:
            fail(f"{c.topic}: no offered_qos_profiles")
        out["channels"][c.topic] = {
            "schema": s.name,
            "qos": c.metadata["offered_qos_profiles"],
            "count": st.channel_message_counts.get(c.id, 0),
        }
    return out


def check_rosbags(path, msg_dir):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(Path(msg_dir, "msg").glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"knr_msgs/msg/{f.stem}"))
    store.register(types)
    out = {}
    with AnyReader([Path(path)], default_typestore=store) as reader:
        first = {}
        for conn in reader.connections:
            out[conn.topic] = {"type": conn.msgtype, "count": 0, "qos": [q.reliability.name for q in conn.ext.offered_qos_profiles] if hasattr(conn.ext, "offered_qos_profiles") else []}
        for conn, _, raw in reader.messages():
            msg = reader.deserialize(raw, conn.msgtype)
            out[conn.topic]["count"] += 1
            first.setdefault(conn.topic, (conn, raw, msg))
        # the bag's own definitions decode the same values
        for topic, (conn, raw, msg) in first.items():
            own = get_typestore(Stores.EMPTY)
            own.register(get_types_from_msg(conn.msgdef.data, conn.msgtype))
            again = own.deserialize_cdr(raw, conn.msgtype)
            for field in ("data", "phase", "version", "status", "a"):
                if hasattr(msg, field):
                    a, b = getattr(msg, field), getattr(again, field)
                    a = a.tolist() if hasattr(a, "tolist") else a
                    b = b.tolist() if hasattr(b, "tolist") else b
                    if field == "status":
                        a, b = [s.name for s in a], [s.name for s in b]
                    if a != b:
                        fail(f"{topic}: the bag's own definition decodes {field} differently")
            out[topic]["own_definition_ok"] = True
        # a few values, for the test to look at
        samples = {}
        for topic, (conn, raw, msg) in first.items():
            if conn.msgtype == "std_msgs/msg/Float64MultiArray":
                samples[topic] = list(map(float, msg.data))
            elif conn.msgtype == "knr_msgs/msg/ControllerStatus":
                samples[topic] = {"phase": int(msg.phase), "message": msg.message}
            elif conn.msgtype == "knr_msgs/msg/KoopmanModel":
                samples[topic] = {"version": int(msg.version), "basis": list(msg.basis)}
        return out, samples


def recover(path):
    from mcap.exceptions import McapError
    from mcap.records import Channel, Chunk
    from mcap.stream_reader import StreamReader, breakup_chunk

    channels, counts, chunks, sequences = {}, {}, 0, {}
    error = None
    last_log = 0
    with open(path, "rb") as f:
        try:
            for rec in StreamReader(f, validate_crcs=True, emit_chunks=True).records:
                if isinstance(rec, Channel):
                    channels[rec.id] = rec.topic
                elif isinstance(rec, Chunk):
                    chunks += 1
                    for r in breakup_chunk(rec, validate_crc=True):
                        if isinstance(r, Channel):
                            channels[r.id] = r.topic
                        elif type(r).__name__ == "Message":
                            t = channels.get(r.channel_id, str(r.channel_id))
                            counts[t] = counts.get(t, 0) + 1
                            sequences.setdefault(t, []).append(r.sequence)
                            last_log = max(last_log, r.log_time)
        except (McapError, EOFError, ValueError) as e:
            error = f"{type(e).__name__}: {e}"
    gaps = {t: sorted(s) != list(range(1, len(s) + 1)) for t, s in sequences.items()}
    return {"chunks": chunks, "messages": counts, "last_log_time": last_log, "error": error, "sequence_gaps": gaps}


def rewrite(path, out_dir, msg_dir):
    """Copy a bag with rosbags' own rosbag2 writer: a recording by a writer we did not write."""
    from rosbags.highlevel import AnyReader
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(Path(msg_dir, "msg").glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"knr_msgs/msg/{f.stem}"))
    store.register(types)
    out = Path(out_dir)
    with AnyReader([Path(path)], default_typestore=store) as reader, Writer(out, version=9, storage_plugin=StoragePlugin.MCAP) as writer:
        conns = {}
        for c in reader.connections:
            conns[c.id] = writer.add_connection(c.topic, c.msgtype, typestore=store)
        n = 0
        for c, ts, raw in reader.messages():
            writer.write(conns[c.id], ts, raw)
            n += 1
    mcaps = sorted(out.glob("*.mcap"))
    print(json.dumps({"path": str(mcaps[0]), "messages": n}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("bag")
    ap.add_argument("--msg-dir", default=str(Path(__file__).resolve().parents[2] / "msg"))
    ap.add_argument("--truncated", action="store_true")
    ap.add_argument("--rewrite")
    a = ap.parse_args()
    if a.rewrite:
        rewrite(a.bag, a.rewrite, a.msg_dir)
        return
    if a.truncated:
        print(json.dumps(recover(a.bag)))
        return
    mc = check_mcap(a.bag)
    rb, samples = check_rosbags(a.bag, a.msg_dir)
    for topic, c in mc["channels"].items():
        if topic not in rb:
            fail(f"rosbags does not list {topic}")
        if rb[topic]["type"] != c["schema"]:
            fail(f"{topic}: rosbags type {rb[topic]['type']} vs schema {c['schema']}")
        if rb[topic]["count"] != c["count"]:
            fail(f"{topic}: rosbags decoded {rb[topic]['count']} of {c['count']}")
    print(json.dumps({"mcap": mc, "rosbags": rb, "samples": samples}))


if __name__ == "__main__":
    main()
