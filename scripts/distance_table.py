#!/usr/bin/env python3
"""Estimated vs true distance at 0.27–0.70 m, the navigation seed's table, from renders.

  scripts/distance_table.py [--out DIR] [--markerloc target/release/markerloc] [--markdown]
      [--distances 0.3,0.5,1,2,3,4] [--gamma 2.2] [--blur 1.0] [--ml-args "--edge-gamma 2.2"]
      [--repeats 20]

--gamma renders gamma-encoded images (blur in light, `markerloc synth --gamma`), --ml-args passes
options to `markerloc pose` (e.g. the matching --edge-gamma); the last column is then the
relative error of each estimator.

Setup as in the seed: the Creative Live! Cam Sync HD at 640x480 with its calibration
(data/cameras/creative_live_cam_sync_hd_640x480.yml: fx 613.57, fy 612.72, cx 323.63,
cy 236.86, k1 0.220, k2 −1.59, p1 −1.16e-3, p2 −1.87e-3, k3 3.75 — the scenes are rendered
through that distortion and both estimators are given it), one DICT_4X4_50 marker (id 7) of
side 0.100 m, frontal-ish (tilted 10° about an axis at 30° in the image plane), its centre
slightly off the optical axis, at a true distance |t| of 0.27, 0.30, …, 0.70 m. Mild blur
(σ 0.6 px) and noise (σ 2 grey levels), procedural clutter behind. One image per distance
(`markerloc synth --place`, exact truth).

--repeats N renders N images per distance instead (seeds differ, so do noise and clutter, and the
pose is jittered: the marker's centre by up to ±2° off the nominal direction and its tilt axis
turned by up to ±20°, at exactly the same distance, so the corners fall on other pixel phases).
A 15–20 px marker's distance moves by ~0.7 % for 0.1 px of corner noise, so one image per distance
cannot tell a bias under 0.5 %: the table then gives the mean relative error over the images
where the marker was found, its standard error (σ/√n), and the count found.

Columns: true distance |t|, markerloc's `distance` from `markerloc pose`, its error in mm,
OpenCV 5.1's |tvec| from ArucoDetector (CORNER_REFINE_SUBPIX) + solvePnP(SOLVEPNP_IPPE_SQUARE),
its error in mm.
"""
import argparse
import json
import math
import os
import subprocess
import sys

import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
CAMERA = os.path.join(ROOT, "data", "cameras", "creative_live_cam_sync_hd_640x480.yml")
DISTANCES = (0.27, 0.30, 0.35, 0.40, 0.45, 0.50, 0.55, 0.60, 0.65, 0.70)
LENGTH = 0.1
MARKER_ID = 7
DICT = "DICT_4X4_50"


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"{' '.join(cmd[:3])} … failed ({r.returncode}):\n{r.stderr}")
    return r.stdout


