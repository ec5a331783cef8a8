#!/usr/bin/env python3
"""Marker pose accuracy of `markerloc pose` against OpenCV 5.1, on rendered scenes with exact truth.

  scripts/eval_pose.py eval  [--out DIR] [--images N] [--seed S] [--json]
  scripts/eval_pose.py bench [--markers 1000] [--iters 50]

eval: renders synthetic sets with `markerloc synth` (640x480, default pinhole camera f = 544 px,
distances 0.2–3 m, tilts up to 70°, marker sides 15–300 px, blur σ 0.3–1.0 px, noise σ 1–3
grey levels, procedural clutter), one set per printed length (0.05, 0.10, 0.16 m — one fixed
length per set so `markerloc pose --length L` applies, and together they span the size and
distance ranges). Then, on the same images:
  markerloc: `markerloc pose --camera CAM.yml --dict DICT_4X4_50 --length L IMAGES…`
  OpenCV:    ArucoDetector with CORNER_REFINE_SUBPIX, then per marker
             solvePnP(SOLVEPNP_IPPE_SQUARE) with object points (−L/2, L/2, 0), (L/2, L/2, 0),
             (L/2, −L/2, 0), (−L/2, −L/2, 0)
Both are matched to the truth by id (ids are unique within a scene) and centroid (within half
the marker side). Reported for each: rotation error (degrees, angle of R_est·R_trueᵀ) and
translation error (|t_est − t_true| / |t_true|, %), median and 95th percentile, and the flip
rate (rotation error > 30°), over markers detected by both (the fair comparison) and over each
one's own detections, overall and by true side (<30, 30–60, >60 px).
CAM.yml is written with cv2.FileStorage from the truth's camera.

bench: runs `markerloc bench pose --markers N --iters K --dump F` (release build), then times
cv2.solvePnP(SOLVEPNP_IPPE_SQUARE) on exactly those corners (single thread, one call per
marker, K passes) and prints both and the ratios (wall-clock median and min, and thread CPU
time, which other processes on a shared machine do not inflate). The Python loop's own cost is measured with
an empty loop and reported, not subtracted.

Needs the release binary: `cargo build --release` (path: --markerloc).
"""
import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time

import cv2
import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
DEFAULT_BIN = os.path.join(ROOT, "target", "release", "markerloc")
DICT = "DICT_4X4_50"
LENGTHS = (0.05, 0.10, 0.16)
BUCKETS = [("<30", 0, 30), ("30-60", 30, 60), (">60", 60, float("inf"))]
FLIP_DEG = 30.0


def run(cmd, **kw):
    r = subprocess.run(cmd, capture_output=True, text=True, **kw)
    if r.returncode not in (0,):
        sys.exit(f"{' '.join(cmd[:3])} … failed ({r.returncode}):\n{r.stderr}")
    return r.stdout


def load_jsonl(path):
    with open(path) as fh:
        return [json.loads(line) for line in fh if line.strip()]


def write_camera_yaml(path, cam, width, height):
    """The truth camera as OpenCV FileStorage YAML (what `markerloc pose --camera` reads)."""
    k = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], dtype=np.float64)
    d = np.array(cam.get("dist", [0.0] * 5), dtype=np.float64).reshape(1, -1)
    fs = cv2.FileStorage(path, cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", int(width))
    fs.write("image_height", int(height))
    fs.write("camera_matrix", k)
    fs.write("distortion_coefficients", d)
    fs.release()
    return k, d


def object_points(length):
    h = length / 2.0
    return np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], dtype=np.float64)


def rot_err_deg(rvec_a, rvec_b):
    ra, _ = cv2.Rodrigues(np.asarray(rvec_a, dtype=np.float64).reshape(3, 1))
    rb, _ = cv2.Rodrigues(np.asarray(rvec_b, dtype=np.float64).reshape(3, 1))
    c = (np.trace(ra @ rb.T) - 1.0) / 2.0
    return math.degrees(math.acos(max(-1.0, min(1.0, c))))


def trans_err_pct(t_est, t_true):
    t_true = np.asarray(t_true, dtype=np.float64)
    return float(np.linalg.norm(np.asarray(t_est, dtype=np.float64).ravel() - t_true) / np.linalg.norm(t_true) * 100.0)


def centroid(c):
    return (sum(p[0] for p in c) / 4.0, sum(p[1] for p in c) / 4.0)


