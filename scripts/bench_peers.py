#!/usr/bin/env python3
"""markerloc against every peer detector on the same images, in one run: recall, small markers,
false detections, corner RMS and single-thread time, with the ratio to OpenCV.

    python3 scripts/bench_peers.py [--bin target/release/markerloc] [--iters 5] [--no-4k]
                                   [--shared ../shared] [--work /tmp/markerloc-peers-sets]
                                   [--json-out FILE] [--only DET,DET] [--sets SET,SET]

--only runs only the named detectors (markerloc and opencv always run: the ratio is to OpenCV);
--sets only the named sets: t36-640, t36-1280, t36-4k, 4x4-640, 4x4-1280, photos, free.

Detectors (each with one thread where the library allows it; RAYON_NUM_THREADS=1 and
OMP_NUM_THREADS=1 are set before any import, for the Rust and OpenMP ones):
  markerloc            the CLI given by --bin, default options
  opencv, opencv-subpix cv2.aruco.ArucoDetector (OpenCV 5.1), default DetectorParameters and with
                       CORNER_REFINE_SUBPIX, cv2.setNumThreads(1)
  apriltag3-d1, -d2    pupil_apriltags.Detector (the AprilTag 3 C library), nthreads=1,
                       quad_decimate 1 and 2                                    (tag36h11 only)
  napa-16, napa-32     napa_vision.NapaDetector, min_tag_px 16 and its default 32 (tag36h11 only)
  locus                locus.Detector(threads=1), "standard" profile, the set's family
                       (locus-tag knows tag36h11 and ArUco DICT_4X4_50)
  rapidtag, rapidtag-subpix  rapidtag.detect_markers, default parameters (no corner refinement,
                       as OpenCV's default) and CORNER_REFINE_SUBPIX
  kornia               kornia_rs.apriltag.AprilTagDecoder, default DecodeTagsConfig (tag36h11 only)

Images: rendered with `markerloc synth` into --work (fixed seeds, so every run sees the same
pixels): tag36h11 sets (DICT_APRILTAG_36h11, so the AprilTag-only detectors take part) at 640x480,
1280x720 and 3840x2160, ArUco DICT_4X4_50 sets at 640x480 and 1280x720, and one marker-free
cluttered set scored for both dictionaries (false detections only); plus the real AprilTag
photos in SHARED/data/apriltag_test_data, whose truth is the AprilTag reference detector's output
in its regression test (other settings than apriltag3-d1's here, which does not reproduce all of it).

Scoring is scripts/eval_detect.py's `evaluate` (same id, centroid within max(side/2, 4 px)), with
size classes < 20, 20-40 and >= 40 px. Corner conventions differ between libraries: every
detection's corners are first put in the order (cyclic shift, either winding) that best fits the
truth marker of the same id with the nearest centroid, and the AprilTag-lineage libraries
(apriltag3, locus, kornia), which put the centre of the top-left pixel at (0.5, 0.5), are moved by
-0.5 px into OpenCV's convention (centre of the top-left pixel = (0, 0)); the real photos' truth
likewise. The mean corner offset left after that is in the JSON ("mean_offset_px"): a residual
near ±0.5 would mean a convention was wrongly assumed. "false" counts detections that match no
truth marker: wrong ids, detections elsewhere, and any detection on the marker-free images.

Timing: every image is decoded to grey once, beforehand. The Python detectors run image by image,
each in turn on the same image (so load changes hit all of them alike): one untimed call (whose
result is scored), then --iters timed calls; per call the wall time (perf_counter) and the
process CPU time (process_time, which counts every thread, so a library that spreads work over
threads is not flattered) are taken; a detector's figure is the median over images of each
image's median. markerloc is timed by its own `markerloc bench detect --iters K` (one warm-up, K
timed runs per image on the decoded grey image, so PNG/JPEG decoding is excluded; the thread's CPU
time and wall time, "median_cpu_ms" / "median_ms"), run on the set just before the Python
detectors; its detections come from `markerloc detect` on the same files. The "vs OpenCV" column
is OpenCV default's median CPU time divided by the detector's (> 1: faster than OpenCV). On a
busy machine compare the ratios and CPU times, not absolute wall times.
"""
import os

