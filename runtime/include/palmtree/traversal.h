// How the runtime's trees are traversed: the choice of kernel shared by the FCRF forests
// (flat_forest.h, evaluate_batch / add_votes_batch) and the normal tree (normal_tree.h,
// NormalTreeParams). Every choice gives the same leaves.
#pragma once

#include <cstdint>

namespace palmtree {

//  kAuto: kSimd where the inputs allow it (forests: when FeatureContext::texels is set), else
//    kLanes;
//  kLanes: a fixed batch of lanes in lock-step, scalar arithmetic (forests: flat::kLanes
//    (point, tree) lanes with the next nodes, features and probed pixels prefetched, reading
//    the context's normals/depth/mask; the normal tree: 16 pixels stepped max_depth times);
//  kSimd: jobs in SIMD lanes, a lane taking the next job as soon as it reaches a leaf (forests:
//    reads the texels, one 16-byte gather per probe, and falls back to kLanes without them and
//    for buffers of 2^24 pixels or more). 8 AVX2 lanes on x86-64 CPUs that have AVX2, else as
//    kSimd4;
//  kSimd4: the same kernel on simd.h's 4-lane native backend (SSE2 / NEON);
//  kSimdScalar: the same kernel on simd.h's scalar reference backend (tests, benchmarks).
enum class Traversal : std::uint8_t { kAuto, kLanes, kSimd, kSimd4, kSimdScalar };

// The backend kSimd runs on this machine: "avx2", "sse2", "neon" or "scalar".
const char* simd_traversal_name();

}  // namespace palmtree
