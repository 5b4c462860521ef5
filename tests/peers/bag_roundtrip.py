#!/usr/bin/env python3
"""Round-trip a rosbag2 directory written by knr through `rosbags-convert` (PyPI `rosbags`, a
tool we did not write): MCAP -> SQLite3 -> MCAP, then compare every message of the three bags
(topic, type, log time, CDR bytes) with rosbags' own reader. Prints a JSON summary.

    bag_roundtrip.py BAG_DIR WORK_DIR MSG_DIR
"""

import json
import subprocess
import sys
from pathlib import Path


def messages(path, store):
    from rosbags.highlevel import AnyReader

    out = []
    with AnyReader([Path(path)], default_typestore=store) as reader:
        for conn, t, raw in reader.messages():
            out.append((conn.topic, conn.msgtype, t, bytes(raw)))
    return out


def main():
    bag, work, msg_dir = (Path(a) for a in sys.argv[1:4])
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS2_JAZZY)
    types = {}
    for f in sorted(Path(msg_dir, "msg").glob("*.msg")):
        types.update(get_types_from_msg(f.read_text(), f"knr_msgs/msg/{f.stem}"))
    store.register(types)
    sqlite = work / "as_sqlite3"
    back = work / "back_to_mcap"
    for src, dst, storage in [(bag, sqlite, "sqlite3"), (sqlite, back, "mcap")]:
        r = subprocess.run(["rosbags-convert", "--src", str(src), "--dst", str(dst),
                            "--dst-storage", storage], capture_output=True, text=True)
        if r.returncode != 0:
            print(f"rosbags-convert {src} -> {dst}: {r.stderr}", file=sys.stderr)
            return 1
    a, b, c = (messages(p, store) for p in (bag, sqlite, back))
    key = lambda m: (m[2], m[0], m[3])  # noqa: E731
    a, b, c = sorted(a, key=key), sorted(b, key=key), sorted(c, key=key)
    topics = sorted({m[0] for m in a})
    out = {
        "messages": len(a),
        "topics": {t: sum(1 for m in a if m[0] == t) for t in topics},
        "sqlite3_equal": a == b,
        "mcap_again_equal": a == c,
        "sqlite3_files": sorted(p.name for p in sqlite.iterdir()),
    }
    print(json.dumps(out))
    return 0 if out["sqlite3_equal"] and out["mcap_again_equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