os.environ.setdefault("RAYON_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import re  # noqa: E402
import statistics  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import cv2  # noqa: E402
import numpy as np  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from eval_detect import centroid, corner_errors, evaluate, fmt, load_jsonl  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
T36, A44 = "DICT_APRILTAG_36h11", "DICT_4X4_50"
SIZE_CLASSES = [("<20", 0, 20), ("20-40", 20, 40), (">=40", 40, float("inf"))]
SYNTH_COMMON = ["--clutter", "0.3..0.8", "--blur", "0..1.2", "--noise", "0..3", "--light", "0..0.5"]
# name, dictionary, size, images, markers per image, min px, max px. Small markers are over-drawn
# (min 10 px) so that the < 20 px class has enough members to be told apart.
SETS = [
    ("t36 640x480", T36, "640x480", 16, 8, 10, 160),
    ("t36 1280x720", T36, "1280x720", 10, 10, 10, 300),
    ("t36 3840x2160", T36, "3840x2160", 3, 12, 14, 700),
    ("4x4 640x480", A44, "640x480", 16, 8, 10, 160),
    ("4x4 1280x720", A44, "1280x720", 10, 10, 10, 300),
]
FREE_SET = ("marker-free 1280x720", "1280x720", 8)
# --sets names: one per entry of SETS, then the real photos and the marker-free set.
SET_KEYS = ["t36-640", "t36-1280", "t36-4k", "4x4-640", "4x4-1280", "photos", "free"]


def synth(bin_, out, dictionary, size, count, markers, min_px, max_px, seed):
    args = [bin_, "synth", "--dict", dictionary, "--size", size, "--count", str(count), "--seed", str(seed),
            "-o", out] + SYNTH_COMMON
    if markers:
        args += ["--markers", str(markers), "--min-px", str(min_px), "--max-px", str(max_px)]
    else:
        args += ["--no-markers"]
    subprocess.run(args, check=True, capture_output=True)
    truth = load_jsonl(os.path.join(out, "truth.jsonl"))
    for t in truth:
        t["image"] = os.path.join(out, t["image"])
    return truth


def real_photo_truth(shared):
    """The AprilTag test photos' truth files (`id, (x y), ...`, AprilTag's pixel convention)."""
    d = os.path.join(shared, "data", "apriltag_test_data")
    spec = json.load(open(os.path.join(d, "detect_spec.json")))
    truth = []
    for name in spec["images"]:
        markers = []
        with open(os.path.join(d, os.path.splitext(name)[0] + ".txt")) as fh:
            for line in fh:
                nums = [float(v) for v in re.findall(r"-?\d+(?:\.\d+)?", line)]
                if len(nums) != 9:
                    continue
                c = [[nums[1 + 2 * k] - 0.5, nums[2 + 2 * k] - 0.5] for k in range(4)]
                side = sum(math.dist(c[k], c[(k + 1) % 4]) for k in range(4)) / 4
                markers.append({"id": int(nums[0]), "corners": c, "side_px": side, "visible": True})
        truth.append({"image": os.path.join(d, name), "markers": markers})
    return truth


# --- detectors: each factory(dictionary) returns fn(gray) -> [(id, 4x2 corners)] or None -----------

def opencv_factory(subpix):
    def make(dictionary):
        p = cv2.aruco.DetectorParameters()
        if subpix:
            p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        det = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, dictionary)), p)

        def run(g):
            corners, ids, _ = det.detectMarkers(g)
            return [] if ids is None else [(int(i), c.reshape(4, 2)) for c, i in zip(corners, ids.ravel())]
        return run
    return make


def apriltag3_factory(decimate):
    def make(dictionary):
        if dictionary != T36:
            return None
        import pupil_apriltags
        det = pupil_apriltags.Detector(families="tag36h11", nthreads=1, quad_decimate=float(decimate))
        return lambda g: [(r.tag_id, r.corners - 0.5) for r in det.detect(g)]
    return make


def napa_factory(min_tag_px):
    def make(dictionary):
        if dictionary != T36:
            return None
        import napa_vision
        det = napa_vision.NapaDetector(family="tag36h11", min_tag_px=min_tag_px)
        return lambda g: [(r.tag_id, np.asarray(r.corners)) for r in det.detect(g)]
    return make


