"""Raw camera frames made and decoded by OpenCV, for tests/raw_frames.rs: from a real JPEG
fixture, OpenCV's RGB → YUV 4:2:0 (BT.601 limited range) gives the NV12 buffer (U and V
interleaved) and a YUYV and UYVY buffer (its chroma rows repeated); OpenCV decodes each back to
RGB at full size (cv2.COLOR_YUV2RGB_NV12 / _YUYV / _UYVY) and Pillow resizes that with BILINEAR
to the model input, as training does. Writes FORMAT.raw (the buffer), FORMAT.ref (the
reference RGB, W×H×3 bytes) and FORMAT.box.ref (the same, with Pillow's box reduction by the
largest k of 8, 4, 2 that leaves the frame at least W×H first, of the frame cut to whole k×k
blocks: what fisheyedet does by default) into OUT.

    python raw_colour.py IMAGE.jpg OUT W H
"""
import sys

import cv2
import numpy as np
from PIL import Image

src, out, w, h = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
rgb = np.asarray(Image.open(src).convert("RGB"))
H, W = rgb.shape[:2]
i420 = cv2.cvtColor(rgb, cv2.COLOR_RGB2YUV_I420)  # Y (H rows of W), then the U and V planes
y = i420[:H]
chroma = i420[H:].reshape(-1)
n = (H // 2) * (W // 2)
u, v = chroma[:n].reshape(H // 2, W // 2), chroma[n:].reshape(H // 2, W // 2)
nv12 = np.concatenate([y.reshape(-1), np.stack([u, v], -1).reshape(-1)])
u2, v2 = np.repeat(u, 2, 0), np.repeat(v, 2, 0)  # 4:2:2: the chroma rows repeated
yuyv = np.stack([y[:, 0::2], u2, y[:, 1::2], v2], -1).reshape(H, W * 2)
uyvy = np.stack([u2, y[:, 0::2], v2, y[:, 1::2]], -1).reshape(H, W * 2)
frames = {
    "NV12": (nv12, cv2.cvtColor(nv12.reshape(H * 3 // 2, W), cv2.COLOR_YUV2RGB_NV12)),
    "YUYV": (yuyv, cv2.cvtColor(yuyv.reshape(H, W, 2), cv2.COLOR_YUV2RGB_YUYV)),
    "UYVY": (uyvy, cv2.cvtColor(uyvy.reshape(H, W, 2), cv2.COLOR_YUV2RGB_UYVY)),
}
for name, (buf, full) in frames.items():
    open(f"{out}/{name}.raw", "wb").write(np.ascontiguousarray(buf).tobytes())
    small = np.asarray(Image.fromarray(full).resize((w, h), Image.BILINEAR))
    open(f"{out}/{name}.ref", "wb").write(small.tobytes())
    k = next((k for k in (8, 4, 2) if W // k >= w and H // k >= h), 1)
    cut = Image.fromarray(full[: H // k * k, : W // k * k]).reduce(k)
    boxed = np.asarray(cut.resize((w, h), Image.BILINEAR))
    open(f"{out}/{name}.box.ref", "wb").write(boxed.tobytes())
print(f"{W}x{H}")
