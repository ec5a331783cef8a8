#!/usr/bin/env python3
"""Compare markerloc's detector with OpenCV 5.1's ArucoDetector on the same images, same run.

Scenes: the real photos in ../shared/data (recall vs gold / OpenCV), the 35 marker-free
backgrounds (any detection is a false positive), and cluttered 640x480 / 1280x720 scenes made by
pasting DICT_6X6_250 markers (supersampled warp, known corners) onto resized backgrounds.

Prints recall (overall and < 30 px), corner RMS against ground truth (ours vs OpenCV with
CORNER_REFINE_SUBPIX), wrong ids, false positives and median times. Needs the release example:
  cargo build --release --example detect_bench
Usage: python3 scripts/bench_detect_vs_opencv.py [--shared DIR] [--repeat N] [--ecr RATE]
"""
import argparse, glob, json, os, subprocess, sys, tempfile, time
import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def find_shared(arg):
    for p in [arg, os.path.join(ROOT, "../shared"), os.path.join(ROOT, "../../shared")]:
        if p and os.path.isdir(os.path.join(p, "data")):
            return os.path.abspath(p)
    sys.exit("no ../shared/data")


def ours(dict_spec, paths, repeat, extra):
    exe = os.path.join(ROOT, "target/release/examples/detect_bench")
    out = subprocess.run([exe, "--dict", dict_spec, "--repeat", str(repeat)] + extra + paths,
                         check=True, capture_output=True, text=True).stdout
    return {j["image"]: j for j in map(json.loads, out.splitlines())}


def opencv(dictionary, img, repeat, subpix=False):
    p = cv2.aruco.DetectorParameters()
    if subpix:
        p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(dictionary, p)
    ts = []
    for _ in range(repeat):
        t = time.perf_counter()
        c, ids, _ = det.detectMarkers(img)
        ts.append((time.perf_counter() - t) * 1e3)
    ms = []
    if ids is not None:
        for cc, i in zip(c, ids.ravel()):
            ms.append({"id": int(i), "corners": cc.reshape(4, 2).tolist()})
    return ms, float(np.median(ts))


def make_scene(bg, size, rng, dictionary, n):
    """Paste n markers (random size 14..160 px, rotation, mild perspective) at 4x and downsample."""
    W, H = size
    S = 4
    big = cv2.resize(cv2.resize(bg, (W, H), interpolation=cv2.INTER_AREA), (W * S, H * S), interpolation=cv2.INTER_NEAREST)
    truth = []
    boxes = []
    for _ in range(n * 20):
        if len(truth) >= n:
            break
        side = float(np.exp(rng.uniform(np.log(14), np.log(160))))
        cx, cy = rng.uniform(side, W - side), rng.uniform(side, H - side)
        if any(abs(cx - bx) < (side + bs) * 0.75 and abs(cy - by) < (side + bs) * 0.75 for bx, by, bs in boxes):
            continue
        boxes.append((cx, cy, side))
        mid = int(rng.integers(0, 250))
        cells = 8
        quiet = 1
        mk = cv2.aruco.generateImageMarker(dictionary, mid, cells * 10)
        mk = cv2.copyMakeBorder(mk, 10 * quiet, 10 * quiet, 10 * quiet, 10 * quiet, cv2.BORDER_CONSTANT, value=255)
        m = mk.shape[0]
        a = rng.uniform(0, 2 * np.pi)
        half = side / 2 * (cells + 2 * quiet) / cells
        quad = []
        for k in range(4):
            ang = a + k * np.pi / 2 - 3 * np.pi / 4
            r = half * np.sqrt(2) * rng.uniform(0.9, 1.1)
            quad.append([cx + r * np.cos(ang), cy + r * np.sin(ang)])
        quad = np.array(quad)
        src = np.array([[-0.5, -0.5], [m - 0.5, -0.5], [m - 0.5, m - 0.5], [-0.5, m - 0.5]], np.float64)
        dst_big = (quad + 0.5) * S - 0.5
        Hm = cv2.getPerspectiveTransform(src.astype(np.float32), dst_big.astype(np.float32))
        warped = cv2.warpPerspective(mk, Hm, (W * S, H * S), flags=cv2.INTER_NEAREST, borderValue=0)
        mask = cv2.warpPerspective(np.full_like(mk, 255), Hm, (W * S, H * S), flags=cv2.INTER_NEAREST, borderValue=0)
        big = np.where(mask > 0, warped, big)
        # marker's outer black corners in the small image
        q = 10 * quiet - 0.5
        e = m - 10 * quiet - 0.5
        pts = cv2.perspectiveTransform(np.array([[[q, q], [e, q], [e, e], [q, e]]], np.float64), Hm.astype(np.float64))[0]
        corners = (pts + 0.5) / S - 0.5
        truth.append({"id": mid, "corners": corners.tolist(), "side": side})
    img = cv2.resize(big, (W, H), interpolation=cv2.INTER_AREA)
    return img, truth


