#!/usr/bin/env python3
"""Time markerloc and OpenCV on the same images in the same run, and report the ratio.

    python3 scripts/bench_vs_opencv.py --dict DICT_4X4_50 [--iters 50] [--bin target/release/markerloc] IMAGES...

OpenCV: cv2.aruco.ArucoDetector with default DetectorParameters, cv2.setNumThreads(1), timing of
detectMarkers only on the already-decoded grey image (as `markerloc bench detect` times detection
only). The two are run alternately per image so that machine load affects both alike.
Both wall time and the thread's CPU time are measured (`time.thread_time`, CLOCK_THREAD_CPUTIME_ID;
markerloc's "median_cpu_ms"): on a shared machine wall time includes the time other processes held
the core, CPU time does not. Prints one JSON line per image and a summary line with the median
ratios (OpenCV time / markerloc time, so > 1 means markerloc is faster) and the ratio of the two
detectors' median times over the images.
"""
import argparse
import json
import statistics
import subprocess
import sys
import time

import cv2


def opencv_times(det, gray, iters):
    det.detectMarkers(gray)  # warm-up
    ts, cs = [], []
    for _ in range(iters):
        c = time.thread_time()
        t = time.perf_counter()
        corners, ids, _ = det.detectMarkers(gray)
        ts.append((time.perf_counter() - t) * 1e3)
        cs.append((time.thread_time() - c) * 1e3)
    return statistics.median(ts), statistics.median(cs), 0 if ids is None else len(ids)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--dict", required=True)
    ap.add_argument("--iters", type=int, default=50)
    ap.add_argument("--bin", default="target/release/markerloc")
    ap.add_argument("--subpix", action="store_true", help="OpenCV with CORNER_REFINE_SUBPIX")
    ap.add_argument("images", nargs="+")
    a = ap.parse_args()
    cv2.setNumThreads(1)
    name = a.dict.upper()
    if not name.startswith("DICT_"):
        name = "DICT_" + name
    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))
    p = cv2.aruco.DetectorParameters()
    if a.subpix:
        p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    det = cv2.aruco.ArucoDetector(d, p)
    ratios, cpu_ratios = [], []
    times = {"ml": [], "cv": [], "ml_cpu": [], "cv_cpu": []}
    for img in a.images:
        gray = cv2.imread(img, cv2.IMREAD_GRAYSCALE)
        if gray is None:
            print(json.dumps({"image": img, "error": "unreadable"}))
            continue
        cv_med, cv_cpu, cv_n = opencv_times(det, gray, a.iters)
        out = subprocess.run([a.bin, "bench", "detect", "--dict", a.dict, "--iters", str(a.iters), img],
                             capture_output=True, text=True, check=True)
        ml = json.loads(out.stdout.strip().splitlines()[-1])
        cv_med2, cv_cpu2, _ = opencv_times(det, gray, a.iters)  # again after, to bracket load changes
        cv_med, cv_cpu = min(cv_med, cv_med2), min(cv_cpu, cv_cpu2)
        ratio = cv_med / ml["median_ms"] if ml["median_ms"] > 0 else float("inf")
        ratios.append(ratio)
        times["ml"].append(ml["median_ms"])
        times["cv"].append(cv_med)
        row = {"image": img, "width": gray.shape[1], "height": gray.shape[0],
               "markerloc_ms": ml["median_ms"], "opencv_ms": round(cv_med, 3),
               "markerloc_markers": ml["markers"], "opencv_markers": cv_n,
               "speedup": round(ratio, 2)}
        if "median_cpu_ms" in ml:
            cr = cv_cpu / ml["median_cpu_ms"] if ml["median_cpu_ms"] > 0 else float("inf")
            cpu_ratios.append(cr)
            times["ml_cpu"].append(ml["median_cpu_ms"])
            times["cv_cpu"].append(cv_cpu)
            row.update({"markerloc_cpu_ms": ml["median_cpu_ms"], "opencv_cpu_ms": round(cv_cpu, 3),
                        "cpu_speedup": round(cr, 2)})
        print(json.dumps(row), flush=True)
    if ratios:
        summary = {"summary": True, "images": len(ratios), "median_speedup": round(statistics.median(ratios), 2),
                   "min_speedup": round(min(ratios), 2)}
        # Also the ratio of the two medians over the images (each image's time is its median).
        med = {k: statistics.median(v) for k, v in times.items() if v}
        summary.update({"markerloc_median_ms": round(med["ml"], 3), "opencv_median_ms": round(med["cv"], 3),
                        "ratio_of_medians": round(med["cv"] / med["ml"], 2)})
        if cpu_ratios:
            summary.update({"median_cpu_speedup": round(statistics.median(cpu_ratios), 2),
                            "min_cpu_speedup": round(min(cpu_ratios), 2),
                            "markerloc_median_cpu_ms": round(med["ml_cpu"], 3),
                            "opencv_median_cpu_ms": round(med["cv_cpu"], 3),
                            "cpu_ratio_of_medians": round(med["cv_cpu"] / med["ml_cpu"], 2)})
        print(json.dumps(summary))


if __name__ == "__main__":
    sys.exit(main())
