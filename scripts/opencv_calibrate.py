#!/usr/bin/env python3
"""OpenCV's calibration on the same images as `markerloc calibrate`, for comparison.

  opencv_calibrate.py --charuco 5x7:0.04:0.02:DICT_6X6_250 [--legacy-pattern] IMAGE...
  opencv_calibrate.py --chessboard 11x8:0.015 IMAGE...
  opencv_calibrate.py --compare markerloc.json ...   (same as above, plus relative differences)

ChArUco: cv2.aruco.CharucoDetector + cv2.calibrateCamera; chessboard: findChessboardCorners +
cornerSubPix((11,11), (-1,-1), 30 iterations / 0.001) + calibrateCamera. Prints one JSON object
with the same keys as markerloc ("rms", "camera_matrix", "dist_coeffs", "images_used",
"per_view_rms", "seconds"); with --compare also "compare": {fx, fy, cx, cy relative difference,
rms difference}. Views with fewer than --min-corners corners are skipped (markerloc's default 6).
"""
import argparse, json, sys, time
import cv2
import numpy as np


def main():
    ap = argparse.ArgumentParser()
    g = ap.add_mutually_exclusive_group(required=True)
    g.add_argument("--charuco")
    g.add_argument("--chessboard")
    ap.add_argument("--legacy-pattern", action="store_true")
    ap.add_argument("--min-corners", type=int, default=6)
    ap.add_argument("--compare", help="markerloc calibrate's JSON output (file)")
    ap.add_argument("images", nargs="+")
    a = ap.parse_args()
    t0 = time.time()
    objs, imgs, used, size = [], [], [], None
    if a.charuco:
        dims, sq, mk, dname = a.charuco.split(":")
        c, r = (int(v) for v in dims.lower().split("x"))
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dname.upper()))
        board = cv2.aruco.CharucoBoard((c, r), float(sq), float(mk), d)
        board.setLegacyPattern(a.legacy_pattern)
        det = cv2.aruco.CharucoDetector(board)
    else:
        dims, sq = a.chessboard.split(":")
        c, r = (int(v) for v in dims.lower().split("x"))
        grid = np.zeros((c * r, 3), np.float32)
        grid[:, :2] = np.mgrid[0:c, 0:r].T.reshape(-1, 2) * float(sq)
    for p in a.images:
        gray = cv2.imread(p, cv2.IMREAD_GRAYSCALE)
        if gray is None:
            print(f"{p}: unreadable", file=sys.stderr)
            continue
        if a.charuco:
            corners, ids, _, _ = det.detectBoard(gray)
            if ids is None or len(ids) < max(a.min_corners, 4):
                print(f"{p}: board not found", file=sys.stderr)
                continue
            o, i = board.matchImagePoints(corners, ids)
        else:
            ok, corners = cv2.findChessboardCorners(gray, (c, r))
            if not ok:
                print(f"{p}: board not found", file=sys.stderr)
                continue
            corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                                       (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001))
            o, i = grid, corners
        objs.append(np.asarray(o, np.float32).reshape(-1, 3))
        imgs.append(np.asarray(i, np.float32).reshape(-1, 2))
        used.append(p)
        size = gray.shape[::-1]
    if not used:
        sys.exit("board not found in any image")
    rms, K, dist, rv, tv, _, _, pve = cv2.calibrateCameraExtended(objs, imgs, size, None, None)
    out = {
        "rms": rms,
        "camera_matrix": K.tolist(),
        "dist_coeffs": dist.ravel().tolist(),
        "images_used": used,
        "per_view_rms": pve.ravel().tolist(),
        "seconds": time.time() - t0,
    }
    if a.compare:
        m = json.load(open(a.compare))
        mk_ = m["camera_matrix"]
        rel = lambda x, y: (x - y) / y
        out["compare"] = {
            "fx": rel(mk_[0][0], K[0, 0]), "fy": rel(mk_[1][1], K[1, 1]),
            "cx": rel(mk_[0][2], K[0, 2]), "cy": rel(mk_[1][2], K[1, 2]),
            "rms_diff": m["rms"] - rms,
            "same_images": [x for x in m["images_used"]] == used,
        }
    print(json.dumps(out))


if __name__ == "__main__":
    main()
