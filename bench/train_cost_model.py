#!/usr/bin/env python3
"""The cost model of one data-parallel training run (docs/training.md, "Cost model").

Calibrated on bench/train_mpi.sh's command (800 frames, 2 trees, depth 12, 23 stages, 1 thread
per rank) at 1, 2 and 4 (oversubscribed) ranks on this 2-core machine; predicts the paper-size
run: MSRA's 76,500 frames, 5 trees per stage, depth 20, 17 stages.

  T(R) = (P / R + S) / (t e) + calls alpha(R) + bytes(R) / bandwidth
  bytes(R) = B0 + B1 / R   (reductions, pivots, decisions and votes; gathered records)

Usage: bench/train_cost_model.py T1 T2 T4 C2 C4 CALLS2 BYTES2_MIB BYTES4_MIB
  (wall seconds at 1, 2, 4 ranks; rank 0's seconds in collectives at 2 and 4 ranks; its
  collective calls and MiB sent at 2 ranks; MiB sent at 4 ranks: the figures `palmtree train`
  prints at the end.)

Configurations: 1 thread per rank, one rank per core, 16 ranks sharing a node's 10 GB/s link
(0.6 GB/s each); or one rank per node with 16 threads at 80 % and the link to itself.
"""
import math
import sys

T1, T2, T4, C2, C4, CALLS2, B2, B4 = map(float, sys.argv[1:9])
B2 *= 2**20
B4 *= 2**20
# Compute: sharded P and replicated S, by least squares on the three runs' compute time per
# rank (wall minus rank 0's time in collectives; 4 ranks share 2 cores: half of it each).
rows = [(1.0, 1.0, T1), (0.5, 1.0, T2 - C2), (0.25, 1.0, (T4 - C4) / 2.0)]
sxx = sum(a * a for a, _, _ in rows)
sx = sum(a for a, _, _ in rows)
n = len(rows)
sxy = sum(a * y for a, _, y in rows)
sy = sum(y for _, _, y in rows)
P = (n * sxy - sx * sy) / (n * sxx - sx * sx)
S = max(0.0, (sy - P * sx) / n)
beta_here = C2 / B2  # s per byte here (shared memory, waiting included)
B1 = 4.0 * (B2 - B4)
B0 = B2 - B1 / 2.0
print(f"calibration: sharded compute P = {P:.1f} s, replicated S = {S:.1f} s per rank, "
      f"bytes sent per rank {B0 / 2**20:.0f} MiB + {B1 / 2**20:.0f} MiB / R, "
      f"{CALLS2:.0f} collectives, {beta_here * 1e9:.2f} ns per byte here (waiting included)")
for R, T, C in ((1, T1, 0.0), (2, T2, C2), (4, T4, C4)):
    cores = min(R, 2)
    pred = (P / R + S) * R / cores + (B0 + B1 / R) * beta_here * (R > 1)
    print(f"  {R} ranks: model {pred:5.1f} s, measured {T:5.1f} s")

# Paper size against the calibration run.
frames = 76500 / 800
trees = 5 / 2
stages = 17 / 23
levels = 20 / 12
nodes = frames * trees * stages             # trees bounded by the leaf size, not the depth
work = nodes * levels                       # every sample once per level (an upper bound)
P_m, S_m = P * work, S * nodes
B0_m, B1_m = B0 * nodes, B1 * work
calls_m = CALLS2 * nodes
print(f"\npaper size: 76,500 frames, 5 trees, depth 20, 17 stages: x{work:.0f} the calibration's"
      f" work, x{nodes:.0f} its nodes; {P_m / 3600:.1f} h of sharded compute on one thread")
print("20 us x log2(R) per collective; bandwidth per rank as given")
print(f"{'ranks':>6} {'threads':>7} {'GB/s':>5} {'compute':>9} {'sent/rank':>10} {'network':>8}"
      f" {'latency':>8} {'total':>8}")
for R in (8, 32, 128):
    for threads, eff, bw in ((1, 1.0, 0.6e9), (16, 0.8, 10e9)):
        comp = (P_m / R + S_m) / (threads * eff)
        byts = B0_m + B1_m / R
        net = byts / bw
        lat = calls_m * 20e-6 * math.ceil(math.log2(R))
        tot = comp + net + lat
        print(f"{R:>6} {threads:>7} {bw / 1e9:>5.1f} {comp / 60:>8.1f}m {byts / 2**30:>8.1f}Gi"
              f" {net / 60:>7.1f}m {lat / 60:>7.1f}m {tot / 60:>7.1f}m")
