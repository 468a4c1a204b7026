"""Write the BoniRob "Sugar Beets 2016" sample as an S21-style bag with the official mcap_ros2
writer, for haulm to read: real field RGB-D (Kinect v2 at 1.13 m) with Leica RTK fixes.

Usage: bonirob_bag.py DATA_DIR OUT {gnss,nognss}

- colour: `rgb8` on /multisense/left/image_rect_color, the registered 512 x 424 colour PNGs
  (black where the colour camera saw nothing);
- depth: `mono16` (millimetres, little-endian) on /multisense/left/openni_depth, the 16-bit
  depth PNGs (0 = no data);
- camera_info: K and P from the IR (depth) intrinsics, `calibration/kinect/kinect_ir.yaml`
  (the images are rectified to it; its distortion is not applied, as in the data's README);
- NavSatFix on /fix from `gps/leica/gps.txt` at 10 Hz, status GBAS_FIX, with an assumed RTK
  covariance of (2 cm)^2 horizontally (the file gives none); left out with `nognss`.

Stamps are the files' own unix times. Images are read with Pillow.
"""

import re
import sys
from pathlib import Path

import numpy as np
from mcap_ros2.writer import Writer
from PIL import Image

SEP = "=" * 80 + "\n"
HEADER = (
    SEP + "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
    + SEP + "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
)
IMAGE = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\n"
    "uint8 is_bigendian\nuint32 step\nuint8[] data\n" + HEADER
)
CAMERA_INFO = (
    "std_msgs/Header header\nuint32 height\nuint32 width\nstring distortion_model\n"
    "float64[] d\nfloat64[9] k\nfloat64[9] r\nfloat64[12] p\nuint32 binning_x\n"
    "uint32 binning_y\nRegionOfInterest roi\n" + HEADER
    + SEP + "MSG: sensor_msgs/RegionOfInterest\nuint32 x_offset\nuint32 y_offset\n"
    "uint32 height\nuint32 width\nbool do_rectify\n"
)
NAVSATFIX = (
    "std_msgs/Header header\nNavSatStatus status\nfloat64 latitude\nfloat64 longitude\n"
    "float64 altitude\nfloat64[9] position_covariance\nuint8 position_covariance_type\n"
    + HEADER + SEP + "MSG: sensor_msgs/NavSatStatus\nint8 status\nuint16 service\n"
)


def hdr(t_ns, frame_id):
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": frame_id}


def ns(text):
    sec, _, frac = text.partition(".")
    return int(sec) * 10**9 + int((frac + "000000000")[:9])


def camera_matrix(path):
    text = Path(path).read_text()
    block = text[text.index("cameraMatrix"):]
    data = block[block.index("[") + 1:block.index("]")]
    return [float(v) for v in re.split(r"[,\s]+", data.strip()) if v]


def main():
    data, out, mode = Path(sys.argv[1]), sys.argv[2], sys.argv[3]
    kinect = data / "bonirob_test" / "camera" / "kinect"
    stamps = [ns(l.split()[0]) for l in (kinect / "timestamp" / "timestamps.txt").read_text().split("\n") if l.strip()]
    k = camera_matrix(data / "calibration" / "kinect" / "kinect_ir.yaml")
    fx, cx, fy, cy = k[0], k[2], k[4], k[5]
    with open(out, "wb") as f:
        w = Writer(f)
        img = w.register_msgdef("sensor_msgs/msg/Image", IMAGE)
        ci = w.register_msgdef("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
        fix = w.register_msgdef("sensor_msgs/msg/NavSatFix", NAVSATFIX)
        events = []
        if mode == "gnss":
            for line in (data / "bonirob_test" / "gps" / "leica" / "gps.txt").read_text().split("\n"):
                if not line.strip() or line.startswith("#"):
                    continue
                t, lat, lon, alt = line.split()[:4]
                t_ns = ns(t)
                events.append((t_ns, 0, "/fix", fix, {
                    "header": hdr(t_ns, "leica"), "status": {"status": 2, "service": 1},
                    "latitude": float(lat), "longitude": float(lon), "altitude": float(alt),
                    "position_covariance": [4e-4, 0, 0, 0, 4e-4, 0, 0, 0, 1e-3],
                    "position_covariance_type": 2}))
        for i, t_ns in enumerate(stamps):
            rgb = np.asarray(Image.open(kinect / "color" / f"color_{i:05d}.png").convert("RGB"), dtype=np.uint8)
            depth = np.asarray(Image.open(kinect / "depth" / f"depth_{i:05d}.png"), dtype=np.uint16)
            h, wd = depth.shape
            assert rgb.shape[:2] == (h, wd), (rgb.shape, depth.shape)
            events.append((t_ns, 1, "/multisense/left/image_rect_color", img, {
                "header": hdr(t_ns, "kinect_ir"), "height": h, "width": wd, "encoding": "rgb8",
                "is_bigendian": 0, "step": 3 * wd, "data": rgb.tobytes()}))
            events.append((t_ns, 2, "/multisense/left/openni_depth", img, {
                "header": hdr(t_ns, "kinect_ir"), "height": h, "width": wd, "encoding": "mono16",
                "is_bigendian": 0, "step": 2 * wd, "data": depth.astype("<u2").tobytes()}))
            events.append((t_ns, 3, "/multisense/left/image_rect_color/camera_info", ci, {
                "header": hdr(t_ns, "kinect_ir"), "height": h, "width": wd,
                "distortion_model": "plumb_bob", "d": [0.0] * 5,
                "k": [fx, 0, cx, 0, fy, cy, 0, 0, 1], "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                "p": [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0],
                "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))
        events.sort(key=lambda e: (e[0], e[1]))
        for seq, (t, _, topic, schema, msg) in enumerate(events):
            w.write_message(topic, schema, msg, log_time=t, publish_time=t, sequence=seq)
        w.finish()


if __name__ == "__main__":
    main()