def locus_factory(dictionary):
    import locus
    fam = {T36: "AprilTag36h11", A44: "ArUco4x4_50"}.get(dictionary)
    if fam is None:
        return None
    det = locus.Detector(threads=1, families=[getattr(locus.TagFamily, fam)])

    def run(g):
        r = det.detect(g)
        return [(int(i), np.asarray(c) - 0.5) for i, c in zip(r.ids, r.corners)]
    return run


def rapidtag_factory(subpix):
    def make(dictionary):
        import rapidtag
        p = rapidtag.DetectorParameters()
        if subpix:
            p.corner_refinement_method = rapidtag.CORNER_REFINE_SUBPIX

        def run(g):
            corners, ids = rapidtag.detect_markers(g, dictionary, p)
            return [(int(i), np.asarray(c)) for c, i in zip(corners, ids)]
        return run
    return make


def kornia_factory(dictionary):
    if dictionary != T36:
        return None
    import kornia_rs
    import kornia_rs.apriltag as ka
    decoders = {}

    def run(g):
        key = g.shape
        if key not in decoders:  # the decoder is bound to one image size
            cfg = ka.DecodeTagsConfig([ka.TagFamilyKind("tag36_h11")])
            decoders[key] = ka.AprilTagDecoder(cfg, kornia_rs.image.ImageSize(width=g.shape[1], height=g.shape[0]))
        return [(r.id, np.asarray(r.quad.corners) - 0.5) for r in decoders[key].decode(g[:, :, None])]
    return run


PEERS = [
    ("opencv", opencv_factory(False)),
    ("opencv-subpix", opencv_factory(True)),
    ("apriltag3-d1", apriltag3_factory(1)),
    ("apriltag3-d2", apriltag3_factory(2)),
    ("napa-16", napa_factory(16)),
    ("napa-32", napa_factory(32)),
    ("locus", locus_factory),
    ("rapidtag", rapidtag_factory(False)),
    ("rapidtag-subpix", rapidtag_factory(True)),
    ("kornia", kornia_factory),
]
ORDERINGS = [[(s + k) % 4 for k in range(4)] for s in range(4)] + [[(s - k) % 4 for k in range(4)] for s in range(4)]


def in_truth_order(markers, truth_markers):
    """Reorder each detection's corners (cyclic shift, either winding) to best fit the same-id truth
    marker nearest by centroid: libraries number corners differently, and that is not an error."""
    out = []
    for m in markers:
        same = [t for t in truth_markers if t["id"] == m["id"]]
        c = m["corners"]
        if same:
            mc = centroid(c)
            g = min(same, key=lambda t: math.dist(centroid(t["corners"]), mc))["corners"]
            c = min(([c[k] for k in o] for o in ORDERINGS), key=lambda cc: sum(corner_errors(cc, g)))
        out.append({"id": m["id"], "corners": c})
    return out


def time_calls(fn, gray, iters):
    first = fn(gray)
    wall, cpu = [], []
    for _ in range(iters):
        c, t = time.process_time(), time.perf_counter()
        fn(gray)
        wall.append((time.perf_counter() - t) * 1e3)
        cpu.append((time.process_time() - c) * 1e3)
    return first, statistics.median(wall), statistics.median(cpu)


def run_markerloc(bin_, dictionary, paths, iters):
    det = subprocess.run([bin_, "detect", "--dict", dictionary] + paths, check=True, capture_output=True, text=True)
    dets = {os.path.abspath(j["image"]): j for j in map(json.loads, det.stdout.splitlines())}
    bench = subprocess.run([bin_, "bench", "detect", "--dict", dictionary, "--iters", str(iters)] + paths,
                           check=True, capture_output=True, text=True)
    times = {}
    for line in bench.stdout.splitlines():
        j = json.loads(line)
        if "image" in j:
            times[os.path.abspath(j["image"])] = (j["median_ms"], j["median_cpu_ms"])
    rows, wall, cpu = [], [], []
    for p in paths:
        d = dets[os.path.abspath(p)]
        rows.append({"image": p, "markers": [{"id": m["id"], "corners": m["corners"]} for m in d["markers"]]})
        w, c = times[os.path.abspath(p)]
        wall.append(w)
        cpu.append(c)
    return rows, wall, cpu


