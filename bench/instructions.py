#!/usr/bin/env python3
"""Instructions per frame (docs/runtime.md, "Instructions"): the runtime's cost as a stable
count, with the issue's target side by side, in one run of this script.

  bench/instructions.py [--build build/release] [--frames 10,40] [--seed 2000]
                        [--aarch64 build/cross/aarch64/palmtree] [--model M.ptm ...]
                        [--args "PROFILE OPTIONS" ...] [--synth-args "SYNTH OPTIONS"]

The frames: the held-out cross-model set (`palmtree synth --family cross`: another hand
surface, shapes and sensors than the bundled model's training), made once into a temporary
folder. `valgrind --tool=callgrind` runs `palmtree profile --dataset D --limit N --threads 1`
for the two frame counts; the difference divided by the difference of the counts cancels
start-up and model loading. Printed per frame:
  process     the whole command (as the issue measures it: with reading each frame's files)
  estimate    Estimator::estimate, the runtime alone
  per stage   the estimate's main parts (inclusive): the depth repair, segmentation, normals, the scale and
              wrist stages, the MCP stage, the palm refinement, the fingers; and across
              stages the forests' traversal and the mean shift
With --aarch64 (a cross-built palmtree), the same two runs under qemu-aarch64 with the
instruction-counting plugin (../shared/tools/qemu-insn) give the aarch64 figure.
With --model (repeatable), each model's figures in turn, on the same frames (default: the
bundled model). With --args (repeatable), each model's figures once per set of runtime options
given to `palmtree profile` (e.g. --args "" --args "--refine-passes 1": today's settings and one
refinement pass side by side). With --synth-args, more options for the frames' `palmtree synth`
(e.g. --synth-args="--clutter": whole scenes).
Target: at most 18 M instructions per frame on x86-64 and on aarch64.
"""
import argparse
import os
import re
import shlex
import shutil
import subprocess
import sys
import tempfile

TARGET = 18e6

# Inclusive cost of these functions (callgrind_annotate --inclusive=yes), by name prefix.
PARTS = [
    ("estimate", r"palmtree::Estimator::estimate\(palmtree::DepthView"),
    ("  depth repair", r"palmtree::repair_depth\("),
    ("  segment", r"palmtree::Segmenter::(run|rerun)\("),
    ("  normals", r"palmtree::PcaNormals::(prepare|compute_rows)\("),
    ("  hand score", r"palmtree::FramePrep::score_hand\("),
    ("  scale", r"palmtree::hand_scale\("),
    ("  wrist", r"palmtree::run_wrist_stage\("),
    ("  mcp", r"palmtree::run_mcp_stage\("),
    ("  palm refine", r"palmtree::refine_palm\("),
    ("  fingers", r"palmtree::(run_finger|resolve_fingers)\("),
    ("  gesture", r"palmtree::classify_gesture\("),
    ("  (traversal)", r"palmtree::evaluate_batch\("),
    ("  (mean shift)", r"palmtree::mean_shift\("),
    ("  (select)", r"palmtree::select_points\("),
]


