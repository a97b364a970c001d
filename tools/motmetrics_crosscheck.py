#!/usr/bin/env python3
"""Cross-check `mot eval` / the `metrics` crate against py-motmetrics 1.4.

Generates random tracking cases (ground truth and predictions as tracks CSV),
evaluates them with py-motmetrics under the protocol of docs/metrics.md, and
either writes golden cases for the Rust test (`--bless DIR`) or runs
`mot eval --json` on each case and compares every count and rate (`--mot BIN`).

Pinned environment (see docs/metrics.md):
    python -m venv venv && venv/bin/pip install -r tools/motmetrics_requirements.txt
    venv/bin/python tools/motmetrics_crosscheck.py --mot target/release/mot --cases 300
    venv/bin/python tools/motmetrics_crosscheck.py --bless crates/metrics/tests/golden --cases 9

Within a frame, objects and hypotheses are given to the accumulator in
increasing id order, as the Rust side does. Distances are computed as
sqrt((dx*dx + dy*dy) + dz*dz) in float64, in that order, on both sides.
"""

import argparse
import json
import math
import os
import random
import subprocess
import sys
import tempfile
import warnings

warnings.filterwarnings("ignore")

import numpy as np  # noqa: E402
import motmetrics as mm  # noqa: E402

CLASSES = ["chair", "table", "sofa", "bed", "tv_stand", "wine_cooler", "nightstand"]

METRICS = [
    "num_frames", "num_objects", "num_predictions", "num_unique_objects", "num_matches",
    "num_switches", "num_misses", "num_false_positives", "num_fragmentations", "num_transfer",
    "num_ascend", "num_migrate", "mostly_tracked", "partially_tracked", "mostly_lost",
    "num_detections", "motp", "mota", "precision", "recall", "idf1", "idp", "idr", "idtp",
    "idfp", "idfn",
]

# py-motmetrics name -> our JSON name.
RENAME = {
    "num_frames": "num_frames", "num_objects": "gt", "num_predictions": "predictions",
    "num_unique_objects": "unique_objects", "num_matches": "matches", "num_switches": "id_switches",
    "num_misses": "misses", "num_false_positives": "false_positives",
    "num_fragmentations": "fragmentations", "num_transfer": "transfers", "num_ascend": "ascends",
    "num_migrate": "migrates", "mostly_tracked": "mostly_tracked",
    "partially_tracked": "partially_tracked", "mostly_lost": "mostly_lost", "motp": "motp",
    "mota": "mota", "precision": "precision", "recall": "recall", "idf1": "idf1", "idp": "idp",
    "idr": "idr", "idtp": "idtp", "idfp": "idfp", "idfn": "idfn",
}


# ----------------------------------------------------------------------------
# Case generation


def gen_case(rng, quantized):
    """Returns (gt_rows, pred_rows); a row is (seq, frame, id, class, x, y, z)."""
    gt, pred = [], []
    q = (lambda v: round(v * 8) / 8) if quantized else (lambda v: v)
    for s in range(rng.randint(1, 4)):
        seq = f"seq_{s:02d}"
        nf = rng.randint(1, 12)
        nobj = rng.randint(0, 6)
        objs = []
        for o in range(nobj):
            start = rng.randint(0, nf - 1)
            end = rng.randint(start, nf - 1)
            cls = rng.choice(CLASSES[:3])  # few classes: more per-class overlap
            base = [rng.uniform(0, 2.0), rng.uniform(0, 2.0), rng.uniform(0, 1.0)]
            vel = [rng.uniform(-0.1, 0.1) for _ in range(3)]
            objs.append(dict(id=o + 1, start=start, end=end, cls=cls, base=base, vel=vel,
                             track=100 + o))
        next_track = 200
        sigma = rng.choice([0.02, 0.1, 0.25])
        p_det = rng.choice([0.6, 0.9, 1.0])
        p_swap = rng.choice([0.0, 0.1, 0.3])
        n_fp = rng.choice([0, 1, 2])
        for f in range(nf):
            live = [o for o in objs if o["start"] <= f <= o["end"]]
            if p_swap and len(live) >= 2 and rng.random() < p_swap:
                a, b = rng.sample(live, 2)
                a["track"], b["track"] = b["track"], a["track"]
            if live and rng.random() < 0.05:
                o = rng.choice(live)
                o["track"] = next_track
                next_track += 1
            used = set()
            for o in live:
                pos = [q(o["base"][k] + o["vel"][k] * f) for k in range(3)]
                gt.append((seq, f, o["id"], o["cls"], *pos))
                if rng.random() < p_det and o["track"] not in used:
                    used.add(o["track"])
                    cls = o["cls"] if rng.random() < 0.9 else rng.choice(CLASSES[:3])
                    hp = [q(pos[k] + rng.gauss(0, sigma)) for k in range(3)]
                    pred.append((seq, f, o["track"], cls, *hp))
            for _ in range(rng.randint(0, n_fp)):
                tid = 900 + rng.randint(0, 5)
                if tid in used:
                    continue
                used.add(tid)
                hp = [q(rng.uniform(0, 2.0)), q(rng.uniform(0, 2.0)), q(rng.uniform(0, 1.0))]
                pred.append((seq, f, tid, rng.choice(CLASSES[:3]), *hp))
    if rng.random() < 0.15:  # a sequence with predictions only
        pred.append(("seq_zz", 0, 1, "chair", 0.0, 0.0, 0.0))
    return gt, pred


