#!/usr/bin/env python3
"""Streams (docs/device.md, "Streams"): the stream targets side by side, on the synthetic source
with 2 threads, from `palmtree run --json` in one run of this script.

  bench/stream.py [--build build/release] [--seeds 1,2,3] [--frames 300] [-- extra run args]

Per seed (the default seeds were not used to choose the defaults; docs/device.md says which
were) and their mean:
  jitter    motion=static, 150 frames, frames 30 on: the mean over joints of the positional sd
            (sqrt of the mean squared distance to the joint's mean), filtered (default) against
            raw (the same run's joints_raw) and per-frame (--no-track --filter none); target
            filtered <= 1.0 mm
  moving    300 frames: mean truth error tracked + filtered against --no-track --filter none;
            target ratio <= 0.9; with the frames beyond 40 mm
  fingers   the same with motion=fingers (the palm held, the fingers moving): a smoother that
            follows the palm's motion must not lag the fingers (no target; the ratio shown)
  left      hand=left against the same right-hand sequence: error ratio (target <= 1.15) and
            frames reported "left" (target >= 95 %)
  two       hands=2: frames with both hands found (target >= 95 %), identity swaps (a track id
            whose truth hand changes; target 0)
  recovery  leave=1: frames from the hand's return to the first frame it is found within 40 mm
            (target <= 2)
  cost      p50 of total_us, tracked + filtered against --no-track --filter none (target ratio
            <= 1); `palmtree profile --synth N --stream` prints the same per stage
"""
import argparse
import json
import math
import statistics
import subprocess
import sys


def run(build, spec, extra):
    cmd = [f"{build}/palmtree", "run", "--source", spec, "--threads", "2", "--json", "--quiet"]
    cmd += extra
    out = subprocess.run(cmd, check=True, capture_output=True, text=True).stdout
    return [json.loads(line) for line in out.splitlines() if line.startswith("{")]


def hands_of(frame):
    if "hands" in frame:
        return frame["hands"]
    return [frame] if frame["found"] else []


def jitter(frames, key):
    js = [f[key] for f in frames[30:] if f["found"]]
    if len(js) < 2:
        return float("nan")
    sds = []
    for j in range(21):
        pts = [p[j] for p in js]
        mean = [sum(p[c] for p in pts) / len(pts) for c in range(3)]
        ms = sum(sum((p[c] - mean[c]) ** 2 for c in range(3)) for p in pts) / len(pts)
        sds.append(math.sqrt(ms))
    return sum(sds) / len(sds)