def run(cmd, **kw):
    r = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, **kw)
    if r.returncode != 0:
        sys.exit(f"instructions.py: {' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    return r


def model_args(model):
    return ["--model", model] if model else []


def callgrind(palmtree, data, n, out, model="", extra=()):
    r = run(["valgrind", "--tool=callgrind", f"--callgrind-out-file={out}", palmtree, "profile",
             "--dataset", data, "--limit", str(n), "--threads", "1"] + model_args(model) +
            list(extra))
    total = int(re.search(r"Collected : (\d+)", r.stderr).group(1))
    ann = run(["callgrind_annotate", "--inclusive=yes", "--threshold=100", out]).stdout
    parts = {}
    for line in ann.splitlines():
        m = re.match(r"\s*([\d,]+)\s+\([^)]*\)\s+(.*)", line)
        if not m:
            continue
        cost = int(m.group(1).replace(",", ""))
        for name, pat in PARTS:
            if re.search(r"(^|:)" + pat, m.group(2)):
                parts[name] = parts.get(name, 0) + cost
    return total, parts


def qemu(palmtree, plugin, data, n, model="", extra=()):
    r = run(["qemu-aarch64", "-plugin", plugin, "-d", "plugin", "-L", "/usr/aarch64-linux-gnu",
             palmtree, "profile", "--dataset", data, "--limit", str(n), "--threads", "1"] +
            model_args(model) + list(extra))
    m = re.search(r"insns: (\d+)", r.stdout + r.stderr)
    if not m:
        sys.exit("instructions.py: no 'insns:' line from the qemu plugin")
    return int(m.group(1))


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--build", default="build/release")
    ap.add_argument("--frames", default="10,40")
    ap.add_argument("--seed", type=int, default=2000)
    ap.add_argument("--aarch64", default="")
    ap.add_argument("--model", action="append", default=[])
    ap.add_argument("--args", action="append", default=[])
    ap.add_argument("--synth-args", default="")
    a = ap.parse_args()
    n1, n2 = (int(x) for x in a.frames.split(","))
    palmtree = os.path.join(a.build, "palmtree")
    if shutil.which("valgrind") is None:
        sys.exit("instructions.py: valgrind is needed (apt-get install valgrind)")
    tmp = tempfile.mkdtemp(prefix="palmtree_insn_")
    try:
        data = os.path.join(tmp, "cross")
        run([palmtree, "synth", "--out", data, "--frames", str(n2), "--seed", str(a.seed),
             "--family", "cross"] + shlex.split(a.synth_args))
        for model, args in [(m, x) for m in a.model or [""] for x in a.args or [""]]:
            extra = shlex.split(args)
            t1, p1 = callgrind(palmtree, data, n1, os.path.join(tmp, "cg1"), model, extra)
            t2, p2 = callgrind(palmtree, data, n2, os.path.join(tmp, "cg2"), model, extra)
            d = n2 - n1
            print(f"model: {model or 'the bundled one'}" +
                  (f", profile options: {args}" if args else ""))
            print(f"instructions per frame, x86-64 (callgrind), {d} cross-model frames "
                  f"(seed {a.seed}{', synth ' + a.synth_args if a.synth_args else ''}), 1 thread: "
                  f"({n2} frames - {n1} frames) / {d}")
            print(f"{'part':<16} {'M/frame':>9} {'share':>7}")
            per = (t2 - t1) / d
            print(f"{'process':<16} {per / 1e6:9.2f} {'':>7}")
            est = (p2.get("estimate", 0) - p1.get("estimate", 0)) / d
            for name, _ in PARTS:
                v = (p2.get(name, 0) - p1.get(name, 0)) / d
                share = f"{100 * v / est:6.1f}%" if est > 0 else ""
                print(f"{name:<16} {v / 1e6:9.2f} {share:>7}")
            print(f"target: at most {TARGET / 1e6:.0f} M per frame: estimate {est / 1e6:.2f} M "
                  f"({'met' if est <= TARGET else 'NOT met'}), whole process {per / 1e6:.2f} M "
                  f"({'met' if per <= TARGET else 'NOT met'})")
            if a.aarch64:
                plugin = os.path.join(tmp, "libinsn.so")
                here = os.path.dirname(os.path.abspath(__file__))
                src = os.path.join(here, "..", "..", "shared", "tools", "qemu-insn", "insn.c")
                run(["gcc", "-shared", "-fPIC", "-O2", "-o", plugin, src])
                q1 = qemu(a.aarch64, plugin, data, n1, model, extra)
                q2 = qemu(a.aarch64, plugin, data, n2, model, extra)
                pq = (q2 - q1) / d
                print(f"aarch64 (qemu-insn), whole process: {pq / 1e6:.2f} M per frame "
                      f"({'met' if pq <= TARGET else 'NOT met'})")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