def opencv_poses(image_path, length, k, d, detector):
    """[{"id", "corners", "rvec", "tvec"}] from OpenCV's detector + IPPE_SQUARE."""
    img = cv2.imread(image_path, cv2.IMREAD_GRAYSCALE)
    if img is None:
        sys.exit(f"{image_path}: cannot read")
    corners, ids, _ = detector.detectMarkers(img)
    out = []
    if ids is None:
        return out
    obj = object_points(length)
    for c, i in zip(corners, ids.ravel()):
        c = c.reshape(4, 2).astype(np.float64)
        ok, rvec, tvec = cv2.solvePnP(obj, c, k, d, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        m = {"id": int(i), "corners": c.tolist()}
        if ok:
            m["rvec"], m["tvec"] = rvec.ravel().tolist(), tvec.ravel().tolist()
        out.append(m)
    return out


def match(truth_markers, found):
    """{truth index: found marker} by id and centroid within half the side."""
    res, used = {}, set()
    for ti, t in enumerate(truth_markers):
        if not t.get("visible", True):
            continue
        tc = centroid(t["corners"])
        for fi, m in enumerate(found):
            if fi in used or m["id"] != t["id"] or "rvec" not in m:
                continue
            if math.dist(centroid(m["corners"]), tc) <= 0.5 * t["side_px"]:
                res[ti] = m
                used.add(fi)
                break
    return res


def render_set(binary, out, length, images, seed):
    d = os.path.join(out, f"L{int(round(length * 1000)):03d}mm")
    cmd = [binary, "synth", "--dict", DICT, "--count", str(images), "--markers", "4",
           "--seed", str(seed), "--min-px", "15", "--max-px", "300", "--min-dist", "0.2",
           "--max-dist", "3", "--max-tilt-deg", "70", "--length-m", str(length),
           "--blur", "0.3..1.0", "--noise", "1..3", "-o", d]
    run(cmd)
    return d, cmd


def percentile(v, q):
    if not v:
        return None
    s = sorted(v)
    return s[min(len(s) - 1, int(round(q / 100.0 * (len(s) - 1))))]


def summarise(rows):
    """rows: [(side_px, rot_deg, trans_pct)] → dict of figures."""
    rot = [r[1] for r in rows]
    tr = [r[2] for r in rows]
    n = len(rows)
    return {
        "n": n,
        "rot_median_deg": statistics.median(rot) if rot else None,
        "rot_p95_deg": percentile(rot, 95),
        "trans_median_pct": statistics.median(tr) if tr else None,
        "trans_p95_pct": percentile(tr, 95),
        "flips": sum(1 for r in rot if r > FLIP_DEG),
        "flip_rate": (sum(1 for r in rot if r > FLIP_DEG) / n) if n else None,
    }


def by_bucket(rows):
    out = {"all": summarise(rows)}
    for name, lo, hi in BUCKETS:
        out[name] = summarise([r for r in rows if lo <= r[0] < hi])
    return out


def cmd_eval(a):
    binary = a.markerloc
    if not os.path.exists(binary):
        sys.exit(f"{binary}: not found; run `cargo build --release` first")
    os.makedirs(a.out, exist_ok=True)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, DICT)), params)
    cv2.setNumThreads(1)
    rows = {"both_markerloc": [], "both_opencv": [], "own_markerloc": [], "own_opencv": []}
    visible = {"all": 0, **{b[0]: 0 for b in BUCKETS}}
    found = {"markerloc": 0, "opencv": 0}
    commands = []
    for si, length in enumerate(LENGTHS):
        d, synth_cmd = render_set(binary, a.out, length, a.images, a.seed + si)
        truth = load_jsonl(os.path.join(d, "truth.jsonl"))
        t0 = truth[0]
        cam_path = os.path.join(d, "camera.yml")
        k, dist = write_camera_yaml(cam_path, t0["camera"], t0["width"], t0["height"])
        images = [os.path.join(d, t["image"]) for t in truth]
        pose_cmd = [binary, "pose", "--camera", cam_path, "--dict", DICT, "--length", str(length)] + images
        ours = {os.path.basename(r["image"]): r for r in (json.loads(x) for x in run(pose_cmd).splitlines() if x.strip())}
        commands.append((synth_cmd, pose_cmd[:8] + [os.path.join(d, "scene_*.png")]))
        for t, img in zip(truth, images):
            ml = [m for m in ours[os.path.basename(img)]["markers"] if "rvec" in m]
            cv = opencv_poses(img, length, k, dist, detector)
            mm, mc = match(t["markers"], ml), match(t["markers"], cv)
            found["markerloc"] += len(mm)
            found["opencv"] += len(mc)
            for ti, tm in enumerate(t["markers"]):
                if not tm.get("visible", True):
                    continue
                visible["all"] += 1
                visible[next(b[0] for b in BUCKETS if b[1] <= tm["side_px"] < b[2])] += 1

                def score(m):
                    return (tm["side_px"], rot_err_deg(m["rvec"], tm["rvec"]), trans_err_pct(m["tvec"], tm["tvec"]))
                if ti in mm:
                    rows["own_markerloc"].append(score(mm[ti]))
                if ti in mc:
                    rows["own_opencv"].append(score(mc[ti]))
                if ti in mm and ti in mc:
                    rows["both_markerloc"].append(score(mm[ti]))
                    rows["both_opencv"].append(score(mc[ti]))
    result = {"visible": visible, "matched": found, **{k: by_bucket(v) for k, v in rows.items()}}
    if a.json:
        print(json.dumps(result))
        return
    print(f"visible truth markers {visible['all']} (<30 px {visible['<30']}, 30-60 px {visible['30-60']}, "
          f">60 px {visible['>60']}); posed: markerloc {found['markerloc']}, OpenCV {found['opencv']}")
    print()
    print("| set | estimator | bucket | n | rot median ° | rot p95 ° | trans median % | trans p95 % | flips (rate) |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|")

    def f(v, p=3):
        return "-" if v is None else f"{v:.{p}f}"
    for set_name, keys in (("both", ("both_markerloc", "both_opencv")), ("own", ("own_markerloc", "own_opencv"))):
        for bucket in ["all"] + [b[0] for b in BUCKETS]:
            for key in keys:
                s = result[key][bucket]
                est = "markerloc" if key.endswith("markerloc") else "OpenCV"
                fr = "-" if s["flip_rate"] is None else f"{s['flips']} ({100 * s['flip_rate']:.1f} %)"
                print(f"| {set_name} | {est} | {bucket} | {s['n']} | {f(s['rot_median_deg'])} | {f(s['rot_p95_deg'])} | "
                      f"{f(s['trans_median_pct'])} | {f(s['trans_p95_pct'])} | {fr} |")
    print()
    print("commands:")
    for synth_cmd, pose_cmd in commands:
        print("  " + " ".join(os.path.relpath(x, ROOT) if x.startswith(ROOT) else x for x in synth_cmd))
        print("  " + " ".join(os.path.relpath(x, ROOT) if x.startswith(ROOT) else x for x in pose_cmd))


