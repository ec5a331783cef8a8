#!/usr/bin/env python3
"""Recall, corners and single-thread speed of markerloc and OpenCV on large frames, same images.

    python3 scripts/large_frames.py [--bin target/release/markerloc] [--count 3] [--iters 3]
                                    [--work DIR] [--sizes 3840x2160,4000x3000,4608x3456]

Issue 16, item 1: 4K, 12 MP and 16 MP (the Raspberry Pi HQ camera gives 4056x3040, Camera
Module 3 4608x2592). For each size a set is rendered with `markerloc synth` (fixed seeds;
DICT_4X4_50; 8 markers per image from 20 px up to a third of the shorter side; blur, noise,
clutter and light as a camera gives; JPEG 90), detected by `markerloc detect` and by OpenCV 5.1
`ArucoDetector` with default parameters and with CORNER_REFINE_SUBPIX
(`scripts/opencv_detect.py`), and scored against the exact truth by `scripts/eval_detect.py`'s
`evaluate`. Speed: thread CPU time of detection alone on decoded grey images, each image's median
of --iters runs, the two detectors alternating (`scripts/bench_vs_opencv.py`). Prints one JSON line
per size and a Markdown table.
"""
import argparse
import json
import os
import subprocess
import sys

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from eval_detect import evaluate, load_jsonl  # noqa: E402


def run(cmd, out=None):
    with open(out, "w") if out else open(os.devnull, "w") as f:
        subprocess.run(cmd, check=True, stdout=f)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default="target/release/markerloc")
    ap.add_argument("--count", type=int, default=3)
    ap.add_argument("--iters", type=int, default=3)
    ap.add_argument("--work", default="/tmp/markerloc_large_frames")
    ap.add_argument("--sizes", default="3840x2160,4000x3000,4608x3456")
    a = ap.parse_args()
    here = os.path.dirname(os.path.abspath(__file__))
    rows = []
    for k, size in enumerate(a.sizes.split(",")):
        w, h = (int(v) for v in size.split("x"))
        d = os.path.join(a.work, size)
        run([a.bin, "synth", "--count", str(a.count), "--seed", str(4100 + k), "--size", size,
             "--markers", "8", "--min-px", "20", "--max-px", str(min(w, h) // 3),
             "--blur", "0.5..2.0", "--noise", "1..4", "--clutter", "0.3..0.8", "--light", "0..0.5",
             "--jpeg", "90", "-o", d])
        truth_path = os.path.join(d, "truth.jsonl")
        truth = load_jsonl(truth_path)
        images = [os.path.join(d, t["image"]) for t in truth]
        outs = {n: os.path.join(d, f"{n}.jsonl") for n in ("markerloc", "opencv", "opencv_subpix")}
        run([a.bin, "detect", "--dict", "DICT_4X4_50", *images], outs["markerloc"])
        run([sys.executable, os.path.join(here, "opencv_detect.py"), truth_path, "-o", outs["opencv"]])
        run([sys.executable, os.path.join(here, "opencv_detect.py"), truth_path, "--subpix",
             "-o", outs["opencv_subpix"]])
        ev = {n: evaluate(truth, load_jsonl(p)) for n, p in outs.items()}
        bench = subprocess.run([sys.executable, os.path.join(here, "bench_vs_opencv.py"), "--dict", "DICT_4X4_50",
                                "--iters", str(a.iters), "--bin", a.bin, *images],
                               capture_output=True, text=True, check=True)
        summary = json.loads(bench.stdout.strip().splitlines()[-1])
        row = {"size": size, "images": len(images), "markers": ev["markerloc"]["gt"]}
        for n, e in ev.items():
            row[n] = {"recall": e["recall"], "recall_by_side": e["recall_by_side"],
                      "corner_rms_px": e["corner_rms_px"], "false": e["wrong_id"] + e["spurious"]}
        row.update({"markerloc_cpu_ms": summary.get("markerloc_median_cpu_ms"),
                    "opencv_cpu_ms": summary.get("opencv_median_cpu_ms"),
                    "cpu_ratio_of_medians": summary.get("cpu_ratio_of_medians"),
                    "median_cpu_speedup": summary.get("median_cpu_speedup")})
        rows.append(row)
        print(json.dumps(row), flush=True)
    def lt30(e):
        v = e["recall_by_side"].get("<30")
        return "—" if v is None else f"{v:.2f}"

    print("\n| frames | markers | markerloc recall (< 30 px) · corner RMS | OpenCV recall (< 30 px) · RMS (SUBPIX RMS) "
          "| false (markerloc / OpenCV) "
          "| CPU ms markerloc / OpenCV | ratio |")
    print("|---|---:|---|---|---|---|---:|")
    for r in rows:
        m, c, s = r["markerloc"], r["opencv"], r["opencv_subpix"]
        print(f"| {r['images']} × {r['size']} | {r['markers']} | {m['recall']:.3f} ({lt30(m)}) · {m['corner_rms_px']:.3f} px "
              f"| {c['recall']:.3f} ({lt30(c)}) · {c['corner_rms_px']:.3f} px ({s['corner_rms_px']:.3f}) | {m['false']} / {c['false']} "
              f"| {r['markerloc_cpu_ms']} / {r['opencv_cpu_ms']} | {r['cpu_ratio_of_medians']} |")


if __name__ == "__main__":
    main()
