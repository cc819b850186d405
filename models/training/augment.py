"""Photometric and sensor augmentation for training (issue 23): what differs between our
renderer and a real camera, drawn fresh for every image of every batch. The geometry is left
alone, so the targets stay exact:

- exposure and contrast (gain 0.55–1.5, offset ±0.08), per-channel white balance (±15 %), gamma
  (0.7–1.45), now and then grey (8 %);
- blur (25 %: a 3×3 box, or 5×5 at 8 %), Gaussian sensor noise (σ up to 0.045), JPEG
  re-compression at quality 25–90 (35 %);
- cut-outs (30 %: one to three rectangles of 4–22 % of each side in a random flat colour).

Input and output are float32 images in 0..1, [B, H, W, 3].
"""

import io

import numpy as np
from PIL import Image


def box_blur(img, k):
    pad = k // 2
    p = np.pad(img, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    out = np.zeros_like(img)
    for dy in range(k):
        for dx in range(k):
            out += p[dy:dy + img.shape[0], dx:dx + img.shape[1]]
    return out / (k * k)


def jpeg(img, quality):
    buf = io.BytesIO()
    Image.fromarray((img * 255).round().clip(0, 255).astype(np.uint8)).save(buf, "JPEG", quality=int(quality))
    buf.seek(0)
    return np.asarray(Image.open(buf).convert("RGB"), np.float32) / 255.0


def augment(x, rng):
    out = np.empty_like(x)
    for j, img in enumerate(x):
        img = img.copy()
        gain = rng.uniform(0.55, 1.5)
        img = img * gain * rng.uniform(0.85, 1.15, 3).astype(np.float32) + rng.uniform(-0.08, 0.08)
        img = np.clip(img, 0.0, 1.0) ** rng.uniform(0.7, 1.45)
        if rng.random() < 0.08:
            img[:] = img.mean(2, keepdims=True)
        r = rng.random()
        if r < 0.08:
            img = box_blur(img, 5)
        elif r < 0.25:
            img = box_blur(img, 3)
        if rng.random() < 0.7:
            img = img + rng.normal(0.0, rng.uniform(0.0, 0.045), img.shape).astype(np.float32)
        img = np.clip(img, 0.0, 1.0)
        if rng.random() < 0.35:
            img = jpeg(img, rng.uniform(25, 90))
        if rng.random() < 0.3:
            h, w = img.shape[:2]
            for _ in range(rng.integers(1, 4)):
                ch, cw = int(h * rng.uniform(0.04, 0.22)), int(w * rng.uniform(0.04, 0.22))
                y, xx = rng.integers(0, h - ch), rng.integers(0, w - cw)
                img[y:y + ch, xx:xx + cw] = rng.random(3)
        out[j] = img
    return out