_LIVE = {}


def detector(name, factory, dictionary):
    """One instance per (detector, dictionary) for the whole run: pupil_apriltags' Detector
    crashes when it is freed (its __del__ segfaults), so none is ever let go before exit."""
    key = (name, dictionary)
    if key not in _LIVE:
        _LIVE[key] = factory(dictionary)
    return _LIVE[key]


def bench_set(name, dictionary, truth, bin_, iters, log, only=None):
    paths = [t["image"] for t in truth]
    grays = [cv2.imread(p, cv2.IMREAD_GRAYSCALE) for p in paths]
    if any(g is None for g in grays):
        sys.exit(f"{name}: unreadable image")
    results = {}
    rows, wall, cpu = run_markerloc(bin_, dictionary, paths, iters)
    results["markerloc"] = {"dets": rows, "wall": wall, "cpu": cpu}
    peers = [(n, detector(n, f, dictionary)) for n, f in PEERS if only is None or n in only or n == "opencv"]
    peers = [(n, fn) for n, fn in peers if fn is not None]
    for n, _ in peers:
        results[n] = {"dets": [], "wall": [], "cpu": []}
    for p, g in zip(paths, grays):
        for n, fn in peers:
            found, w, c = time_calls(fn, g, iters)
            r = results[n]
            r["dets"].append({"image": p, "markers": [{"id": int(i), "corners": np.asarray(cc, float).tolist()}
                                                      for i, cc in found]})
            r["wall"].append(w)
            r["cpu"].append(c)
    by_image = {os.path.basename(t["image"]): t["markers"] for t in truth}
    out = {}
    for n, r in results.items():
        dets = [{"image": d["image"], "markers": in_truth_order(d["markers"], by_image[os.path.basename(d["image"])])}
                for d in r["dets"]]
        s = evaluate(truth, dets, buckets=SIZE_CLASSES)
        out[n] = {"recall": s["recall"], "matched": s["matched"], "gt": s["gt"],
                  "recall_by_side": s["recall_by_side"], "side_gt": s["bucket_gt"], "side_hit": s["bucket_hit"],
                  "false": s["wrong_id"] + s["spurious"] + s["fp_free"], "wrong_id": s["wrong_id"],
                  "corner_rms_px": s["corner_rms_px"], "mean_offset_px": s["mean_offset_px"],
                  "median_wall_ms": statistics.median(r["wall"]), "median_cpu_ms": statistics.median(r["cpu"])}
    cv_cpu = out["opencv"]["median_cpu_ms"]
    for v in out.values():
        v["opencv_cpu_ratio"] = cv_cpu / v["median_cpu_ms"] if v["median_cpu_ms"] > 0 else None
    log(f"  {name}: {len(paths)} images, {len(out)} detectors")
    return out


def table(name, res, free=False):
    lines = [f"**{name}**" + ("" if free else f" ({next(iter(res.values()))['gt']} markers, "
                                              f"{next(iter(res.values()))['side_gt']['<20']} under 20 px)"),
             "", "| detector | recall | < 20 px | false | corner RMS px | CPU ms | wall ms | vs OpenCV |",
             "|---|---|---|---|---|---|---|---|"]
    for n, v in res.items():
        rec = "-" if free else f"{fmt(v['recall'])}"
        small = "-" if free else fmt(v["recall_by_side"]["<20"])
        ratio = f"{v['opencv_cpu_ratio']:.2f}x" if v["opencv_cpu_ratio"] else "-"
        lines.append(f"| {n} | {rec} | {small} | {v['false']} | {fmt(v['corner_rms_px'])} | "
                     f"{v['median_cpu_ms']:.2f} | {v['median_wall_ms']:.2f} | {ratio} |")
    return "\n".join(lines)


