#!/usr/bin/env python3
"""Benchmark `mot eval` against py-motmetrics 1.4 (and motrics) on one large case.

    venv/bin/python tools/motmetrics_bench.py gen --out /tmp/mb          # writes gt.csv, pred.csv
    venv/bin/python tools/motmetrics_bench.py run --dir /tmp/mb --mot target/release/mot

The case: 400 sequences x 25 frames x 5 objects (50,000 ground-truth rows),
predictions with Gaussian centre noise (sigma 0.12 m), 5 % misses, ID swaps
(per sequence and frame, two tracks trade ids with probability 0.04), new
track ids (fragmentation, 1 % per object and frame), and about 0.4 false
positives per frame. Every tool reads the same CSV files and evaluates the
standard protocol (Euclidean gate 0.4 m, class-agnostic); `mot eval` also
computes the per-class and per-sequence tables, which the Python baselines
are not asked for. Timings are wall-clock, end to end, CSV parsing included.
"""

import argparse
import math
import os
import random
import subprocess
import sys
import time
import warnings

warnings.filterwarnings("ignore")

CLASSES = ["chair", "table", "sofa", "bed", "tv_stand", "wine_cooler", "nightstand"]


def gen(out, seed):
    rng = random.Random(seed)
    os.makedirs(out, exist_ok=True)
    g = open(os.path.join(out, "gt.csv"), "w")
    p = open(os.path.join(out, "pred.csv"), "w")
    g.write("sequence,frame,id,class,x,y,z\n")
    p.write("sequence,frame,id,class,x,y,z,score\n")
    for s in range(400):
        seq = f"scene_{s:05d}"
        objs = []
        for o in range(5):
            objs.append(dict(id=o + 1, cls=rng.choice(CLASSES),
                             pos=[rng.uniform(0, 4), rng.uniform(0, 4), rng.uniform(0, 1)],
                             vel=[rng.uniform(-0.05, 0.05), rng.uniform(-0.05, 0.05), 0.0],
                             track=o + 1))
        next_track = 100
        for f in range(25):
            if rng.random() < 0.04:
                a, b = rng.sample(objs, 2)
                a["track"], b["track"] = b["track"], a["track"]
            for o in objs:
                if rng.random() < 0.01:
                    o["track"] = next_track
                    next_track += 1
                x, y, z = (o["pos"][k] + o["vel"][k] * f for k in range(3))
                g.write(f"{seq},{f},{o['id']},{o['cls']},{x!r},{y!r},{z!r}\n")
                if rng.random() < 0.95:
                    n = [rng.gauss(0, 0.12) for _ in range(3)]
                    p.write(f"{seq},{f},{o['track']},{o['cls']},{x + n[0]!r},{y + n[1]!r},{z + n[2]!r},0.9\n")
            for k in range(2):
                if rng.random() < 0.2:
                    p.write(f"{seq},{f},{900 + k},{rng.choice(CLASSES)},{rng.uniform(0, 4)!r},"
                            f"{rng.uniform(0, 4)!r},{rng.uniform(0, 1)!r},0.3\n")
    g.close()
    p.close()


def load(path):
    """pandas read and per-(sequence, frame) grouping, sorted by id."""
    import pandas as pd
    df = pd.read_csv(path, dtype={"sequence": str})
    out = {}
    for (s, f), grp in df.groupby(["sequence", "frame"], sort=True):
        grp = grp.sort_values("id")
        out.setdefault(s, {})[int(f)] = (grp["id"].to_numpy(), grp[["x", "y", "z"]].to_numpy())
    return out


def dist_matrix(a, b, gate):
    import numpy as np
    d = np.sqrt(((a[:, None, :] - b[None, :, :]) ** 2).sum(-1))
    d[d > gate] = np.nan
    return d


def run_motmetrics(d):
    import numpy as np
    import motmetrics as mm
    t0 = time.perf_counter()
    gt, pr = load(os.path.join(d, "gt.csv")), load(os.path.join(d, "pred.csv"))
    empty = (np.zeros(0, dtype=int), np.zeros((0, 3)))
    accs, names = [], []
    for s in sorted(set(gt) | set(pr)):
        acc = mm.MOTAccumulator(auto_id=False)
        frames = sorted(set(gt.get(s, {})) | set(pr.get(s, {})))
        for f in frames:
            go, gp = gt.get(s, {}).get(f, empty)
            ho, hp = pr.get(s, {}).get(f, empty)
            acc.update(go, ho, dist_matrix(gp, hp, 0.4), frameid=f)
        accs.append(acc)
        names.append(s)
    mh = mm.metrics.create()
    df = mh.compute_many(accs, names=names, generate_overall=True,
                         metrics=["num_objects", "num_matches", "num_switches", "num_misses",
                                  "num_false_positives", "mota", "motp", "idf1", "precision", "recall"])
    t = time.perf_counter() - t0
    o = df.loc["OVERALL"]
    return t, {k: float(o[k]) for k in df.columns}


