"""Write the bag of write.py as ROS 2 Humble records it by default: rosbag2 sqlite3
storage, with the `rosbags` library (independent of haulm and of the MCAP writers).

Usage: write_rosbag2.py OUT_DIR {d16,d32} {one,split}

The messages are write.py's, serialised to CDR by mcap_ros2's dynamic serialiser from the
same upstream message definitions, and stored with their log time as rosbag2's timestamp.
`split` writes a split bag the way `ros2 bag record --max-bag-size` leaves it: the first
two frames' messages in OUT_DIR/bag_0.db3, the rest in OUT_DIR/bag_1.db3, and one
metadata.yaml listing both (rosbags writes one file per bag, so the two parts are written
as two bags and their files gathered into one folder).
"""

import os
import shutil
import sys
import tempfile

from mcap_ros2._dynamic import serialize_dynamic
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import write  # noqa: E402


def main():
    out, depth, mode = sys.argv[1], sys.argv[2], sys.argv[3]
    encoders = {}

    def register(name, msgdef):
        encoders[name] = (serialize_dynamic(name, msgdef)[name], msgdef)
        return name

    evs = write.events(register, depth)
    # frame 2's images are stamped at T0 + 26.5 s: split just before them
    cut = write.T0 + 26 * 10**9
    parts = [evs] if mode == "one" else [[e for e in evs if e[0] < cut], [e for e in evs if e[0] >= cut]]
    typestore = get_typestore(Stores.ROS2_HUMBLE)
    tmp = tempfile.mkdtemp()
    os.makedirs(out, exist_ok=True)
    names = []
    for i, part in enumerate(parts):
        d = os.path.join(tmp, f"part{i}")
        with Writer(d, version=8, storage_plugin=StoragePlugin.SQLITE3) as w:
            conns = {}
            for t, _, topic, schema, msg in part:
                if topic not in conns:
                    conns[topic] = w.add_connection(topic, schema, typestore=typestore)
                w.write(conns[topic], t, encoders[schema][0](msg))
        db3 = [f for f in os.listdir(d) if f.endswith(".db3")]
        assert len(db3) == 1, db3
        name = f"bag_{i}.db3"
        shutil.move(os.path.join(d, db3[0]), os.path.join(out, name))
        names.append(name)
        if i == 0:
            meta = open(os.path.join(d, "metadata.yaml")).read()
    # one metadata.yaml for the folder, listing every part
    lines, skip = [], False
    for line in meta.splitlines():
        if line.strip().startswith("relative_file_paths:"):
            lines.append(line.split(":")[0] + ":")
            lines += ["  - " + n for n in names]
            skip = True
            continue
        if skip and line.strip().startswith("- "):
            continue
        skip = False
        lines.append(line)
    with open(os.path.join(out, "metadata.yaml"), "w") as f:
        f.write("\n".join(lines) + "\n")
    shutil.rmtree(tmp)


if __name__ == "__main__":
    main()
