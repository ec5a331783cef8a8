#!/usr/bin/env python3
"""Corner accuracy of a saddle-point step applied to OpenCV's ChArUco corners, vs the exact truth.

  charuco_saddle.py DIR [DIR...]

DIR comes from `markerloc synth-board --charuco ...` (views + truth.json). For every corner found
by cv2.aruco.CharucoDetector, fits I ≈ quadratic(x, y) by Gaussian-weighted least squares
(σ = r/2) to a (2r+1)² getRectSubPix patch around it, moves to the stationary point (3 times,
recentred) — the numpy twin of markerloc's `calib::subpix::saddle_refine` — and prints the RMS
corner error before and after for a few radii / pre-smoothing sigmas. Needs no markerloc build.
"""
import cv2, json, numpy as np, sys


def saddle(img, p, r, iters=3):
    q = np.array(p, float)
    ys, xs = np.mgrid[-r:r + 1, -r:r + 1].astype(float)
    x, y = xs.ravel(), ys.ravel()
    sw = np.sqrt(np.exp(-(x ** 2 + y ** 2) / (2 * (r / 2.0) ** 2)))
    A = np.stack([x * x, x * y, y * y, x, y, np.ones_like(x)], 1) * sw[:, None]
    for _ in range(iters):
        patch = cv2.getRectSubPix(img, (2 * r + 1, 2 * r + 1), (float(q[0]), float(q[1]))).astype(float).ravel()
        a, b, c, d, e, _ = np.linalg.lstsq(A, patch * sw, rcond=None)[0]
        H = np.array([[2 * a, b], [b, 2 * c]])
        if np.linalg.det(H) >= 0:
            return np.asarray(p, float)
        dq = np.linalg.solve(H, -np.array([d, e]))
        q = q + dq
        if np.abs(q - p).max() > r:
            return np.asarray(p, float)
        if np.hypot(*dq) < 1e-3:
            break
    return q


def run(d, r, sigma):
    t = json.load(open(d + "/truth.json"))
    dims, sq, mk, dn = t["target"].split(":", 1)[1].split(":")
    c, rr = map(int, dims.lower().split("x"))
    board = cv2.aruco.CharucoBoard((c, rr), float(sq), float(mk),
                                   cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dn.upper())))
    det = cv2.aruco.CharucoDetector(board)
    e0, e1 = [], []
    for v in t["views"]:
        g = cv2.imread(d + "/" + v["image"], cv2.IMREAD_GRAYSCALE)
        cs, ids, _, _ = det.detectBoard(g)
        if ids is None:
            continue
        gs = g.astype(np.float32)
        if sigma > 0:
            gs = cv2.GaussianBlur(gs, (0, 0), sigma)
        for p, i in zip(cs.reshape(-1, 2), ids.ravel()):
            tr = v["corners"][i]
            if tr is None:
                continue
            e0.append(p - tr)
            e1.append(saddle(gs, p, r) - tr)
    rms = lambda e: float(np.sqrt((np.array(e) ** 2).sum(1).mean()))
    print(json.dumps({"dir": d, "radius": r, "presmooth_sigma": sigma, "n": len(e0),
                      "opencv_rms_px": round(rms(e0), 4), "saddle_rms_px": round(rms(e1), 4)}))


if __name__ == "__main__":
    for d in sys.argv[1:]:
        for r, s in ((3, 0), (4, 0), (4, 1.0), (5, 0), (6, 0)):
            run(d, r, s)