def mean_error(frames, key="truth_error_mm"):
    es = [h[key] for f in frames for h in hands_of(f) if key in h]
    return sum(es) / len(es) if es else float("nan"), es


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--build", default="build/release")
    ap.add_argument("--seeds", default="1,2,3")
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("extra", nargs="*")
    a = ap.parse_args()
    seeds = [int(s) for s in a.seeds.split(",")]
    n = a.frames
    base = "synth?speed=fast&frames={}&seed={}"
    per_frame = ["--no-track", "--filter", "none"]
    rows = []
    for seed in seeds:
        r = {"seed": seed}
        st = base.format(150, seed) + "&motion=static"
        f_def = run(a.build, st, a.extra)
        f_pf = run(a.build, st, per_frame + a.extra)
        r["jit_f"] = jitter(f_def, "joints")
        r["jit_raw"] = jitter(f_def, "joints_raw")
        r["jit_pf"] = jitter(f_pf, "joints")
        mv = base.format(n, seed)
        f_tr = run(a.build, mv, a.extra)
        f_nt = run(a.build, mv, per_frame + a.extra)
        r["mv_tr"], e_tr = mean_error(f_tr)
        r["mv_nt"], e_nt = mean_error(f_nt)
        r["mv_tr40"] = sum(e > 40 for e in e_tr) / max(1, len(e_tr))
        r["mv_nt40"] = sum(e > 40 for e in e_nt) / max(1, len(e_nt))
        fg = mv + "&motion=fingers"
        r["fg_tr"], _ = mean_error(run(a.build, fg, a.extra))
        r["fg_nt"], _ = mean_error(run(a.build, fg, per_frame + a.extra))
        r["p50_tr"] = statistics.median(f["total_us"] for f in f_tr)
        r["p50_nt"] = statistics.median(f["total_us"] for f in f_nt)
        f_left = run(a.build, mv + "&hand=left", a.extra)
        r["left_err"], _ = mean_error(f_left)
        r["left_frac"] = sum(1 for f in f_left for h in hands_of(f) if h["hand"] == "left") / n
        f_two = run(a.build, mv + "&hands=2", ["--hands", "2"] + a.extra)
        r["two_both"] = sum(1 for f in f_two if len(f["hands"]) == 2) / n
        owner = {}
        swaps = 0
        for f in f_two:
            for h in f["hands"]:
                t = h.get("truth_hand")
                if t is None:
                    continue
                if owner.setdefault(h["track_id"], t) != t:
                    swaps += 1
                    owner[h["track_id"]] = t
        r["two_swaps"] = swaps
        r["two_err"], _ = mean_error(f_two)
        f_leave = run(a.build, mv + "&leave=1", a.extra)
        back = next(i for i in range(1, len(f_leave))
                    if f_leave[i]["truth_hands"] > 0 and f_leave[i - 1]["truth_hands"] == 0)
        found = next((i for i in range(back, len(f_leave)) if f_leave[i]["found"]
                      and f_leave[i].get("truth_error_mm", 1e9) < 40), None)
        r["recover"] = (found - back) if found is not None else float("inf")
        away = [f for f in f_leave if f["truth_hands"] == 0]
        r["away_lost"] = sum(1 for f in away if not f["found"]) / max(1, len(away))
        rows.append(r)

    def show(label, key, fmt="{:8.2f}"):
        vals = [r[key] for r in rows]
        cells = "".join(fmt.format(v) for v in vals)
        print(f"{label:42s}{cells}{fmt.format(statistics.mean(vals))}")

    print(f"palmtree run on synth, 2 threads, {n} frames (static: 150); seeds " + a.seeds)
    print(f"{'':42s}" + "".join(f"{'seed ' + str(s):>8s}" for s in seeds) + f"{'mean':>8s}")
    show("jitter filtered (mm, target <= 1.0)", "jit_f")
    show("jitter raw, same run (mm)", "jit_raw")
    show("jitter per-frame --no-track --filter none", "jit_pf")
    show("moving: error tracked+filtered (mm)", "mv_tr")
    show("moving: error --no-track --filter none", "mv_nt")
    for r in rows:
        r["mv_ratio"] = r["mv_tr"] / r["mv_nt"]
        r["left_ratio"] = r["left_err"] / r["mv_nt"]
        r["left_ratio_tr"] = r["left_err"] / r["mv_tr"]
        r["p50_ratio"] = r["p50_tr"] / r["p50_nt"]
        r["fg_ratio"] = r["fg_tr"] / r["fg_nt"]
    show("moving: ratio (target <= 0.9)", "mv_ratio")
    show("moving: frames > 40 mm tracked", "mv_tr40")
    show("moving: frames > 40 mm per-frame", "mv_nt40")
    show("fingers: error tracked+filtered (mm)", "fg_tr")
    show("fingers: error --no-track --filter none", "fg_nt")
    show("fingers: ratio", "fg_ratio")
    show("left: error tracked+filtered (mm)", "left_err")
    show("left: ratio to the right hand's (<= 1.15)", "left_ratio_tr")
    show("left: frames reported left (>= 0.95)", "left_frac")
    show("two hands: frames with both (>= 0.95)", "two_both")
    show("two hands: identity swaps (0)", "two_swaps", "{:8.1f}")
    show("two hands: error (mm)", "two_err")
    show("leave: frames to recover (<= 2)", "recover", "{:8.0f}")
    show("leave: away frames reported lost", "away_lost")
    show("cost: p50 total_us tracked", "p50_tr", "{:8.0f}")
    show("cost: p50 total_us per-frame", "p50_nt", "{:8.0f}")
    show("cost: ratio (target <= 1)", "p50_ratio")


if __name__ == "__main__":
    sys.exit(main())