def write_csv(path, rows, shuffle_rng):
    rows = list(rows)
    shuffle_rng.shuffle(rows)  # row order must not matter
    with open(path, "w") as f:
        f.write("class,sequence,frame,id,x,y,z,score\n")
        for seq, fr, i, c, x, y, z in rows:
            f.write(f"{c},{seq},{fr},{i},{x!r},{y!r},{z!r},0.5\n")


# ----------------------------------------------------------------------------
# Reference evaluation with py-motmetrics


def pair_cost(a, b, squared):
    dx, dy, dz = a[0] - b[0], a[1] - b[1], a[2] - b[2]
    d2 = dx * dx + dy * dy + dz * dz
    return d2 if squared else math.sqrt(d2)


def accumulate(frames, cfg, cls):
    """frames: {frame: (gt_rows, pred_rows)}; returns an accumulator or None."""
    acc = mm.MOTAccumulator(auto_id=False)
    any_frame = False
    squared = cfg["distance"] == "squared_euclidean"
    for fr in sorted(frames):
        g, p = frames[fr]
        if cls is not None:
            g = [r for r in g if r[3] == cls]
            p = [r for r in p if r[3] == cls]
        if not g and not p:
            continue
        any_frame = True
        g = sorted(g, key=lambda r: r[2])
        p = sorted(p, key=lambda r: r[2])
        d = np.full((len(g), len(p)), np.nan)
        for i, a in enumerate(g):
            for j, b in enumerate(p):
                c = pair_cost(a[4:7], b[4:7], squared)
                if c <= cfg["threshold"] and (not cfg["class_aware"] or a[3] == b[3]):
                    d[i, j] = c
        acc.update([r[2] for r in g], [r[2] for r in p], d, frameid=fr)
    return acc if any_frame else None


def num(v):
    v = float(v)
    if math.isnan(v):
        return "nan"
    if math.isinf(v):
        return "inf" if v > 0 else "-inf"
    return v


def row_dict(row):
    out = {}
    for k in METRICS:
        if k == "num_detections":
            continue
        v = row[k]
        out[RENAME[k]] = int(v) if k not in ("motp", "mota", "precision", "recall", "idf1", "idp", "idr") else float(v)
    return out


def f1(p, r):
    if math.isnan(p) or math.isnan(r):
        return float("nan")
    return 0.0 if p + r == 0 else 2 * p * r / (p + r)


def summarize(mh, accs, names, cfg):
    """Per-sequence rows and the OVERALL row, as our JSON dicts."""
    df = mh.compute_many(accs, metrics=METRICS, names=names, generate_overall=True)
    per = {n: row_dict(df.loc[n]) for n in names}
    overall = row_dict(df.loc["OVERALL"])
    det = int(df.loc["OVERALL"]["num_detections"])
    if math.isnan(overall["motp"]) and det > 0:
        # py-motmetrics' OVERALL motp is sum(motp_i * det_i) / det, which is
        # NaN as soon as one sequence has no detection (NaN * 0). We define
        # it as the sum of distances over all detections.
        s = sum(float(df.loc[n]["motp"]) * int(df.loc[n]["num_detections"])
                for n in names if int(df.loc[n]["num_detections"]) > 0)
        overall["motp"] = s / det
    if cfg["averaging"] == "per_sequence":
        ps = [per[n]["precision"] for n in names if not math.isnan(per[n]["precision"])]
        rs = [per[n]["recall"] for n in names if not math.isnan(per[n]["recall"])]
        overall["precision"] = sum(ps) / len(ps) if ps else float("nan")
        overall["recall"] = sum(rs) / len(rs) if rs else float("nan")
    for d in list(per.values()) + [overall]:
        d["f1"] = f1(d["precision"], d["recall"])
    return per, overall


