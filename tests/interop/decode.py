"""Decode a bag with the official mcap + mcap_ros2 readers and print what was found as JSON.

Usage: decode.py BAG

One JSON object: {"profile": ..., "messages": [...]}, each message with its topic, schema,
log/publish time and the decoded fields of sensor_msgs Image (data as length + sha256),
CameraInfo and NavSatFix; floats are strings (repr), so they compare bit for bit. The
haulm interop test compares this with what it wrote.
"""

import hashlib
import json
import sys

from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory


def fl(x):
    """A float as the shortest string that reads back to the same double: JSON number
    parsers need not round correctly, a string leaves no doubt."""
    return repr(float(x))


def fls(xs):
    return [fl(x) for x in xs]


def header(h):
    return {"sec": h.stamp.sec, "nanosec": h.stamp.nanosec, "frame_id": h.frame_id}


def fields(schema, m):
    if schema == "sensor_msgs/msg/Image":
        data = bytes(m.data)
        return {
            "header": header(m.header),
            "height": m.height,
            "width": m.width,
            "encoding": m.encoding,
            "is_bigendian": m.is_bigendian,
            "step": m.step,
            "data_len": len(data),
            "data_sha256": hashlib.sha256(data).hexdigest(),
        }
    if schema == "sensor_msgs/msg/CameraInfo":
        return {
            "header": header(m.header),
            "height": m.height,
            "width": m.width,
            "distortion_model": m.distortion_model,
            "d": fls(m.d),
            "k": fls(m.k),
            "r": fls(m.r),
            "p": fls(m.p),
            "binning_x": m.binning_x,
            "binning_y": m.binning_y,
            "roi": [m.roi.x_offset, m.roi.y_offset, m.roi.height, m.roi.width, bool(m.roi.do_rectify)],
        }
    if schema == "sensor_msgs/msg/NavSatFix":
        return {
            "header": header(m.header),
            "status": m.status.status,
            "service": m.status.service,
            "latitude": fl(m.latitude),
            "longitude": fl(m.longitude),
            "altitude": fl(m.altitude),
            "position_covariance": fls(m.position_covariance),
            "position_covariance_type": m.position_covariance_type,
        }
    raise SystemExit(f"unexpected schema {schema}")


def main():
    with open(sys.argv[1], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        profile = reader.get_header().profile
        out = []
        for schema, channel, message, decoded in reader.iter_decoded_messages():
            out.append(
                {
                    "topic": channel.topic,
                    "schema": schema.name,
                    "schema_encoding": schema.encoding,
                    "message_encoding": channel.message_encoding,
                    "log_time": message.log_time,
                    "publish_time": message.publish_time,
                    "fields": fields(schema.name, decoded),
                }
            )
    json.dump({"profile": profile, "messages": out}, sys.stdout)


if __name__ == "__main__":
    main()
