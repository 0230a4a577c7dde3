#!/usr/bin/env python3
"""PnP + RANSAC side by side: lifemap vs PoseLib, pycolmap (COLMAP) and OpenCV on identical problems.

Problems are built the way ../shared/ANCHORS.md (PnP section) and lifemap's own generator
(`src/estimation/bench.rs::generate_pnp_problems`) describe them:

* pinhole 640x480, fx = fy = 500, cx = 319.5, cy = 239.5, no distortion;
* a random pose T_world<-camera: rotation axis ~ normalised N(0, I), angle ~ U[0, pi),
  centre ~ U[-10, 10]^3;
* each correspondence: a pixel ~ U over the sensor [-0.5, w-0.5) x [-0.5, h-0.5), a depth
  ~ U[2, 20] m, back-projected to the world point; inliers get N(0, 1 px) pixel noise, outliers
  (a fraction at random positions in the list) get a fresh uniform random pixel instead;
* threshold 4 px for every library.

Success (ANCHORS.md): rotation error < 1 deg AND camera-centre error < 10 cm against the ground
truth (which stays in this script, it is not written to the problem file).

Timing: lifemap reports its own in-process time (`us`, around `estimate_absolute_pose` only). The
Python libraries are timed with perf_counter_ns around the library call only; the numpy arrays,
camera objects and option objects are built before the clock starts. One warm-up call per library
precedes the measurements. OpenCV is forced to one thread (cv2.setNumThreads(1)); PoseLib is
single-threaded; pycolmap's RANSAC runs with num_threads = 1 (its default) and OMP / Ceres are
limited through the environment variables set below. With --rounds R (default 3) the libraries run
R times in alternation and every problem keeps its fastest time, so a burst of load from other
processes inflates one round of one library rather than the comparison.

Usage (see README.md):  python pnp_sidebyside.py --lifemap ../../target/release/lifemap [--per-cell 100]
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

# Single-threaded everywhere the library allows it (must precede the imports).
for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(var, "1")

import numpy as np  # noqa: E402

W, H = 640, 480
FX = FY = 500.0
CX, CY = 319.5, 239.5
THRESHOLD = 4.0
NS = (100, 500, 1000)
OUTLIERS = (0.0, 0.5, 0.8)


# ----------------------------------------------------------------------------- problems
def so3_exp(w):
    th = np.linalg.norm(w)
    if th < 1e-12:
        return np.eye(3)
    k = w / th
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(th) * kx + (1 - math.cos(th)) * kx @ kx


def make_problem(rng, n, outlier_ratio, noise_px=1.0):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    r_wc = so3_exp(axis * rng.uniform(0.0, math.pi))
    c = rng.uniform(-10.0, 10.0, size=3)
    n_out = int(round(outlier_ratio * n))
    is_out = np.zeros(n, dtype=bool)
    is_out[:n_out] = True
    rng.shuffle(is_out)
    uv = np.column_stack([rng.uniform(-0.5, W - 0.5, n), rng.uniform(-0.5, H - 0.5, n)])
    depth = rng.uniform(2.0, 20.0, n)
    pc = np.column_stack([(uv[:, 0] - CX) / FX * depth, (uv[:, 1] - CY) / FY * depth, depth])
    pw = pc @ r_wc.T + c
    pix = uv + noise_px * rng.normal(size=(n, 2))
    k = int(is_out.sum())
    pix[is_out] = np.column_stack([rng.uniform(-0.5, W - 0.5, k), rng.uniform(-0.5, H - 0.5, k)])
    return {
        "n": n,
        "outliers": outlier_ratio,
        "points": np.ascontiguousarray(pw, dtype=np.float64),
        "pixels": np.ascontiguousarray(pix, dtype=np.float64),
        "R_wc": r_wc,
        "c": c,
        "is_outlier": is_out,
    }


def make_problems(per_cell, seed):
    probs = []
    for n in NS:
        for o in OUTLIERS:
            rng = np.random.default_rng([seed, n, int(round(o * 100))])
            probs += [make_problem(rng, n, o) for _ in range(per_cell)]
    return probs


def write_problem_file(probs, path):
    doc = {
        "camera": {"fx": FX, "fy": FY, "cx": CX, "cy": CY, "width": W, "height": H},
        "threshold_px": THRESHOLD,
        "problems": [
            {"points": p["points"].tolist(), "pixels": p["pixels"].tolist()} for p in probs
        ],
    }
    with open(path, "w") as f:
        json.dump(doc, f)  # repr floats: the file round-trips the float64 values exactly


# ----------------------------------------------------------------------------- errors
def quat_to_R(q):  # ROS order [qx, qy, qz, qw]
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def pose_errors(prob, r_wc, c):
    """Rotation error (deg) and centre error (m) of an estimated T_world<-camera."""
    if r_wc is None:
        return 180.0, math.inf
    d = r_wc.T @ prob["R_wc"]
    ang = math.degrees(math.acos(max(-1.0, min(1.0, (np.trace(d) - 1) / 2))))
    return ang, float(np.linalg.norm(c - prob["c"]))


def from_cam_from_world(r_cw, t_cw):
    r_cw = np.asarray(r_cw, dtype=np.float64)
    t_cw = np.asarray(t_cw, dtype=np.float64).reshape(3)
    return r_cw.T, -r_cw.T @ t_cw


# ----------------------------------------------------------------------------- runners
def run_lifemap(binary, problem_file, probs):
    out = subprocess.run([binary, "bench", "pnp", "--problems", problem_file],
                         check=True, capture_output=True, text=True).stdout
    lines = [json.loads(l) for l in out.splitlines() if l.strip().startswith("{")]
    assert len(lines) == len(probs), (len(lines), len(probs))
    res = []
    for p, l in zip(probs, lines):
        if l["pose"] is None:
            res.append((l["us"], None, None, 0))
        else:
            res.append((l["us"], quat_to_R(l["pose"]["orientation"]),
                        np.array(l["pose"]["position"]), len(l["inliers"])))
    return res


def run_poselib(probs, ransac_opt):
    import poselib
    cam = poselib.Camera("PINHOLE", [FX, FY, CX, CY], W, H)
    ropt = dict(ransac_opt, max_reproj_error=THRESHOLD)
    bopt = {}  # PoseLib's default: Cauchy with scale 0.5 * max_reproj_error
    p0 = probs[0]
    poselib.estimate_absolute_pose(p0["pixels"], p0["points"], cam, ropt, bopt)
    res = []
    for p in probs:
        x, X = p["pixels"], p["points"]
        t0 = time.perf_counter_ns()
        pose, info = poselib.estimate_absolute_pose(x, X, cam, ropt, bopt)
        dt = (time.perf_counter_ns() - t0) / 1e3
        r_wc, c = from_cam_from_world(pose.R, pose.t)
        res.append((dt, r_wc, c, int(info["num_inliers"])))
    return res


def run_pycolmap(probs):
    import pycolmap
    cam = pycolmap.Camera(model="PINHOLE", width=W, height=H, params=[FX, FY, CX, CY])
    est = pycolmap.AbsolutePoseEstimationOptions()
    est.ransac.max_error = THRESHOLD
    est.ransac.random_seed = 0
    est.ransac.num_threads = 1
    ref = pycolmap.AbsolutePoseRefinementOptions()
    p0 = probs[0]
    pycolmap.estimate_and_refine_absolute_pose(p0["pixels"], p0["points"], cam, est, ref)
    res = []
    for p in probs:
        x, X = p["pixels"], p["points"]
        t0 = time.perf_counter_ns()
        r = pycolmap.estimate_and_refine_absolute_pose(x, X, cam, est, ref)
        dt = (time.perf_counter_ns() - t0) / 1e3
        if r is None:
            res.append((dt, None, None, 0))
            continue
        cfw = r["cam_from_world"]
        r_wc, c = from_cam_from_world(cfw.rotation.matrix(), cfw.translation)
        res.append((dt, r_wc, c, int(r["num_inliers"])))
    return res


def run_opencv(probs, variant):
    import cv2
    cv2.setNumThreads(1)
    K = np.array([[FX, 0, CX], [0, FY, CY], [0, 0, 1]], dtype=np.float64)
    dist = np.zeros(5)
    if variant == "magsac":
        params = cv2.UsacParams()
        params.sampler = cv2.SAMPLING_UNIFORM
        params.score = cv2.SCORE_METHOD_MAGSAC
        params.loMethod = cv2.LOCAL_OPTIM_SIGMA
        params.threshold = THRESHOLD
        params.confidence = 0.99
        params.maxIterations = 10000
        params.final_polisher = cv2.LSQ_POLISHER if hasattr(cv2, "LSQ_POLISHER") else params.final_polisher

    def call(X, x):
        if variant == "magsac":
            t0 = time.perf_counter_ns()
            ok, _, rvec, tvec, inl = cv2.solvePnPRansac(X, x, K, dist, params=params)
            return (time.perf_counter_ns() - t0) / 1e3, ok, rvec, tvec, inl
        t0 = time.perf_counter_ns()
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            X, x, K, dist, iterationsCount=10000, reprojectionError=THRESHOLD,
            confidence=0.99, flags=cv2.SOLVEPNP_P3P)
        dt = (time.perf_counter_ns() - t0) / 1e3
        if variant == "p3p+lm" and ok and inl is not None and len(inl) >= 4:
            Xi, xi = np.ascontiguousarray(X[inl[:, 0]]), np.ascontiguousarray(x[inl[:, 0]])
            t0 = time.perf_counter_ns()
            rvec, tvec = cv2.solvePnPRefineLM(Xi, xi, K, dist, rvec, tvec)
            dt += (time.perf_counter_ns() - t0) / 1e3
        return dt, ok, rvec, tvec, inl

    call(probs[0]["points"], probs[0]["pixels"])
    res = []
    for p in probs:
        dt, ok, rvec, tvec, inl = call(p["points"], p["pixels"])
        if not ok or rvec is None:
            res.append((dt, None, None, 0))
            continue
        r_cw, _ = cv2.Rodrigues(rvec)
        r_wc, c = from_cam_from_world(r_cw, tvec)
        res.append((dt, r_wc, c, 0 if inl is None else len(inl)))
    return res


# ----------------------------------------------------------------------------- report
def summarise(probs, res):
    cells = {}
    for p, (us, r_wc, c, ninl) in zip(probs, res):
        dr, dc = pose_errors(p, r_wc, c)
        cells.setdefault((p["n"], p["outliers"]), []).append((us, dr, dc))
    out = {}
    for key, rows in cells.items():
        us = np.array([r[0] for r in rows])
        dr = np.array([r[1] for r in rows])
        dc = np.array([r[2] for r in rows])
        ok = (dr < 1.0) & (dc < 0.1)
        out[key] = {
            "median_us": float(np.median(us)),
            "mean_us": float(np.mean(us)),
            "success_pct": 100.0 * float(ok.mean()),
            "median_rot_deg": float(np.median(dr)),
            "median_centre_m": float(np.median(dc)),
        }
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--lifemap", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../target/release/lifemap"), help="lifemap binary")
    ap.add_argument("--per-cell", type=int, default=100, help="problems per cell (>= 50)")
    ap.add_argument("--seed", type=int, default=4)
    ap.add_argument("--rounds", type=int, default=3, help="alternating rounds; each problem keeps its fastest time")
    ap.add_argument("--problem-file", default=None, help="where to write the problem file")
    ap.add_argument("--json-out", default=None, help="write the per-cell summary here")
    ap.add_argument("--libs", default="lifemap,poselib,poselib100,poselib100p99,poselib0p99,pycolmap,opencv,opencv_lm,opencv_magsac")
    args = ap.parse_args()

    import cv2
    import poselib
    import pycolmap
    versions = {"numpy": np.__version__, "poselib": getattr(poselib, "__version__", "?"),
                "pycolmap": pycolmap.__version__, "opencv": cv2.__version__,
                "python": sys.version.split()[0]}
    print("versions:", json.dumps(versions))

    t0 = time.time()
    probs = make_problems(args.per_cell, args.seed)
    pf = args.problem_file or os.path.join(tempfile.gettempdir(), f"pnp_problems_seed{args.seed}_{args.per_cell}.json")
    write_problem_file(probs, pf)
    print(f"{len(probs)} problems ({args.per_cell} per cell) written to {pf} in {time.time() - t0:.1f} s",
          flush=True)

    runners = {
        "lifemap": lambda: run_lifemap(args.lifemap, pf, probs),
        "poselib": lambda: run_poselib(probs, {}),  # defaults: min 1000 it, P = 0.9999
        "poselib100": lambda: run_poselib(probs, {"min_iterations": 100}),
        "poselib100p99": lambda: run_poselib(probs, {"min_iterations": 100, "success_prob": 0.99}),
        # lifemap's own setting: no iteration floor, P = 0.99 (the fairest PoseLib comparison).
        "poselib0p99": lambda: run_poselib(probs, {"min_iterations": 0, "success_prob": 0.99}),
        "pycolmap": lambda: run_pycolmap(probs),
        "opencv": lambda: run_opencv(probs, "p3p"),
        "opencv_lm": lambda: run_opencv(probs, "p3p+lm"),
        "opencv_magsac": lambda: run_opencv(probs, "magsac"),
    }
    labels = {
        "lifemap": "lifemap (P=0.99, no floor)",
        "poselib": "PoseLib defaults (min 1000, P=0.9999)",
        "poselib100": "PoseLib min_iterations 100 (P=0.9999)",
        "poselib100p99": "PoseLib min 100, P=0.99",
        "poselib0p99": "PoseLib min 0, P=0.99",
        "pycolmap": "pycolmap LO + refine",
        "opencv": "OpenCV P3P (+EPnP refit)",
        "opencv_lm": "OpenCV P3P + refineLM",
        "opencv_magsac": "OpenCV USAC MAGSAC",
    }
    libs = [l for l in args.libs.split(",") if l]
    # Rounds: every library runs once per round, libraries alternating, and each problem keeps
    # its fastest time over the rounds. On a shared machine a burst of load then inflates one
    # round of one library, not the comparison (the answers are deterministic; round 1's are kept).
    best = {}
    for rnd in range(args.rounds):
        for lib in libs:
            t = time.time()
            res = runners[lib]()
            if lib in best:
                res = [(min(a[0], b[0]),) + a[1:] for a, b in zip(best[lib], res)]
            best[lib] = res
            print(f"  round {rnd + 1}: {lib}: {time.time() - t:.1f} s", flush=True)
    summary = {lib: summarise(probs, best[lib]) for lib in libs}

    print()
    for n in NS:
        for o in OUTLIERS:
            key = (n, o)
            print(f"### n = {n}, outliers = {o * 100:.0f} %  (success: rot < 1 deg and centre < 10 cm)")
            print("| library | median us | mean us | success % | median rot deg | median centre mm |")
            print("|---|---|---|---|---|---|")
            for lib in libs:
                s = summary[lib][key]
                print(f"| {labels[lib]} | {s['median_us']:.0f} | {s['mean_us']:.0f} | {s['success_pct']:.0f} "
                      f"| {s['median_rot_deg']:.4f} | {1e3 * s['median_centre_m']:.1f} |")
            print()
    if args.json_out:
        with open(args.json_out, "w") as f:
            json.dump({"versions": versions, "per_cell": args.per_cell, "seed": args.seed,
                       "cells": {lib: {f"{k[0]}/{int(k[1] * 100)}": v for k, v in s.items()}
                                 for lib, s in summary.items()}}, f, indent=1)


if __name__ == "__main__":
    main()
