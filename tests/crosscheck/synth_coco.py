"""Checks a `fisheyedet synth` folder with pycocotools: the COCO file loads with the COCO API,
and for every annotation annToMask equals the instance-id PNG at that object's id, area equals
the mask's pixel count and bbox equals pycocotools' toBbox of the RLE.

    .venv/bin/python tests/crosscheck/synth_coco.py DIR
"""

import os
import sys

import numpy as np
from PIL import Image
from pycocotools import mask as mask_utils
from pycocotools.coco import COCO


def main(root):
    coco = COCO(os.path.join(root, "annotations.json"))
    n = 0
    for ann in coco.loadAnns(coco.getAnnIds()):
        img = coco.loadImgs(ann["image_id"])[0]
        ids = np.asarray(Image.open(os.path.join(root, img["mask_file"])))
        want = ids == ann["object_id"]
        got = coco.annToMask(ann).astype(bool)
        if got.shape != want.shape or not np.array_equal(got, want):
            sys.exit(f"annotation {ann['id']}: mask differs from {img['mask_file']} == {ann['object_id']}")
        rle = {"size": ann["segmentation"]["size"], "counts": ann["segmentation"]["counts"].encode()}
        if int(mask_utils.area(rle)) != ann["area"] or int(want.sum()) != ann["area"]:
            sys.exit(f"annotation {ann['id']}: area {ann['area']} vs pycocotools {int(mask_utils.area(rle))}")
        if [round(v) for v in mask_utils.toBbox(rle).tolist()] != ann["bbox"]:
            sys.exit(f"annotation {ann['id']}: bbox {ann['bbox']} vs pycocotools {mask_utils.toBbox(rle).tolist()}")
        n += 1
    print(f"synth_coco: {n} annotations agree with pycocotools over {len(coco.getImgIds())} images")


if __name__ == "__main__":
    main(sys.argv[1])
