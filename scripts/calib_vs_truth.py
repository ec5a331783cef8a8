#!/usr/bin/env python3
"""Calibration accuracy against a known camera: markerloc vs OpenCV on the same rendered views.

  calib_vs_truth.py DIR [--markerloc PATH_TO_BINARY]

DIR comes from `markerloc synth-board` (views + truth.json). Runs `markerloc calibrate` and
scripts/opencv_calibrate.py (OpenCV: CharucoDetector or findChessboardCorners+cornerSubPix, then
calibrateCamera) on the same images and prints, for each, one JSON line with:
  fx_err_pct, fy_err_pct, cx_err_px, cy_err_px, dist_rms_px, rms, views
dist_rms_px: RMS over a 16-px grid of the image of |D_true(u) - D_est(u)|, where
D(u) = K·undistort(u) - u is the pixel displacement the lens model undoes at pixel u.
dist_rms_covered_px: the same RMS over only the grid points inside the convex hull of all true
board corners of all views (where the views constrain the lens); the rest of the image is
extrapolation, which on strongly distorted lenses dominates dist_rms_px.
"""
import argparse, json, os, subprocess, sys, tempfile
import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def displacement(K, d, pts):
    und = cv2.undistortPoints(pts.reshape(-1, 1, 2), K, np.array(d, float),
                              criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12))
    und = und.reshape(-1, 2)
    return und @ K[:2, :2].T + K[:2, 2] - pts


def score(truth, est):
    c = truth["camera"]
    Kt = np.array([[c["fx"], 0, c["cx"]], [0, c["fy"], c["cy"]], [0, 0, 1]], float)
    Ke = np.array(est["camera_matrix"], float)
    w, h = truth["width"], truth["height"]
    g = np.stack(np.meshgrid(np.arange(0, w, 16), np.arange(0, h, 16)), -1).reshape(-1, 2).astype(float)
    diff = displacement(Kt, c["dist"], g) - displacement(Ke, est["dist_coeffs"], g)
    pts = np.array([p for v in truth["views"] for p in v["corners"] if p is not None], np.float32)
    hull = cv2.convexHull(pts)
    inside = np.array([cv2.pointPolygonTest(hull, (float(x), float(y)), False) >= 0 for x, y in g])
    return {
        "fx_err_pct": 100 * abs(Ke[0, 0] - c["fx"]) / c["fx"],
        "fy_err_pct": 100 * abs(Ke[1, 1] - c["fy"]) / c["fy"],
        "cx_err_px": abs(Ke[0, 2] - c["cx"]),
        "cy_err_px": abs(Ke[1, 2] - c["cy"]),
        "dist_rms_px": float(np.sqrt((diff ** 2).sum(1).mean())),
        "dist_rms_covered_px": float(np.sqrt((diff[inside] ** 2).sum(1).mean())),
        "rms": est["rms"],
        "views": len(est["images_used"]),
    }


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--markerloc", default=os.path.join(HERE, "..", "target", "release", "markerloc"))
    a = ap.parse_args()
    truth = json.load(open(os.path.join(a.dir, "truth.json")))
    kind, spec = truth["target"].split(":", 1)
    images = [os.path.join(a.dir, v["image"]) for v in truth["views"]]
    with tempfile.TemporaryDirectory() as tmp:
        ml = subprocess.run([a.markerloc, "calibrate", f"--{kind}", spec, "-o", os.path.join(tmp, "c.yml")] + images,
                            capture_output=True, text=True, check=True)
    cv = subprocess.run([sys.executable, os.path.join(HERE, "opencv_calibrate.py"), f"--{kind}", spec] + images,
                        capture_output=True, text=True, check=True)
    for name, out in (("markerloc", ml.stdout), ("opencv", cv.stdout)):
        r = score(truth, json.loads(out))
        print(json.dumps({"tool": name, "target": truth["target"], **{k: round(v, 4) for k, v in r.items()}}))


if __name__ == "__main__":
    main()