def match(truth, dets, tol=3.0):
    """Return (found, wrong_id, sq corner errors) matching detections to truth by centre."""
    found, wrong, errs = [], 0, []
    used = set()
    for t in truth:
        tc = np.array(t["corners"])
        best = None
        for k, d in enumerate(dets):
            dc = np.array(d["corners"])
            if np.linalg.norm(dc.mean(0) - tc.mean(0)) < max(tol, 0.25 * t.get("side", 20)):
                best = k
        if best is None:
            found.append(False)
            continue
        used.add(best)
        d = dets[best]
        if d["id"] != t["id"]:
            wrong += 1
            found.append(False)
            continue
        found.append(True)
        errs.extend(np.sum((np.array(d["corners"]) - tc) ** 2, 1).tolist())
    extra = len(dets) - len(used)
    return found, wrong, errs, extra


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--shared")
    ap.add_argument("--repeat", type=int, default=7)
    ap.add_argument("--scenes", type=int, default=8)
    ap.add_argument("--extra", default="", help="extra args for detect_bench, e.g. '--ecr 0.6'")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    shared = find_shared(a.shared)
    extra = a.extra.split()
    d6 = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_6X6_250)
    rng = np.random.default_rng(1)
    tmp = tempfile.mkdtemp()

    # Backgrounds: false positives with every dictionary of the probe, ours in one pass.
    bgs = sorted(glob.glob(os.path.join(shared, "data/backgrounds/robo_industrial/*.png")))
    names = ["DICT_4X4_1000", "DICT_5X5_1000", "DICT_6X6_1000", "DICT_7X7_1000", "DICT_ARUCO_ORIGINAL",
             "DICT_ARUCO_MIP_36h12", "DICT_APRILTAG_16h5", "DICT_APRILTAG_25h9", "DICT_APRILTAG_36h10", "DICT_APRILTAG_36h11"]
    r = ours(",".join(names), bgs, 1, extra)
    fp = sum(len(j["markers"]) for j in r.values())
    print(f"backgrounds: {len(bgs)} images x {len(names)} dictionaries: our detections {fp}")

    # Cluttered scenes with known markers.
    for size in [(640, 480), (1280, 720)]:
        paths, truths = [], []
        for i in range(a.scenes):
            bg = cv2.imread(bgs[i % len(bgs)], 0)
            img, truth = make_scene(bg, size, rng, d6, 12)
            p = os.path.join(tmp, f"scene_{size[0]}_{i}.png")
            cv2.imwrite(p, img)
            paths.append(p)
            truths.append(truth)
        r = ours("DICT_6X6_250", paths, a.repeat, extra)
        stats = {k: {"found": [], "small": [], "wrong": 0, "errs": [], "extra": 0, "ms": []} for k in ["ours", "opencv", "opencv_subpix"]}
        for p, truth in zip(paths, truths):
            img = cv2.imread(p, 0)
            res = {"ours": (r[p]["markers"], r[p]["ms"])}
            res["opencv"] = opencv(d6, img, a.repeat)
            res["opencv_subpix"] = opencv(d6, img, 3, subpix=True)
            for k, (dets, ms) in res.items():
                f, w, e, x = match(truth, dets)
                s = stats[k]
                s["found"] += f
                s["small"] += [ff for ff, t in zip(f, truth) if t["side"] < 30]
                s["wrong"] += w
                s["errs"] += e
                s["extra"] += x
                s["ms"].append(ms)
        print(f"cluttered {size[0]}x{size[1]}: {a.scenes} scenes, {len(stats['ours']['found'])} markers "
              f"({len(stats['ours']['small'])} under 30 px)")
        for k, s in stats.items():
            rms = np.sqrt(np.mean(s["errs"])) if s["errs"] else float("nan")
            print(f"  {k:14s} recall {np.mean(s['found']):.3f}  <30px {np.mean(s['small']) if s['small'] else float('nan'):.3f}"
                  f"  corner RMS {rms:.3f} px  wrong ids {s['wrong']}  unmatched {s['extra']}  median {np.median(s['ms']):.2f} ms")
        print(f"  speed ratio opencv/ours: {np.median(stats['opencv']['ms']) / np.median(stats['ours']['ms']):.1f}x")

    # Real photos: ids found vs OpenCV (same images).
    for folder in ["opencv_aruco_tutorial", "apriltag_test_data", "robo_charuco_5x7_calib"]:
        base = os.path.join(shared, "data", folder)
        spec = json.load(open(os.path.join(base, "detect_spec.json")))
        tot_ours = tot_cv = 0
        t_ours, t_cv = [], []
        for im in spec["images"]:
            dname = spec.get("per_image", {}).get(im, spec["default_dict"])
            if dname.startswith("custom:"):
                fs = cv2.FileStorage(os.path.join(base, dname[7:]), 0)
                dcv = cv2.aruco.Dictionary()
                dcv.readDictionary(fs.root())
                dspec = os.path.join(base, dname[7:])
            else:
                dcv = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dname))
                dspec = dname
            path = os.path.join(base, im)
            rr = ours(dspec, [path], a.repeat, extra)[path]
            cvm, ms = opencv(dcv, cv2.imread(path, 0), a.repeat)
            ids_o = sorted(m["id"] for m in rr["markers"])
            ids_c = sorted(m["id"] for m in cvm)
            tot_ours += len(ids_o)
            tot_cv += len(ids_c)
            t_ours.append(rr["ms"])
            t_cv.append(ms)
            if ids_o != ids_c:
                print(f"  {folder}/{im}: ours-only {sorted(set(ids_o) - set(ids_c))} opencv-only {sorted(set(ids_c) - set(ids_o))} (counts {len(ids_o)}/{len(ids_c)})")
        print(f"{folder}: markers ours {tot_ours}, opencv {tot_cv}; median ms ours {np.median(t_ours):.2f} opencv {np.median(t_cv):.2f}")


if __name__ == "__main__":
    main()
