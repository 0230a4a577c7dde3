#!/usr/bin/env python3
"""Pose-graph side-by-side: lifemap vs GTSAM (issue 6).

For every .g2o set that ANCHORS.md lists (pose-graph section), on this machine:

* GTSAM exactly as ANCHORS.md describes: ``readG2o`` (not timed), a prior with σ = 1e-3 on
  pose 0, chordal initialisation (3-D ``InitializePose3.initialize``, 2-D ``lago.initialize``),
  then Levenberg–Marquardt with default parameters. Time = initialisation + optimisation.
  Once with the file's information matrices ("file weights") and once with SE-Sync's isotropic
  weights (each factor's noise model replaced by ``diag`` precisions so that GTSAM's error is
  the small-residual approximation of SE-Sync's F: rotation 4κ, translation 2τ).
* ``lifemap graph optimize FILE --init chordal [--weights isotropic]``: the last stdout line is
  the JSON summary ``{"cost","sesync_objective","iterations","seconds"}``. Its ``seconds`` covers
  chordal initialisation + LM only; it EXCLUDES reading/parsing the file and building the graph
  (``cli.rs``: the ``Instant`` starts after ``read_g2o`` and ``to_problem``). The script also
  times the whole process (wall clock, file loading and process start included).

Each timing is repeated ``--repeats`` times (default 3) and the median is reported. Run it under
a lock (flock) so it does not overlap other benchmarks.

Cost conventions (ANCHORS.md): "cost" = GTSAM's ½ Σ rᵀΩr with the file's information (prior
included, it is ~0); F = Σ κ‖R_j − R_i R̃_ij‖²_F + τ‖t_j − t_i − R_i t̃_ij‖² (no ½), computed here
exactly (numpy) for the GTSAM solutions, and taken from lifemap's ``sesync_objective``.

Usage:
  python3 tests/sidebyside/graph_sidebyside.py \
      [--bin ../../target/release/lifemap] [--data ../shared/data/posegraph] [--repeats 3] \
      [--sets CSAIL,intel] [--json out.json] [--no-gtsam]
"""

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np

# ANCHORS.md, pose-graph section: dimension; GTSAM file weights time (s) / iterations / cost;
# GTSAM isotropic time (s) / F; SE-Sync certified optimum of F (None: not published).
ANCHORS = [
    ("CSAIL", 2, 0.0233, 3, 20.2754, 0.0143, 31.7037, 31.7),
    ("MIT", 2, 0.0373, 9, 385.121, 0.0277, 1300.34, None),
    ("intel", 2, 0.0519, 3, 22.5021, 0.0421, 52.3482, 52.35),
    ("manhattan", 2, 0.13, 3, 1774.52, 0.0806, 6431.39, 6432.0),
    ("kitti_00", 2, 0.0912, 2, 49.1611, 0.103, 125.694, None),
    ("kitti_02", 2, 0.0923, 2, 39.3823, 0.0965, 108.351, None),
    ("ais2klinik", 2, 7.48, 8, 86.4112, 7.77, 188.511, 188.5),
    ("tinyGrid3D", 3, 0.000469, 4, 9.31391, 0.000464, 18.5201, None),
    ("smallGrid3D", 3, 0.0143, 4, 517.925, 0.0147, 1025.5, None),
    ("parking-garage", 3, 0.249, 7, 0.634192, 0.236, 1.26252, 1.263),
    ("sphere2500", 3, 0.463, 3, 675.701, 0.444, 1687.01, 1687.0),
]

COST_TOL = 1e-4  # lifemap cost no higher than GTSAM's (relative)
F_TOL = 2e-4  # |F − certified| / certified


# --------------------------------------------------------------------------- g2o (for F)


def quat_to_rot(qx, qy, qz, qw):
    n = np.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    x, y, z, w = qx / n, qy / n, qz / n, qw / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def upper_to_full(vals, d):
    m = np.zeros((d, d))
    k = 0
    for r in range(d):
        for c in range(r, d):
            m[r, c] = m[c, r] = vals[k]
            k += 1
    return m


