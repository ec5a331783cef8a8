#!/usr/bin/env python3
"""Run OpenCV's ArUco detector over images and write `markerloc detect`-shaped JSON Lines.

Each output line: {"image": <path as listed>, "markers": [{"id": int, "corners": [[x,y]*4]}]}
with OpenCV's corner order and pixel convention (centre of the top-left pixel = (0,0)).

Inputs: image files, directories (all png/jpg/pgm inside, sorted) or a truth.jsonl written by
`markerloc synth` (images resolved relative to it; the dictionary defaults to the truth's).

  scripts/opencv_detect.py /tmp/set/truth.jsonl -o /tmp/set/opencv.jsonl
  scripts/opencv_detect.py /tmp/set/truth.jsonl --subpix -o /tmp/set/opencv_subpix.jsonl
  scripts/opencv_detect.py /tmp/set --dict DICT_6X6_250 --bench 5

--bench K times detectMarkers only (decoding excluded), K runs per image, single thread, and
prints median/min ms per image as JSON on stderr.
"""
import argparse
import json
import os
import statistics
import sys
import time

import cv2

EXTS = (".png", ".jpg", ".jpeg", ".pgm", ".bmp")


def list_inputs(inputs):
    """[(listed name, file path)] and the dictionary named by a truth file, if any."""
    out, dict_name = [], None
    for inp in inputs:
        if os.path.isdir(inp):
            for f in sorted(os.listdir(inp)):
                if f.lower().endswith(EXTS):
                    out.append((f, os.path.join(inp, f)))
        elif inp.endswith(".jsonl"):
            base = os.path.dirname(inp)
            with open(inp) as fh:
                for n, line in enumerate(fh, 1):
                    if not line.strip():
                        continue
                    try:
                        t = json.loads(line)
                    except json.JSONDecodeError as e:
                        sys.exit(f"{inp}:{n}: bad JSON: {e}")
                    if "image" not in t:
                        sys.exit(f"{inp}:{n}: no 'image' key")
                    dict_name = dict_name or t.get("dictionary")
                    out.append((t["image"], os.path.join(base, t["image"])))
        else:
            out.append((inp, inp))
    return out, dict_name


def make_detector(dict_name, subpix):
    name = dict_name if dict_name.startswith("DICT_") else "DICT_" + dict_name
    if not hasattr(cv2.aruco, name):
        sys.exit(f"unknown dictionary {dict_name}")
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    p = cv2.aruco.DetectorParameters()
    if subpix:
        p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    return cv2.aruco.ArucoDetector(d, p)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("inputs", nargs="+")
    ap.add_argument("--dict", default=None, help="OpenCV dictionary name (default: the truth's, else DICT_4X4_50)")
    ap.add_argument("--subpix", action="store_true", help="CORNER_REFINE_SUBPIX")
    ap.add_argument("-o", "--out", default="-", help="output .jsonl (default stdout)")
    ap.add_argument("--bench", type=int, default=0, metavar="K", help="time detectMarkers K times per image")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    files, truth_dict = list_inputs(a.inputs)
    det = make_detector(a.dict or truth_dict or "DICT_4X4_50", a.subpix)
    out = sys.stdout if a.out == "-" else open(a.out, "w")
    per_image_median, all_min = [], float("inf")
    for name, path in files:
        img = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
        if img is None:
            sys.exit(f"{path}: cannot read image")
        corners, ids, _ = det.detectMarkers(img)
        markers = []
        if ids is not None:
            for c, i in zip(corners, ids.flatten()):
                markers.append({"id": int(i), "corners": [[float(x), float(y)] for x, y in c.reshape(4, 2)]})
        out.write(json.dumps({"image": name, "markers": markers}) + "\n")
        if a.bench > 0:
            ts = []
            for _ in range(a.bench):
                t0 = time.perf_counter()
                det.detectMarkers(img)
                ts.append((time.perf_counter() - t0) * 1000.0)
            per_image_median.append(statistics.median(ts))
            all_min = min(all_min, min(ts))
    if out is not sys.stdout:
        out.close()
    if a.bench > 0 and per_image_median:
        print(json.dumps({
            "images": len(per_image_median),
            "runs_per_image": a.bench,
            "median_ms": round(statistics.median(per_image_median), 3),
            "mean_ms": round(statistics.mean(per_image_median), 3),
            "min_ms": round(all_min, 3),
            "subpix": a.subpix,
            "opencv": cv2.__version__,
        }), file=sys.stderr)


if __name__ == "__main__":
    main()
