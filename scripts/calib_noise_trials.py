#!/usr/bin/env python3
"""Calibration accuracy of markerloc vs OpenCV over many sensor-noise draws on the SAME views.

  calib_noise_trials.py CLEAN_DIR --noise 2 --trials 20 [--markerloc BIN] [--seed 0]

CLEAN_DIR comes from `markerloc synth-board ... --noise 0` (blur allowed). Each trial adds fresh
Gaussian noise (sigma grey levels, then 8-bit rounding, as the renderer does) to every view,
runs both full pipelines (detection + calibration, via calib_vs_truth.py's scoring) and records
fx %, principal-point error and dist_rms_px. One noise draw is one sample of a wide distribution
— on a strongly distorted camera dist_rms_px (dominated by the image corners, where the views put
few points) varies by a factor of 5 between draws — so comparing the two tools on one draw says
little; this prints each trial and the median / quartiles per tool and metric, and how often
markerloc is the better of the two.
"""
import argparse, json, os, shutil, subprocess, sys, tempfile
import cv2
import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--noise", type=float, default=2.0)
    ap.add_argument("--trials", type=int, default=20)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--markerloc", default=os.path.join(HERE, "..", "target", "release", "markerloc"))
    a = ap.parse_args()
    truth = json.load(open(os.path.join(a.dir, "truth.json")))
    rng = np.random.default_rng(a.seed)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        shutil.copy(os.path.join(a.dir, "truth.json"), tmp)
        clean = {v["image"]: cv2.imread(os.path.join(a.dir, v["image"]), cv2.IMREAD_GRAYSCALE).astype(float)
                 for v in truth["views"]}
        for t in range(a.trials):
            for name, img in clean.items():
                noisy = np.clip(np.rint(img + rng.normal(0, a.noise, img.shape)), 0, 255).astype(np.uint8)
                cv2.imwrite(os.path.join(tmp, name), noisy)
            out = subprocess.run([sys.executable, os.path.join(HERE, "calib_vs_truth.py"), tmp, "--markerloc", a.markerloc],
                                 capture_output=True, text=True, check=True).stdout
            r = {}
            for line in out.splitlines():
                j = json.loads(line)
                r[j["tool"]] = {"fx_pct": j["fx_err_pct"], "pp_px": float(np.hypot(j["cx_err_px"], j["cy_err_px"])),
                                "dist_rms_px": j["dist_rms_px"], "dist_rms_covered_px": j["dist_rms_covered_px"]}
            rows.append(r)
            print(json.dumps({"trial": t, **r}), flush=True)
    summary = {"dir": a.dir, "trials": len(rows)}
    for m in ("fx_pct", "pp_px", "dist_rms_px", "dist_rms_covered_px"):
        for tool in ("markerloc", "opencv"):
            v = np.array([r[tool][m] for r in rows])
            summary[f"{tool}.{m}.q25_50_75"] = np.round(np.percentile(v, [25, 50, 75]), 4).tolist()
        summary[f"markerloc_better.{m}"] = float(np.mean([r["markerloc"][m] < r["opencv"][m] for r in rows]))
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