def read_edges(path, dim):
    """Edges as (i, j, R̃ (d×d), t̃ (d), κ, τ, p) with SE-Sync's isotropic weights κ, τ and
    p = 1 / diag(Ω⁻¹), the precisions of the noise model's own `sigmas()` (g2o tangent order)."""
    edges = []
    with open(path) as fh:
        for line in fh:
            t = line.split()
            if not t:
                continue
            if dim == 2 and t[0] == "EDGE_SE2":
                i, j = int(t[1]), int(t[2])
                x, y, th = map(float, t[3:6])
                info = upper_to_full(list(map(float, t[6:12])), 3)
                c, s = np.cos(th), np.sin(th)
                rz = np.array([[c, -s], [s, c]])
                tz = np.array([x, y])
                tau = 2.0 / np.trace(np.linalg.inv(info[:2, :2]))
                kappa = info[2, 2]
                edges.append((i, j, rz, tz, kappa, tau, 1.0 / np.diag(np.linalg.inv(info))))
            elif dim == 3 and t[0] == "EDGE_SE3:QUAT":
                i, j = int(t[1]), int(t[2])
                v = list(map(float, t[3:10]))
                info = upper_to_full(list(map(float, t[10:31])), 6)
                rz = quat_to_rot(v[3], v[4], v[5], v[6])
                tz = np.array(v[:3])
                tau = 3.0 / np.trace(np.linalg.inv(info[:3, :3]))
                kappa = 3.0 / (2.0 * np.trace(np.linalg.inv(info[3:, 3:])))
                edges.append((i, j, rz, tz, kappa, tau, 1.0 / np.diag(np.linalg.inv(info))))
    return edges


def sesync_f(edges, rots, trans):
    """SE-Sync's F at poses given as dicts key -> R (d×d), key -> t (d)."""
    f = 0.0
    for i, j, rz, tz, kappa, tau, _ in edges:
        ri, rj = rots[i], rots[j]
        er = rj - ri @ rz
        et = trans[j] - trans[i] - ri @ tz
        f += kappa * float(np.sum(er * er)) + tau * float(et @ et)
    return f


# --------------------------------------------------------------------------- GTSAM


def gtsam_poses(values, dim):
    import gtsam

    rots, trans = {}, {}
    for k in values.keys():
        if dim == 2:
            p = values.atPose2(k)
            c, s = np.cos(p.theta()), np.sin(p.theta())
            rots[k] = np.array([[c, -s], [s, c]])
            trans[k] = np.array([p.x(), p.y()])
        else:
            p = values.atPose3(k)
            rots[k] = p.rotation().matrix()
            trans[k] = np.asarray(p.translation())
    return rots, trans


def add_prior(graph, dim):
    import gtsam

    if dim == 2:
        prior = gtsam.noiseModel.Isotropic.Sigma(3, 1e-3)
        graph.add(gtsam.PriorFactorPose2(0, gtsam.Pose2(), prior))
    else:
        prior = gtsam.noiseModel.Isotropic.Sigma(6, 1e-3)
        graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), prior))
    return graph


def gtsam_graph(path, dim, edges, weights):
    """The factor graph with the gauge prior (σ = 1e-3 on pose 0), built outside the timing.

    weights: "file" (readG2o, the file's full information matrices), "isotropic" (SE-Sync's
    κ, τ as diagonal precisions 4κ on rotation, 2τ on translation) or "diagonal" (diagonal
    models with the file models' own sigmas, √diag(Ω⁻¹): only for LAGO's start in 2-D).
    """
    import gtsam

    if weights == "file":
        graph, _initial = gtsam.readG2o(path, dim == 3)
        return add_prior(graph, dim)
    graph = gtsam.NonlinearFactorGraph()
    for i, j, rz, tz, kappa, tau, diag in edges:
        if dim == 2:
            z = gtsam.Pose2(tz[0], tz[1], np.arctan2(rz[1, 0], rz[0, 0]))
            prec = np.array([2 * tau, 2 * tau, 4 * kappa]) if weights == "isotropic" else diag
            graph.add(gtsam.BetweenFactorPose2(i, j, z, gtsam.noiseModel.Diagonal.Precisions(prec)))
        else:
            z = gtsam.Pose3(gtsam.Rot3(rz), gtsam.Point3(*tz))
            if weights == "isotropic":
                prec = np.array([4 * kappa] * 3 + [2 * tau] * 3)
            else:  # GTSAM's Pose3 tangent is (rotation, translation); g2o's is (t, q)
                prec = np.concatenate([diag[3:], diag[:3]])
            graph.add(gtsam.BetweenFactorPose3(i, j, z, gtsam.noiseModel.Diagonal.Precisions(prec)))
    return add_prior(graph, dim)