def summary(sets):
    """One row per detector over all sets: recall (< 20 px) · corner RMS · CPU ms (OpenCV ÷ it)."""
    names = [n for n in sets if sets[n] and next(iter(sets[n].values()))["gt"]]
    dets = list(dict.fromkeys(d for n in sets for d in sets[n]))
    lines = ["| detector | " + " | ".join(names) + " | false (all sets) |", "|---" * (len(names) + 2) + "|"]
    for d in dets:
        cells = []
        for n in names:
            v = sets[n].get(d)
            if v is None:
                cells.append("-")
                continue
            ratio = f"{v['opencv_cpu_ratio']:.1f}x" if v["opencv_cpu_ratio"] else "-"
            cells.append(f"{fmt(v['recall'])} ({fmt(v['recall_by_side']['<20'], 2)}) · {fmt(v['corner_rms_px'], 2)} px"
                         f" · {v['median_cpu_ms']:.3g} ms ({ratio})")
        false = sum(sets[n][d]["false"] for n in sets if d in sets[n])
        lines.append(f"| {d} | " + " | ".join(cells) + f" | {false} |")
    return "\n".join(lines)


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.path.join(ROOT, "target/release/markerloc"))
    ap.add_argument("--iters", type=int, default=5, help="timed calls per image and detector")
    ap.add_argument("--no-4k", action="store_true", help="skip the 3840x2160 set")
    ap.add_argument("--shared", default=os.path.join(ROOT, "../shared"))
    ap.add_argument("--work", default="/tmp/markerloc-peers-sets", help="where the rendered sets go")
    ap.add_argument("--json-out", help="also write the JSON here")
    ap.add_argument("--summary-of", metavar="JSON", help="only print the summary table of a saved --json-out")
    ap.add_argument("--only", help="comma-separated detectors to run (markerloc and opencv always run)")
    ap.add_argument("--sets", help="comma-separated sets: " + ", ".join(SET_KEYS))
    a = ap.parse_args()
    only = set(a.only.split(",")) if a.only else None
    if only and only - {n for n, _ in PEERS} - {"markerloc"}:
        sys.exit(f"--only: unknown detector(s) {sorted(only - {n for n, _ in PEERS} - {'markerloc'})}")
    sets = set(a.sets.split(",")) if a.sets else set(SET_KEYS)
    if sets - set(SET_KEYS):
        sys.exit(f"--sets: unknown set(s) {sorted(sets - set(SET_KEYS))}; known: {', '.join(SET_KEYS)}")
    if a.summary_of:
        print(summary(json.load(open(a.summary_of))["sets"]))
        return
    cv2.setNumThreads(1)
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    t0 = time.time()
    report = {"date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()), "opencv": cv2.__version__,
              "iters": a.iters, "cpus": os.cpu_count(), "load": os.getloadavg()[0], "sets": {}}
    tables = []
    for k, (name, dictionary, size, count, markers, lo, hi) in enumerate(SETS):
        if (a.no_4k and size == "3840x2160") or SET_KEYS[k] not in sets:
            continue
        truth = synth(a.bin, os.path.join(a.work, name.replace(" ", "_")), dictionary, size, count, markers, lo, hi,
                      1601 + k)
        report["sets"][name] = bench_set(name, dictionary, truth, a.bin, a.iters, log, only)
        tables.append(table(name, report["sets"][name]))
    if "photos" in sets:
        real = real_photo_truth(a.shared)
        name = "real AprilTag photos"
        report["sets"][name] = bench_set(name, T36, real, a.bin, a.iters, log, only)
        tables.append(table(name + " (truth: AprilTag 3's own output)", report["sets"][name]))
    if "free" in sets:
        fname, fsize, fcount = FREE_SET
        free = synth(a.bin, os.path.join(a.work, "free"), A44, fsize, fcount, 0, 0, 0, 1699)
        for dictionary, tag in ((T36, "tag36h11"), (A44, "4x4")):
            n = f"{fname}, {tag}"
            report["sets"][n] = bench_set(n, dictionary, free, a.bin, a.iters, log, only)
            tables.append(table(n + f" ({fcount} images, false detections only)", report["sets"][n], free=True))
    report["seconds"] = round(time.time() - t0, 1)
    print("\n\n".join([summary(report["sets"])] + tables))
    print()
    print(json.dumps(report))
    if a.json_out:
        with open(a.json_out, "w") as fh:
            json.dump(report, fh, indent=1)
    log(f"done in {report['seconds']} s")
    sys.stdout.flush()
    os._exit(0)  # skip interpreter teardown, where pupil_apriltags' Detector.__del__ segfaults


if __name__ == "__main__":
    main()