def cmd_bench(a):
    binary = a.markerloc
    if not os.path.exists(binary):
        sys.exit(f"{binary}: not found; run `cargo build --release` first")
    os.makedirs(a.out, exist_ok=True)
    dump = os.path.join(a.out, "bench_corners.json")
    cmd = [binary, "bench", "pose", "--markers", str(a.markers), "--iters", str(a.iters), "--dump", dump]
    ours = json.loads(run(cmd).strip().splitlines()[-1])
    with open(dump) as fh:
        doc = json.load(fh)
    cam = doc["camera"]
    k = np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]], dtype=np.float64)
    dist = np.array(cam["dist"], dtype=np.float64)
    obj = object_points(doc["length"])
    corners = [np.array(m["corners"], dtype=np.float64) for m in doc["markers"]]
    cv2.setNumThreads(1)
    flag = cv2.SOLVEPNP_IPPE_SQUARE
    solve = cv2.solvePnP
    for c in corners:  # warm-up
        solve(obj, c, k, dist, flags=flag)
    times, cpu, empty = [], [], []
    for _ in range(a.iters):
        c0 = time.thread_time()
        t = time.perf_counter()
        for c in corners:
            solve(obj, c, k, dist, flags=flag)
        times.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.thread_time() - c0) * 1e3)
        t = time.perf_counter()
        for c in corners:
            pass
        empty.append((time.perf_counter() - t) * 1e3)
    flips = 0
    for c, m in zip(corners, doc["markers"]):
        ok, rvec, _ = solve(obj, c, k, dist, flags=flag)
        flips += ok and rot_err_deg(rvec, m["rvec"]) > FLIP_DEG
    med, med_cpu = statistics.median(times), statistics.median(cpu)
    cv = {"markers": len(corners), "iters": a.iters, "median_ms": round(med, 3), "min_ms": round(min(times), 3),
          "per_pose_us": round(med * 1e3 / len(corners), 3), "median_cpu_ms": round(med_cpu, 3),
          "per_pose_cpu_us": round(med_cpu * 1e3 / len(corners), 3), "flips": int(flips),
          "python_loop_ms": round(statistics.median(empty), 3)}
    print(json.dumps({"markerloc": ours, "opencv": cv,
                      "ratio_opencv_over_markerloc": round(med / ours["median_ms"], 2),
                      "ratio_min": round(min(times) / ours["min_ms"], 2),
                      "ratio_cpu": round(med_cpu / ours["median_cpu_ms"], 2)}))
    print("command: " + " ".join(os.path.relpath(x, ROOT) if x.startswith(ROOT) else x for x in cmd), file=sys.stderr)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    e = sub.add_parser("eval", help="accuracy on rendered scenes")
    e.add_argument("--images", type=int, default=40, help="images per set (3 sets, 4 markers each)")
    e.add_argument("--seed", type=int, default=11)
    e.add_argument("--json", action="store_true")
    b = sub.add_parser("bench", help="time markerloc's pose vs OpenCV's solvePnP on the same corners")
    b.add_argument("--markers", type=int, default=1000)
    b.add_argument("--iters", type=int, default=50)
    for p in (e, b):
        p.add_argument("--out", default="/tmp/markerloc_pose_eval")
        p.add_argument("--markerloc", default=DEFAULT_BIN, help="markerloc binary (release build)")
    a = ap.parse_args()
    (cmd_eval if a.cmd == "eval" else cmd_bench)(a)


if __name__ == "__main__":
    main()