def gtsam_solve(graph, dim, init_graph, odometric_path=True):
    """Chordal/LAGO initialisation + LM (defaults). Returns (seconds, result, iterations).

    GTSAM's LAGO accepts diagonal noise models only (it throws "buildLinearOrientationGraph:
    invalid noise model" on the full information matrices that readG2o makes for CSAIL, kitti…),
    so in 2-D it runs on `init_graph`, the same factors with Diagonal.Sigmas(model.sigmas()), i.e.
    σ = √diag(Ω⁻¹). This reproduces ANCHORS.md (e.g. MIT: 9 iterations, cost 385.121; with
    diag(Ω) as precisions instead LM takes 28 iterations to 385.196). LM always runs on `graph`.
    LAGO's default spanning tree is the odometric path; ais2klinik lacks one odometry edge and
    LAGO then fails ("map::at"), so there `odometric_path=False` (LAGO's own spanning tree).
    
    """
    import gtsam

    t0 = time.perf_counter()
    if dim == 2:
        initial = gtsam.lago.initialize(init_graph, odometric_path)
    else:
        initial = gtsam.InitializePose3.initialize(graph)
    params = gtsam.LevenbergMarquardtParams()
    opt = gtsam.LevenbergMarquardtOptimizer(graph, initial, params)
    result = opt.optimize()
    seconds = time.perf_counter() - t0
    return seconds, result, opt.iterations()


def run_gtsam(path, dim, edges, isotropic, repeats):
    graph = gtsam_graph(path, dim, edges, "isotropic" if isotropic else "file")
    init_graph = graph if isotropic else gtsam_graph(path, dim, edges, "diagonal")
    odometric_path = True
    if dim == 2:
        try:  # decided outside the timing
            import gtsam

            gtsam.lago.initialize(init_graph, True)
        except IndexError:
            odometric_path = False
    times = []
    for _ in range(repeats):
        seconds, result, iterations = gtsam_solve(graph, dim, init_graph, odometric_path)
        times.append(seconds)
    rots, trans = gtsam_poses(result, dim)
    f = sesync_f(edges, rots, trans)
    # GTSAM's cost (file weights) of the solution; for the isotropic run, of its solution.
    file_graph = graph if not isotropic else gtsam_graph(path, dim, edges, "file")
    cost = file_graph.error(result)
    return {
        "seconds": statistics.median(times),
        "all_seconds": times,
        "cost": cost,
        "F": f,
        "iterations": iterations,
        "lago_odometric_path": odometric_path,
    }


# --------------------------------------------------------------------------- lifemap


def run_lifemap(binary, path, isotropic, repeats):
    cmd = [binary, "graph", "optimize", path, "--init", "chordal"]
    if isotropic:
        cmd += ["--weights", "isotropic"]
    walls, secs, summary = [], [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if proc.returncode != 0:
            raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr[-2000:]}")
        lines = [l for l in proc.stdout.splitlines() if l.strip()]
        summary = json.loads(lines[-1])
        walls.append(wall)
        secs.append(summary["seconds"])
    return {
        "seconds": statistics.median(secs),
        "all_seconds": secs,
        "wall": statistics.median(walls),
        "cost": summary["cost"],
        "F": summary["sesync_objective"],
        "iterations": summary["iterations"],
        "command": " ".join(cmd),
    }


# --------------------------------------------------------------------------- report


def rel(a, b):
    return (a - b) / abs(b)


