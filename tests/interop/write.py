"""Write an S21-style bag with the official mcap_ros2 writer, for haulm to read.

Usage: write.py OUT {zstd,lz4,none} {d16,d32,cd16} [{raw,png,jpeg,both}]

Three frames, 16 x 8 pixels, of a robot driving east at 55.3 N 11.4 E and stopping 7 s
for each capture (frame k at t0 + 10 k + 6.5 s, 3 k + 3 m east of the start):

- colour bgr8 with 4 bytes of padding per row; pixel (c, r) of frame k has
  R = (7c + 3r + k) % 256, G = 5c % 256, B = 11r % 256;
- d16: `mono16` big-endian on /multisense/left/openni_depth, 1000 + c + 10 r + k mm,
  0 (no data) at (0, 0), 2 bytes of row padding;
  d32: `32FC1` big-endian on /multisense/left/depth, the same values in metres, NaN at
  (0, 0) and +Inf at (1, 0);
- camera_info written *after* the images of each frame (K = P: f = 556, cx = 8, cy = 4),
  the right camera's P[3] = -556 * 0.21;
- NavSatFix at 5 Hz, status 0, diagonal covariance 4e-4 m^2, plus one NO_FIX at 0, 0.

Colour (4th argument, default raw): `png` or `jpeg` sends it as image_transport's
`sensor_msgs/msg/CompressedImage` on /multisense/left/image_rect_color/compressed instead
(PNG written here by hand with zlib, JPEG by Pillow at quality 95; formats
`rgb8; png compressed rgb8` and `bgr8; jpeg compressed bgr8`); `both` sends the raw image
and a PNG whose pixels are all zero, so a reader preferring the raw topic shows it.
Depth `cd16`: the d16 values as `compressedDepth` on /multisense/left/openni_depth/compressedDepth
(12-byte header, then a 16-bit greyscale PNG), format `16UC1; compressedDepth png`.

Message definitions are the upstream ROS 2 text (with comments and constants), written
here independently of haulm's.
"""

import io
import math
import struct
import sys
import zlib

from mcap.writer import CompressionType
from mcap_ros2.writer import Writer

SEP = "=" * 80 + "\n"
HEADER = (
    SEP
    + "MSG: std_msgs/Header\n"
    + "# Standard metadata for higher-level stamped data types.\n"
    + "builtin_interfaces/Time stamp\n"
    + "string frame_id\n"
    + SEP
    + "MSG: builtin_interfaces/Time\n"
    + "int32 sec\n"
    + "uint32 nanosec\n"
)
IMAGE = (
    "# This message contains an uncompressed image\n"
    "std_msgs/Header header # Header timestamp should be acquisition time of image\n"
    "uint32 height                # image height, that is, number of rows\n"
    "uint32 width                 # image width, that is, number of columns\n"
    "string encoding       # Encoding of pixels\n"
    "uint8 is_bigendian    # is this data bigendian?\n"
    "uint32 step           # Full row length in bytes\n"
    "uint8[] data          # actual matrix data, size is (step * rows)\n" + HEADER
)
CAMERA_INFO = (
    "std_msgs/Header header\n"
    "uint32 height\n"
    "uint32 width\n"
    "string distortion_model\n"
    "float64[] d\n"
    "float64[9]  k # 3x3 row-major matrix\n"
    "float64[9]  r\n"
    "float64[12] p # 3x4 row-major matrix\n"
    "uint32 binning_x\n"
    "uint32 binning_y\n"
    "RegionOfInterest roi\n"
    + HEADER
    + SEP
    + "MSG: sensor_msgs/RegionOfInterest\n"
    + "uint32 x_offset\n"
    + "uint32 y_offset\n"
    + "uint32 height\n"
    + "uint32 width\n"
    + "bool do_rectify\n"
)
NAVSATFIX = (
    "# Navigation Satellite fix for any Global Navigation Satellite System\n"
    "std_msgs/Header header\n"
    "NavSatStatus status\n"
    "float64 latitude\n"
    "float64 longitude\n"
    "float64 altitude\n"
    "float64[9] position_covariance\n"
    "uint8 COVARIANCE_TYPE_UNKNOWN = 0\n"
    "uint8 COVARIANCE_TYPE_APPROXIMATED = 1\n"
    "uint8 COVARIANCE_TYPE_DIAGONAL_KNOWN = 2\n"
    "uint8 COVARIANCE_TYPE_KNOWN = 3\n"
    "uint8 position_covariance_type\n"
    + HEADER
    + SEP
    + "MSG: sensor_msgs/NavSatStatus\n"
    + "int8 STATUS_NO_FIX =  -1        # unable to fix position\n"
    + "int8 STATUS_FIX =      0        # unaugmented fix\n"
    + "int8 status\n"
    + "uint16 SERVICE_GPS =     1\n"
    + "uint16 service\n"
)

