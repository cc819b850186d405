"""Recorded drives for tests/drives.rs, written and read with independent libraries.

write: an MCAP recording made by the official `mcap` writers (foxglove.CompressedImage via
mcap-protobuf-support and foxglove-schemas-protobuf, or ROS 2 sensor_msgs/msg/CompressedImage
via mcap-ros2-support): N frame sets of the four fixture cameras, each frame shifted a little
so that sets differ, the cameras' stamps a few ms apart, plus an IMU-like topic that is not an
image, optionally one corrupt JPEG and one frame with no partner. The JPEGs also go to a
folder (NNNNN_CAM.jpg) so that the test can ask /v1 about the same bytes.

read: the outputs of `fisheyedet process` read back with pyarrow, DuckDB and the `mcap`
reader (annotations decoded as JSON and parsed into Foxglove's own protobuf types), as JSON.
"""

import argparse
import io
import json
import os
import sys

CAMS = ["FV", "MVL", "MVR", "RV"]
TOPICS = {
    "FV": "/cam/front/compressed",
    "MVL": "/cam/left/compressed",
    "MVR": "/cam/right/compressed",
    "RV": "/cam/rear/compressed",
}


def nv12(jpeg):
    """A JPEG as an NV12 frame (OpenCV's BT.601 I420, its U and V planes interleaved)."""
    import cv2
    import numpy as np

    bgr = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
    h, w = bgr.shape[:2]
    flat = cv2.cvtColor(bgr, cv2.COLOR_BGR2YUV_I420).reshape(-1)
    q = (w // 2) * (h // 2)
    y, u, v = flat[: w * h], flat[w * h: w * h + q], flat[w * h + q: w * h + 2 * q]
    uv = np.empty(u.size * 2, np.uint8)
    uv[0::2], uv[1::2] = u, v
    return w, h, y.tobytes() + uv.tobytes()


def frames(fixtures, sets, out_dir):
    from PIL import Image, ImageChops

    base = {c: Image.open(os.path.join(fixtures, f"synth_{c.lower()}_1280x966.jpg")).convert("RGB") for c in CAMS}
    os.makedirs(out_dir, exist_ok=True)
    for i in range(sets):
        for c in CAMS:
            img = ImageChops.offset(base[c], 9 * i, 0)
            buf = io.BytesIO()
            img.save(buf, format="JPEG", quality=90)
            data = buf.getvalue()
            with open(os.path.join(out_dir, f"{i:05d}_{c}.jpg"), "wb") as f:
                f.write(data)
            yield i, c, data


def write(a):
    from mcap.writer import Writer  # noqa: F401  (the plain writer, for the non-image topic)

    t0 = 1_700_000_000 * 10**9
    period = 100_000_000  # 10 Hz
    skew = {"FV": 0, "MVL": 3_000_000, "MVR": 5_000_000, "RV": 8_000_000}
    corrupt = tuple(a.corrupt.split(":")) if a.corrupt else None
    msgs = []
    for i, c, data in frames(a.fixtures, a.sets, a.frames_dir):
        if corrupt and int(corrupt[0]) == i and corrupt[1] == c:
            data = data[: len(data) // 3]  # a JPEG cut short: does not decode
        msgs.append((t0 + i * period + skew[c], c, data))
    if a.lone:
        # One FV frame between two sets, far from any other camera's frame.
        msgs.append((t0 + period // 2, "FV", msgs[0][2]))
    msgs.sort(key=lambda m: m[0])
    with open(a.out, "wb") as f:
        if a.kind == "foxglove-nv12":
            from foxglove_schemas_protobuf.RawImage_pb2 import RawImage
            from google.protobuf.timestamp_pb2 import Timestamp
            from mcap_protobuf.writer import Writer as PbWriter

            w = PbWriter(f)
            for t, c, data in msgs:
                width, height, buf = nv12(data)
                with open(os.path.join(a.frames_dir, f"{(t - t0) // period:05d}_{c}.nv12"), "wb") as g:
                    g.write(buf)
                m = RawImage(timestamp=Timestamp(seconds=t // 10**9, nanos=t % 10**9), frame_id=c,
                             width=width, height=height, encoding="nv12", step=width, data=buf)
                w.write_message(topic=TOPICS[c].replace("compressed", "image_raw"), message=m,
                                log_time=t, publish_time=t)
            w.finish()
        elif a.kind == "foxglove":
            from foxglove_schemas_protobuf.CompressedImage_pb2 import CompressedImage
            from google.protobuf.timestamp_pb2 import Timestamp
            from mcap_protobuf.writer import Writer as PbWriter

            w = PbWriter(f)
            for t, c, data in msgs:
                m = CompressedImage(
                    timestamp=Timestamp(seconds=t // 10**9, nanos=t % 10**9),
                    frame_id=c, data=data, format="jpeg",
                )
                # Logged 2 ms after capture: the reader must use the camera's stamp.
                w.write_message(topic=TOPICS[c], message=m, log_time=t + 2_000_000, publish_time=t)
                if c == "FV":
                    w.write_message(topic="/imu", message=Timestamp(seconds=t // 10**9), log_time=t, publish_time=t)
            w.finish()
        else:
            from mcap_ros2.writer import Writer as RosWriter

            w = RosWriter(f)
            schema = w.register_msgdef(
                "sensor_msgs/msg/CompressedImage",
                "std_msgs/Header header\nstring format\nuint8[] data\n"
                "================================================================================\n"
                "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
                "================================================================================\n"
                "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n",
            )
            for t, c, data in msgs:
                w.write_message(
                    topic=TOPICS[c].replace("/cam/", "/camera_").replace("/compressed", "/image/compressed"),
                    schema=schema,
                    message={"header": {"stamp": {"sec": t // 10**9, "nanosec": t % 10**9}, "frame_id": c},
                             "format": "jpeg", "data": data},
                    log_time=t + 2_000_000, publish_time=t,
                )
            w.finish()
    print(json.dumps({"messages": len(msgs), "t0": t0, "period": period}))


def read(a):
    import glob

    import duckdb
    import pyarrow.parquet as pq
    from google.protobuf import json_format
    from foxglove_schemas_protobuf.ImageAnnotations_pb2 import ImageAnnotations
    from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
    from mcap.reader import make_reader

    parts = sorted(glob.glob(os.path.join(a.out, "detections", "*.parquet")))
    rows = []
    meta = {}
    for p in parts:
        t = pq.read_table(p)
        kv = pq.read_metadata(p).metadata or {}
        meta[os.path.basename(p)] = {k.decode(): v.decode() for k, v in kv.items() if k != b"ARROW:schema"}
        rows.extend(t.to_pylist())
    con = duckdb.connect()
    glob_pat = os.path.join(a.out, "detections", "*.parquet")
    near = con.execute(
        f"""SELECT recording, count(DISTINCT (frame_set, object)) AS people
            FROM read_parquet('{glob_pat}')
            WHERE class = 'pedestrian' AND distance_m < 5
            GROUP BY recording ORDER BY recording"""
    ).fetchall()
    dup = con.execute(
        f"""SELECT count(*) FROM (SELECT recording, frame_set, camera, detection, count(*) AS n
            FROM read_parquet('{glob_pat}') GROUP BY ALL HAVING n > 1)"""
    ).fetchone()[0]

    def ts(d, key=""):
        # Foxglove's JSON times are {sec, nsec}; protobuf's JSON mapping wants RFC 3339 for a
        # Timestamp and "S.NNNs" for a Duration (an entity's lifetime).
        if isinstance(d, dict):
            if set(d) == {"sec", "nsec"}:
                if key == "lifetime":
                    return f"{d['sec']}.{d['nsec']:09d}s"
                from google.protobuf.timestamp_pb2 import Timestamp

                t = Timestamp(seconds=d["sec"], nanos=d["nsec"])
                return t.ToJsonString()
            return {k: ts(v, k) for k, v in d.items()}
        if isinstance(d, list):
            return [ts(v) for v in d]
        return d

    topics = {}
    for p in sorted(glob.glob(os.path.join(a.out, "annotations", "*.mcap"))):
        with open(p, "rb") as f:
            for schema, channel, message in make_reader(f).iter_messages():
                body = json.loads(message.data)
                typ = ImageAnnotations if schema.name == "foxglove.ImageAnnotations" else SceneUpdate
                pb = json_format.ParseDict(ts(body), typ())  # unknown field or wrong type: raises
                e = topics.setdefault(channel.topic, {"schema": schema.name, "encoding": channel.message_encoding,
                                                      "messages": 0, "shapes": 0, "log_times": []})
                e["messages"] += 1
                e["shapes"] += len(pb.points) if typ is ImageAnnotations else len(pb.entities)
                e["log_times"].append(message.log_time)
    # Masks against shapes: pycocotools' area of each RLE against shapely's of its polygon.
    rle_vs_polygon = None
    with_rle = [r for r in rows if r.get("rle")]
    if with_rle:
        from pycocotools import mask as cocomask
        from shapely.geometry import Polygon

        worst = 0.0
        for r in with_rle:
            m = {"size": [r["image_height"], r["image_width"]], "counts": r["rle"].encode()}
            p = r["polygon"]
            poly = Polygon(list(zip(p[0::2], p[1::2]))).buffer(0)
            clipped = poly.intersection(Polygon([(0, 0), (r["image_width"], 0),
                                                 (r["image_width"], r["image_height"]), (0, r["image_height"])]))
            if clipped.area > 400:
                worst = max(worst, abs(float(cocomask.area(m)) - clipped.area) / clipped.area)
        rle_vs_polygon = worst
    summaries = {}
    for p in sorted(glob.glob(os.path.join(a.out, "summary", "*.json"))):
        with open(p) as f:
            summaries[os.path.basename(p)] = json.load(f)
    json.dump({"rows": rows, "meta": meta, "people_within_5m": near, "duplicates": dup,
               "topics": topics, "summaries": summaries, "rle_vs_polygon": rle_vs_polygon}, sys.stdout)


def s3(endpoint):
    import boto3

    return boto3.client("s3", endpoint_url=endpoint, region_name="us-east-1",
                        aws_access_key_id="test", aws_secret_access_key="test")


def s3_put(a):
    c = s3(a.endpoint)
    c.create_bucket(Bucket=a.bucket)
    for f in a.files:
        c.upload_file(f, a.bucket, f"{a.prefix}/{os.path.basename(f)}")


def s3_get(a):
    # Every object under the prefix into a local folder (the keys' layout kept), and the keys.
    c = s3(a.endpoint)
    keys = []
    for page in c.get_paginator("list_objects_v2").paginate(Bucket=a.bucket, Prefix=a.prefix + "/"):
        for o in page.get("Contents", []):
            rel = o["Key"][len(a.prefix) + 1:]
            keys.append(rel)
            dest = os.path.join(a.to, rel)
            os.makedirs(os.path.dirname(dest), exist_ok=True)
            c.download_file(a.bucket, o["Key"], dest)
    json.dump(sorted(keys), sys.stdout)


def main():
    ap = argparse.ArgumentParser()
    sub = ap.add_subparsers(dest="cmd", required=True)
    w = sub.add_parser("write")
    w.add_argument("--kind", choices=["foxglove", "foxglove-nv12", "ros2"], required=True)
    w.add_argument("--fixtures", required=True)
    w.add_argument("--sets", type=int, required=True)
    w.add_argument("--out", required=True)
    w.add_argument("--frames-dir", required=True)
    w.add_argument("--corrupt", default="")
    w.add_argument("--lone", action="store_true")
    r = sub.add_parser("read")
    r.add_argument("--out", required=True)
    for name in ("s3-put", "s3-get"):
        p = sub.add_parser(name)
        p.add_argument("--endpoint", required=True)
        p.add_argument("--bucket", required=True)
        p.add_argument("--prefix", required=True)
        if name == "s3-put":
            p.add_argument("files", nargs="+")
        else:
            p.add_argument("--to", required=True)
    a = ap.parse_args()
    {"write": write, "read": read, "s3-put": s3_put, "s3-get": s3_get}[a.cmd](a)


if __name__ == "__main__":
    main()