def fmt_s(x):
    return f"{x:.4g}"


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--bin", default=os.environ.get("LIFEMAP_BIN", os.path.join(os.path.dirname(os.path.abspath(__file__)), "../../target/release/lifemap")))
    ap.add_argument("--data", default="../shared/data/posegraph")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--sets", default="", help="comma-separated subset of the anchor sets")
    ap.add_argument("--json", default="", help="write all results to this file")
    ap.add_argument("--no-gtsam", action="store_true", help="use ANCHORS.md figures for GTSAM")
    args = ap.parse_args()

    wanted = set(s for s in args.sets.split(",") if s)
    rows = []
    for name, dim, a_fs, a_fit, a_fc, a_is, a_if, certified in ANCHORS:
        if wanted and name not in wanted:
            continue
        path = os.path.join(args.data, f"{name}.g2o")
        edges = read_edges(path, dim)
        row = {"set": name, "dim": dim, "certified_F": certified,
               "anchor": {"file_seconds": a_fs, "file_iterations": a_fit, "file_cost": a_fc,
                          "iso_seconds": a_is, "iso_F": a_if}}
        if args.no_gtsam:
            row["gtsam_file"] = {"seconds": a_fs, "cost": a_fc, "iterations": a_fit, "F": float("nan")}
            row["gtsam_iso"] = {"seconds": a_is, "cost": float("nan"), "iterations": -1, "F": a_if}
        else:
            row["gtsam_file"] = run_gtsam(path, dim, edges, False, args.repeats)
            row["gtsam_iso"] = run_gtsam(path, dim, edges, True, args.repeats)
        row["lifemap_file"] = run_lifemap(args.bin, path, False, args.repeats)
        row["lifemap_iso"] = run_lifemap(args.bin, path, True, args.repeats)
        rows.append(row)
        print(f"# done {name}", file=sys.stderr, flush=True)

    print("File weights (GTSAM cost ½Σrᵀ Ω r; lifemap `seconds` = init + LM, excludes loading; wall = whole process)")
    hdr = (f"{'set':<15} {'G s':>9} {'G it':>4} {'G cost':>12} | {'L s':>9} {'L wall':>8} {'L it':>4} "
           f"{'L cost':>12} {'L F':>12} | {'G/L':>6} {'anchor/L':>8} {'cost rel':>9} {'cost ok':>7}")
    print(hdr)
    for r in rows:
        g, l = r["gtsam_file"], r["lifemap_file"]
        cr = rel(l["cost"], g["cost"])
        print(f"{r['set']:<15} {fmt_s(g['seconds']):>9} {g['iterations']:>4} {g['cost']:>12.6f} | "
              f"{fmt_s(l['seconds']):>9} {fmt_s(l['wall']):>8} {l['iterations']:>4} {l['cost']:>12.6f} "
              f"{l['F']:>12.6f} | {g['seconds'] / l['seconds']:>6.2f} "
              f"{r['anchor']['file_seconds'] / l['seconds']:>8.2f} {cr:>9.1e} "
              f"{'yes' if cr <= COST_TOL else 'NO':>7}")
    print()
    print("Isotropic weights (F = SE-Sync objective, no ½; certified optimum from ANCHORS.md)")
    hdr = (f"{'set':<15} {'G s':>9} {'G it':>4} {'G F':>12} | {'L s':>9} {'L wall':>8} {'L it':>4} "
           f"{'L F':>12} {'certified':>10} | {'G/L':>6} {'anchor/L':>8} {'F rel':>9} {'F ok':>5}")
    print(hdr)
    for r in rows:
        g, l = r["gtsam_iso"], r["lifemap_iso"]
        c = r["certified_F"]
        if c is None:
            fr, ok = float("nan"), "—"
        else:
            fr = rel(l["F"], c)
            ok = "yes" if abs(fr) <= F_TOL else "NO"
        print(f"{r['set']:<15} {fmt_s(g['seconds']):>9} {g['iterations']:>4} {g['F']:>12.6f} | "
              f"{fmt_s(l['seconds']):>9} {fmt_s(l['wall']):>8} {l['iterations']:>4} {l['F']:>12.6f} "
              f"{(c if c is not None else float('nan')):>10} | {g['seconds'] / l['seconds']:>6.2f} "
              f"{r['anchor']['iso_seconds'] / l['seconds']:>8.2f} {fr:>9.1e} {ok:>5}")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(rows, fh, indent=1)


if __name__ == "__main__":
    main()