def frontal_ish_pose(distance, jitter=None):
    """rvec, tvec of a marker facing the camera (marker y = image up), tilted 10°, centre
    towards (0.02, −0.015, 1) at exactly `distance`; `jitter` (a numpy Generator) moves the
    direction by up to ±2° per axis and turns the tilt axis by up to ±20°."""
    facing, _ = cv2.Rodrigues(np.array([math.pi, 0.0, 0.0]))
    axis_deg, d = 30.0, np.array([0.02, -0.015, 1.0])
    if jitter is not None:
        axis_deg += jitter.uniform(-20.0, 20.0)
        d = d + np.append(np.tan(np.radians(jitter.uniform(-2.0, 2.0, 2))), 0.0)
    axis = np.array([math.cos(math.radians(axis_deg)), math.sin(math.radians(axis_deg)), 0.0])
    tilt, _ = cv2.Rodrigues(axis * math.radians(10))
    rvec, _ = cv2.Rodrigues(tilt @ facing)
    tvec = d / np.linalg.norm(d) * distance
    return rvec.ravel(), tvec


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="/tmp/markerloc_distance_table")
    ap.add_argument("--markerloc", default=os.path.join(ROOT, "target", "release", "markerloc"))
    ap.add_argument("--seed", type=int, default=5)
    ap.add_argument("--distances", default=",".join(map(str, DISTANCES)))
    ap.add_argument("--gamma", default="1")
    ap.add_argument("--blur", default="0.6")
    ap.add_argument("--ml-args", default="")
    ap.add_argument("--repeats", type=int, default=1)
    a = ap.parse_args()
    if not os.path.exists(a.markerloc):
        sys.exit(f"{a.markerloc}: not found; run `cargo build --release` first")
    fs = cv2.FileStorage(CAMERA, cv2.FILE_STORAGE_READ)
    k = fs.getNode("camera_matrix").mat()
    dist = fs.getNode("distortion_coefficients").mat()
    fs.release()
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICT)), params)
    h = LENGTH / 2
    obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)
    rows = []
    example = None
    for i, d in enumerate(float(v) for v in a.distances.split(",")):
        found = []
        for r in range(a.repeats):
            jitter = np.random.default_rng(a.seed * 7919 + i * 1000 + r) if a.repeats > 1 else None
            rvec, tvec = frontal_ish_pose(d, jitter)
            name = f"d{int(round(d * 100)):03d}cm" + (f"_{r:02d}" if a.repeats > 1 else "")
            out = os.path.join(a.out, name)
            place = ",".join([str(MARKER_ID)] + [repr(float(v)) for v in list(rvec) + list(tvec)])
            seed = a.seed + i if a.repeats == 1 else a.seed + 1000 * i + r
            synth = [a.markerloc, "synth", "--dict", DICT, "--count", "1", "--seed", str(seed),
                     "--camera", CAMERA, "--length-m", str(LENGTH), f"--place={place}",
                     "--blur", a.blur, "--gamma", a.gamma, "--noise", "2", "-o", out]
            run(synth)
            with open(os.path.join(out, "truth.jsonl")) as fh:
                truth = json.loads(fh.readline())
            tm = truth["markers"][0]
            true_d = float(np.linalg.norm(tm["tvec"]))
            img = os.path.join(out, truth["image"])
            pose = [a.markerloc, "pose", "--camera", CAMERA, "--dict", DICT, "--length", str(LENGTH)]
            pose += a.ml_args.split() + [img]
            res = json.loads(run(pose).strip().splitlines()[-1])
            ours = next((m["distance"] for m in res["markers"] if m["id"] == MARKER_ID and "distance" in m), None)
            g = cv2.imread(img, cv2.IMREAD_GRAYSCALE)
            corners, ids, _ = detector.detectMarkers(g)
            theirs = None
            if ids is not None:
                for c, mid in zip(corners, ids.ravel()):
                    if mid == MARKER_ID:
                        ok, _, t = cv2.solvePnP(obj, c.reshape(4, 2).astype(np.float64), k, dist,
                                               flags=cv2.SOLVEPNP_IPPE_SQUARE)
                        if ok:
                            theirs = float(np.linalg.norm(t))
            found.append((true_d, tm["side_px"], ours, theirs))
            if example is None:
                example = (synth, pose)
        rows.append(found)

    print(f"marker side {LENGTH:.3f} m, {DICT} id {MARKER_ID}, 640x480, "
          f"camera {os.path.relpath(CAMERA, ROOT)} (with its distortion), γ {a.gamma}, blur σ {a.blur}\n")
    if a.repeats == 1:
        def cell(v, p):
            return "not detected" if v is None else f"{v:.{p}f}"

        def err(v, t):
            return "-" if v is None else f"{(v - t) * 1000:+.1f}"

        def pct(v, t):
            return "-" if v is None else f"{(v - t) / t * 100:+.2f}"
        print("| true distance (m) | side (px) | markerloc (m) | error (mm) | error (%) | OpenCV IPPE_SQUARE (m) | error (mm) | error (%) |")
        print("|---:|---:|---:|---:|---:|---:|---:|---:|")
        for ((true_d, side, ours, theirs),) in rows:
            print(f"| {true_d:.3f} | {side:.0f} | {cell(ours, 4)} | {err(ours, true_d)} | {pct(ours, true_d)} "
                  f"| {cell(theirs, 4)} | {err(theirs, true_d)} | {pct(theirs, true_d)} |")
        ok = [(o - t) * 1000 for ((t, _, o, _),) in rows if o is not None]
        cv = [(o - t) * 1000 for ((t, _, _, o),) in rows if o is not None]
        if ok and cv:
            print(f"\nmean |error|: markerloc {sum(map(abs, ok)) / len(ok):.1f} mm, OpenCV {sum(map(abs, cv)) / len(cv):.1f} mm")
    else:
        def stats(found, col):
            e = [(f[col] - f[0]) / f[0] * 100 for f in found if f[col] is not None]
            if not e:
                return "not detected"
            se = (np.std(e, ddof=1) / math.sqrt(len(e))) if len(e) > 1 else float("nan")
            return f"{np.mean(e):+.2f} ± {se:.2f} ({len(e)}/{len(found)})"
        print(f"{a.repeats} images per distance; cells: mean relative distance error % ± its standard "
              "error (found / rendered)\n")
        print("| true distance (m) | side (px) | markerloc | OpenCV SUBPIX + IPPE_SQUARE |")
        print("|---:|---:|---:|---:|")
        for found in rows:
            side = np.median([f[1] for f in found])
            print(f"| {found[0][0]:.3f} | {side:.0f} | {stats(found, 2)} | {stats(found, 3)} |")
    rel = lambda x: os.path.relpath(x, ROOT) if x.startswith(ROOT) else x  # noqa: E731
    print("\nexample commands (first row):\n  " + " ".join(map(rel, example[0])) + "\n  " + " ".join(map(rel, example[1])))


if __name__ == "__main__":
    main()
