#!/usr/bin/env python3
"""Separate corner detection from optimisation on rendered calibration views with a known camera.

  calib_crossfeed.py DIR [--points-tool PATH] [--mask-hull]

DIR comes from `markerloc synth-board` (views + truth.json). Three corner sets per view:
  truth     the exact corners from truth.json (only those the detector in question also found,
            see "truth@ml" / "truth@cv", and all inner corners inside the image, "truth@all"),
  markerloc markerloc's detector (via the `calib_points detect` helper),
  opencv    cv2.aruco.CharucoDetector or findChessboardCorners + cornerSubPix (as opencv_calibrate.py).
Every set is calibrated by both solvers (cv2.calibrateCamera and markerloc's, via `calib_points
solve`), and scored against the true camera as calib_vs_truth.py does (fx %, principal point px,
dist_rms_px). Corners are matched to the truth by nearest true corner (< 3 px), and the truth's
board coordinates are used for every set, so board-symmetry ordering never matters.
Also prints per-set corner error statistics (RMS, by distance from the principal point).
"""
import argparse, json, os, subprocess, sys, tempfile
import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
from calib_vs_truth import score  # noqa: E402


def board_objects(target):
    kind, spec = target.split(":", 1)
    if kind == "charuco":
        dims, sq, mk, dname = spec.split(":")
        c, r = (int(v) for v in dims.lower().split("x"))
        d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dname.upper()))
        board = cv2.aruco.CharucoBoard((c, r), float(sq), float(mk), d)
        return kind, board, np.asarray(board.getChessboardCorners(), float)[:, :2]
    dims, sq = spec.split(":")
    c, r = (int(v) for v in dims.lower().split("x"))
    k = np.arange(c * r)
    return kind, (c, r), np.stack([(k % c + 1) * float(sq), (k // c + 1) * float(sq)], 1)


def opencv_corners(kind, board, path):
    gray = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if kind == "charuco":
        det = cv2.aruco.CharucoDetector(board)
        corners, ids, _, _ = det.detectBoard(gray)
        return np.zeros((0, 2)) if ids is None else corners.reshape(-1, 2).astype(float)
    ok, corners = cv2.findChessboardCorners(gray, board)
    if not ok:
        return np.zeros((0, 2))
    corners = cv2.cornerSubPix(gray, corners, (11, 11), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_MAX_ITER, 30, 0.001))
    return corners.reshape(-1, 2).astype(float)


def match(truth_pts, pts):
    """Indices of the true corner nearest to each point (< 3 px), -1 otherwise."""
    valid = np.array([t is not None for t in truth_pts])
    tp = np.array([t if t is not None else [1e9, 1e9] for t in truth_pts], float)
    out = []
    for p in pts:
        d = np.hypot(*(tp - p).T)
        k = int(np.argmin(d))
        out.append(k if d[k] < 3 and valid[k] else -1)
    return np.array(out, int)


def cv_solve(views, size):
    objs = [np.c_[o, np.zeros(len(o))].astype(np.float32) for o, _ in views]
    imgs = [i.astype(np.float32) for _, i in views]
    rms, K, dist, *_ = cv2.calibrateCamera(objs, imgs, size, None, None)
    return {"rms": rms, "camera_matrix": K.tolist(), "dist_coeffs": dist.ravel().tolist(),
            "images_used": list(range(len(views)))}


def ml_solve(views, size, tool):
    with tempfile.NamedTemporaryFile("w", suffix=".json", delete=False) as f:
        json.dump({"width": size[0], "height": size[1],
                   "views": [{"object": o.tolist(), "points": i.tolist()} for o, i in views]}, f)
    try:
        out = subprocess.run([tool, "solve", f.name], capture_output=True, text=True, check=True).stdout
    finally:
        os.unlink(f.name)
    return json.loads(out)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--points-tool", default=os.path.join(HERE, "..", "target", "release", "examples", "calib_points"))
    ap.add_argument("--min-corners", type=int, default=6)
    a = ap.parse_args()
    truth = json.load(open(os.path.join(a.dir, "truth.json")))
    kind, board, obj = board_objects(truth["target"])
    size = (truth["width"], truth["height"])
    c = truth["camera"]
    pp = np.array([c["cx"], c["cy"]])
    images = [os.path.join(a.dir, v["image"]) for v in truth["views"]]
    spec = truth["target"].split(":", 1)[1]
    ml = json.loads(subprocess.run([a.points_tool, "detect", f"--{kind}", spec] + images,
                                   capture_output=True, text=True, check=True).stdout)
    sets = {k: [] for k in ("markerloc", "opencv", "truth@ml", "truth@cv", "truth@all")}
    errs = {"markerloc": [], "opencv": []}
    counts = {"markerloc": 0, "opencv": 0, "truth@all": 0, "missed_ml": 0, "missed_cv": 0}
    for vi, (v, path) in enumerate(zip(truth["views"], images)):
        tc = v["corners"]
        inside = [k for k, t in enumerate(tc) if t is not None]
        tarr = np.array([t if t is not None else [np.nan, np.nan] for t in tc], float)
        found = {"markerloc": np.asarray(ml["views"][vi]["points"], float).reshape(-1, 2),
                 "opencv": opencv_corners(kind, board, path)}
        ids = {}
        for name, pts in found.items():
            m = match(tc, pts)
            keep = m >= 0
            if (~keep).any():
                print(f"{name} view {vi}: {(~keep).sum()} corners not near any true corner", file=sys.stderr)
            ids[name] = set(m[keep].tolist())
            if keep.sum() >= a.min_corners:
                sets[name].append((obj[m[keep]], pts[keep]))
                e = pts[keep] - tarr[m[keep]]
                r = np.hypot(*(tarr[m[keep]] - pp).T)
                errs[name].extend(np.c_[e, r].tolist())
                counts[name] += int(keep.sum())
        counts["truth@all"] += len(inside)
        counts["missed_ml"] += len(set(inside) - ids["markerloc"])
        counts["missed_cv"] += len(set(inside) - ids["opencv"])
        for name, key in (("truth@ml", "markerloc"), ("truth@cv", "opencv")):
            k = sorted(ids[key])
            if len(k) >= a.min_corners:
                sets[name].append((obj[k], tarr[k]))
        if len(inside) >= a.min_corners:
            sets["truth@all"].append((obj[inside], tarr[inside]))
    print(json.dumps({"dir": a.dir, "counts": counts}))
    rmax = np.hypot(max(pp[0], size[0] - pp[0]), max(pp[1], size[1] - pp[1]))
    for name, e in errs.items():
        e = np.array(e)
        bins = {}
        for lo, hi in ((0, 0.33), (0.33, 0.66), (0.66, 1.01)):
            sel = (e[:, 2] >= lo * rmax) & (e[:, 2] < hi * rmax)
            if sel.any():
                bins[f"r{lo:.2f}-{hi:.2f}"] = {"n": int(sel.sum()),
                                               "rms": round(float(np.sqrt((e[sel, :2] ** 2).sum(1).mean())), 4),
                                               "mean": np.round(e[sel, :2].mean(0), 4).tolist()}
        print(json.dumps({"corners": name, "n": len(e), "rms_px": round(float(np.sqrt((e[:, :2] ** 2).sum(1).mean())), 4),
                          "by_radius": bins}))
    for name, views in sets.items():
        for solver, fn in (("cv2", lambda v: cv_solve(v, size)), ("markerloc", lambda v: ml_solve(v, size, a.points_tool))):
            r = score(truth, fn(views))
            print(json.dumps({"corners": name, "solver": solver, **{k: round(x, 4) for k, x in r.items()}}))


if __name__ == "__main__":
    main()