def run_motrics(d):
    import numpy as np
    import motrics
    t0 = time.perf_counter()
    gt, pr = load(os.path.join(d, "gt.csv")), load(os.path.join(d, "pred.csv"))
    empty = (np.zeros(0, dtype=int), np.zeros((0, 3)))
    tot = dict(tp=0, fp=0, fn=0, idsw=0, idtp=0, gt=0, pred=0)
    for s in sorted(set(gt) | set(pr)):
        frames = sorted(set(gt.get(s, {})) | set(pr.get(s, {})))
        gi, pi, sims = [], [], []
        for f in frames:
            go, gp = gt.get(s, {}).get(f, empty)
            ho, hp = pr.get(s, {}).get(f, empty)
            sim = -np.sqrt(((gp[:, None, :] - hp[None, :, :]) ** 2).sum(-1))
            gi.append([int(x) for x in go])
            pi.append([int(x) for x in ho])
            sims.append(sim)
        c = motrics.compute_clear_from_similarity(gi, pi, sims, threshold=-0.4)
        i = motrics.compute_identity_from_similarity(gi, pi, sims, threshold=-0.4)
        tot["tp"] += c.num_matches
        tot["fp"] += c.num_false_positives
        tot["fn"] += c.num_misses
        tot["idsw"] += c.num_switches
        tot["idtp"] += i.idtp
        tot["gt"] += i.num_gt
        tot["pred"] += i.num_pred
    t = time.perf_counter() - t0
    tot["mota"] = 1 - (tot["fp"] + tot["fn"] + tot["idsw"]) / tot["gt"]
    tot["idf1"] = 2 * tot["idtp"] / (tot["gt"] + tot["pred"])
    return t, tot


def run_mot(d, mot, repeat):
    import json
    times = []
    js = os.path.join(d, "mot.json")
    for _ in range(repeat):
        t0 = time.perf_counter()
        subprocess.run([mot, "eval", "--gt", os.path.join(d, "gt.csv"), "--pred",
                        os.path.join(d, "pred.csv"), "--json", js], check=True, stdout=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    with open(js) as f:
        o = json.load(f)["overall"]
    return times, o


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    g = sub.add_parser("gen")
    g.add_argument("--out", required=True)
    g.add_argument("--seed", type=int, default=0)
    r = sub.add_parser("run")
    r.add_argument("--dir", required=True)
    r.add_argument("--mot", required=True)
    r.add_argument("--repeat", type=int, default=5)
    r.add_argument("--skip-motrics", action="store_true")
    a = ap.parse_args()
    if a.cmd == "gen":
        gen(a.out, a.seed)
        return 0
    times, o = run_mot(a.dir, a.mot, a.repeat)
    best = min(times)
    print(f"mot eval: best {best * 1e3:.1f} ms, mean {sum(times) / len(times) * 1e3:.1f} ms over {len(times)} runs")
    print(f"  gt {o['gt']} matches {o['matches']} switches {o['id_switches']} misses {o['misses']} "
          f"fp {o['false_positives']} MOTA {o['mota']:.6f} IDF1 {o['idf1']:.6f}")
    tm, om = run_motmetrics(a.dir)
    print(f"py-motmetrics {__import__('motmetrics').__version__}: {tm:.2f} s  ->  mot eval is {tm / best:.0f}x faster")
    print(f"  gt {om['num_objects']:.0f} matches {om['num_matches']:.0f} switches {om['num_switches']:.0f} "
          f"misses {om['num_misses']:.0f} fp {om['num_false_positives']:.0f} MOTA {om['mota']:.6f} IDF1 {om['idf1']:.6f}")
    same = all(abs(o[k] - om[m]) < 1e-9 for k, m in [("gt", "num_objects"), ("matches", "num_matches"),
               ("id_switches", "num_switches"), ("misses", "num_misses"), ("false_positives", "num_false_positives"),
               ("mota", "mota"), ("idf1", "idf1"), ("motp", "motp"), ("precision", "precision"), ("recall", "recall")])
    print(f"  agreement with mot eval (1e-9): {'yes' if same else 'NO'}")
    if not a.skip_motrics:
        try:
            import motrics
            tr, orr = run_motrics(a.dir)
            print(f"motrics {motrics.__version__}: {tr:.2f} s  ->  mot eval is {tr / best:.0f}x faster")
            print(f"  tp {orr['tp']} switches {orr['idsw']} misses {orr['fn']} fp {orr['fp']} "
                  f"MOTA {orr['mota']:.6f} IDF1 {orr['idf1']:.6f}")
        except ImportError:
            print("motrics: not installed")
    return 0


if __name__ == "__main__":
    sys.exit(main())