COMPRESSED_IMAGE = (
    "std_msgs/Header header\n"
    "string format\n"
    "uint8[] data\n" + HEADER
)

W, H = 16, 8
T0 = 1_700_000_000 * 10**9
LAT0, LON0, ALT0 = 55.3, 11.4, 40.0


def hdr(t_ns, frame_id):
    return {"stamp": {"sec": t_ns // 10**9, "nanosec": t_ns % 10**9}, "frame_id": frame_id}


def x_at(t):
    """Metres east of the start at t seconds: 1 m/s for 3 s, then 7 s stopped."""
    k = min(int(t // 10), 3)
    return 3 * k + min(t - 10 * k, 3.0)


def png(width, height, bit_depth, colour_type, rows):
    """A PNG from raw rows (each without its filter byte), by the specification."""
    def chunk(kind, data):
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))
    ihdr = struct.pack(">IIBBBBB", width, height, bit_depth, colour_type, 0, 0, 0)
    raw = b"".join(b"\x00" + r for r in rows)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", ihdr) + chunk(b"IDAT", zlib.compress(raw)) + chunk(b"IEND", b"")


def pixel(c, r, k):
    return ((7 * c + 3 * r + k) % 256, (5 * c) % 256, (11 * r) % 256)


def events(register, depth, colour="raw"):
    """Every message of the bag: (log_time, order, topic, schema, message), sorted.
    `register(name, msgdef)` gives the schema handle of a type."""
    img = register("sensor_msgs/msg/Image", IMAGE)
    ci = register("sensor_msgs/msg/CameraInfo", CAMERA_INFO)
    fix = register("sensor_msgs/msg/NavSatFix", NAVSATFIX)
    cimg = register("sensor_msgs/msg/CompressedImage", COMPRESSED_IMAGE) if (
        colour != "raw" or depth == "cd16") else None
    events = []  # (log_time, order, topic, schema, message)
    # a receiver's "no fix yet" message at 0, 0
    events.append((T0 - 10**9, 0, "/fix", fix, {
        "header": hdr(T0 - 10**9, "gps"), "status": {"status": -1, "service": 1},
        "latitude": 0.0, "longitude": 0.0, "altitude": 0.0,
        "position_covariance": [0.0] * 9, "position_covariance_type": 0}))
    m_per_deg_lon = 111320.0 * math.cos(math.radians(LAT0))
    for i in range(0, 33 * 5 + 1):
        t = i / 5.0
        t_ns = T0 + i * 200_000_000
        events.append((t_ns, 1, "/fix", fix, {
            "header": hdr(t_ns, "gps"), "status": {"status": 0, "service": 1},
            "latitude": LAT0, "longitude": LON0 + x_at(t) / m_per_deg_lon, "altitude": ALT0,
            "position_covariance": [4e-4, 0, 0, 0, 4e-4, 0, 0, 0, 1e-3],
            "position_covariance_type": 2}))
    for k in range(3):
        t_ns = T0 + (10 * k) * 10**9 + 6_500_000_000
        step = W * 3 + 4
        color = bytearray()
        for r in range(H):
            for c in range(W):
                rgb = pixel(c, r, k)
                color += bytes((rgb[2], rgb[1], rgb[0]))
            color += b"\xee" * 4
        if colour in ("raw", "both"):
            events.append((t_ns, 2, "/multisense/left/image_rect_color", img, {
                "header": hdr(t_ns, "left"), "height": H, "width": W, "encoding": "bgr8",
                "is_bigendian": 0, "step": step, "data": bytes(color)}))
        if colour in ("png", "both"):
            rows = [b"".join(bytes(pixel(c, r, k) if colour == "png" else (0, 0, 0))
                             for c in range(W)) for r in range(H)]
            events.append((t_ns, 2, "/multisense/left/image_rect_color/compressed", cimg, {
                "header": hdr(t_ns, "left"), "format": "rgb8; png compressed rgb8",
                "data": png(W, H, 8, 2, rows)}))
        if colour == "jpeg":
            from PIL import Image as PilImage
            im = PilImage.new("RGB", (W, H))
            im.putdata([pixel(c, r, k) for r in range(H) for c in range(W)])
            buf = io.BytesIO()
            im.save(buf, format="JPEG", quality=95)
            events.append((t_ns, 2, "/multisense/left/image_rect_color/compressed", cimg, {
                "header": hdr(t_ns, "left"), "format": "bgr8; jpeg compressed bgr8",
                "data": buf.getvalue()}))
        if depth == "cd16":
            rows = [b"".join(struct.pack(">H", 0 if (c, r) == (0, 0) else 1000 + c + 10 * r + k)
                             for c in range(W)) for r in range(H)]
            header = struct.pack("<iff", 0, 0.0, 0.0)
            events.append((t_ns, 3, "/multisense/left/openni_depth/compressedDepth", cimg, {
                "header": hdr(t_ns, "left"), "format": "16UC1; compressedDepth png",
                "data": header + png(W, H, 16, 0, rows)}))
        d = bytearray()
        for r in range(H):
            for c in range(W):
                mm = 1000 + c + 10 * r + k
                if depth in ("d16", "cd16"):
                    d += struct.pack(">H", 0 if (c, r) == (0, 0) else mm)
                else:
                    v = mm / 1000.0
                    if (c, r) == (0, 0):
                        v = float("nan")
                    if (c, r) == (1, 0):
                        v = float("inf")
                    d += struct.pack(">f", v)
            d += b"\xee" * 2
        bpp = 2 if depth == "d16" else 4
        if depth != "cd16":
            events.append((t_ns, 3,
                "/multisense/left/openni_depth" if depth == "d16" else "/multisense/left/depth", img, {
                    "header": hdr(t_ns, "left"), "height": H, "width": W,
                    "encoding": "mono16" if depth == "d16" else "32FC1",
                    "is_bigendian": 1, "step": W * bpp + 2, "data": bytes(d)}))
        for topic, tx in (("/multisense/left/image_rect_color/camera_info", 0.0),
                          ("/multisense/right/image_rect/camera_info", -556.0 * 0.21)):
            events.append((t_ns, 4, topic, ci, {
                "header": hdr(t_ns, "left"), "height": H, "width": W,
                "distortion_model": "plumb_bob", "d": [0.0] * 5,
                "k": [556.0, 0, 8.0, 0, 556.0, 4.0, 0, 0, 1],
                "r": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                "p": [556.0, 0, 8.0, tx, 0, 556.0, 4.0, 0, 0, 0, 1, 0],
                "binning_x": 0, "binning_y": 0,
                "roi": {"x_offset": 0, "y_offset": 0, "height": 0, "width": 0, "do_rectify": False}}))
    events.sort(key=lambda e: (e[0], e[1]))
    return events


def main():
    out, comp, depth = sys.argv[1], sys.argv[2], sys.argv[3]
    colour = sys.argv[4] if len(sys.argv) > 4 else "raw"
    compression = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[comp]
    with open(out, "wb") as f:
        w = Writer(f, compression=compression, chunk_size=64 * 1024)
        for seq, (t, _, topic, schema, msg) in enumerate(events(w.register_msgdef, depth, colour)):
            w.write_message(topic, schema, msg, log_time=t, publish_time=t, sequence=seq)
        w.finish()


if __name__ == "__main__":
    main()