def reference(gt, pred, cfg):
    seqs = {}
    for r in gt:
        seqs.setdefault(r[0], {}).setdefault(r[1], ([], []))[0].append(r)
    for r in pred:
        seqs.setdefault(r[0], {}).setdefault(r[1], ([], []))[1].append(r)
    mh = mm.metrics.create()
    out = {}
    names, accs = [], []
    for s in sorted(seqs):
        a = accumulate(seqs[s], cfg, None)
        if a is not None:
            names.append(s)
            accs.append(a)
    per, overall = summarize(mh, accs, names, cfg)
    out["overall"] = overall
    out["per_sequence"] = per
    motas = [per[n]["mota"] for n in names if per[n]["gt"] > 0]
    out["averaged_mota"] = sum(motas) / len(motas) if motas else float("nan")
    out["per_class"] = {}
    classes = sorted({r[3] for r in gt + pred}, key=CLASSES.index)
    for c in classes:
        cn, ca = [], []
        for s in sorted(seqs):
            a = accumulate(seqs[s], cfg, c)
            if a is not None:
                cn.append(s)
                ca.append(a)
        _, ov = summarize(mh, ca, cn, cfg)
        out["per_class"][c] = ov
    return jsonable(out)


def jsonable(x):
    if isinstance(x, dict):
        return {k: jsonable(v) for k, v in x.items()}
    if isinstance(x, float):
        return num(x)
    return x


# ----------------------------------------------------------------------------
# Comparison with `mot eval --json`


def close(exp, got, path, errs):
    if isinstance(exp, dict):
        for k, v in exp.items():
            if k not in got:
                errs.append(f"{path}.{k}: missing")
            else:
                close(v, got[k], f"{path}.{k}", errs)
        return
    if isinstance(exp, str):  # non-finite: serde_json writes null
        if got is not None:
            errs.append(f"{path}: expected {exp}, got {got}")
        return
    if got is None or abs(exp - got) > 1e-9:
        errs.append(f"{path}: expected {exp!r}, got {got!r}")


CONFIGS = [
    dict(distance="euclidean", threshold=0.4, class_aware=False, averaging="accumulated"),
    dict(distance="euclidean", threshold=0.5, class_aware=True, averaging="accumulated"),
    dict(distance="squared_euclidean", threshold=0.4, class_aware=False, averaging="per_sequence"),
]


def cli_args(cfg):
    if cfg["averaging"] == "per_sequence":
        return ["--paper-protocol"] + (["--class-aware"] if cfg["class_aware"] else [])
    a = ["--threshold", repr(cfg["threshold"])]
    return a + (["--class-aware"] if cfg["class_aware"] else [])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--bless", help="write golden cases into this directory")
    ap.add_argument("--mot", help="path of the mot binary to compare against")
    args = ap.parse_args()
    if not args.bless and not args.mot:
        ap.error("give --bless DIR or --mot BIN")
    failures = 0
    for n in range(args.cases):
        rng = random.Random(args.seed * 100003 + n)
        cfg = CONFIGS[n % len(CONFIGS)]
        quantized = n % 2 == 1  # exact ties and exact-at-gate distances
        if quantized and cfg["distance"] == "euclidean":
            cfg = dict(cfg, threshold=0.5)
        gt, pred = gen_case(rng, quantized)
        exp = reference(gt, pred, cfg)
        if args.bless:
            d = os.path.join(args.bless, f"case_{n:02d}")
            os.makedirs(d, exist_ok=True)
            write_csv(os.path.join(d, "gt.csv"), gt, rng)
            write_csv(os.path.join(d, "pred.csv"), pred, rng)
            with open(os.path.join(d, "expected.json"), "w") as f:
                json.dump({"config": cfg, "expected": exp}, f, indent=1, sort_keys=True)
                f.write("\n")
        if args.mot:
            with tempfile.TemporaryDirectory() as t:
                gp, pp, jp = (os.path.join(t, x) for x in ("gt.csv", "pred.csv", "out.json"))
                write_csv(gp, gt, rng)
                write_csv(pp, pred, rng)
                cmd = [args.mot, "eval", "--gt", gp, "--pred", pp, "--json", jp] + cli_args(cfg)
                subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
                with open(jp) as f:
                    got = json.load(f)
            errs = []
            close(exp, got, "", errs)
            if errs:
                failures += 1
                print(f"case {n} ({cfg}): {len(errs)} differences", file=sys.stderr)
                for e in errs[:10]:
                    print("   ", e, file=sys.stderr)
    if args.mot:
        print(f"{args.cases - failures} passed, {failures} failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
