// The SIMD lock-step traversal of one normal tree (normal_tree.h) over a frame's pixels, as a
// template over a SIMD backend of L lanes (simd.h's 4-lane ones; an 8-lane AVX2 one in
// flat_forest_avx2.cpp). Private to runtime/src.
//
// As traversal_kernel.h (and for the same reason: the AVX2 translation unit includes it), it
// has internal linkage and touches raw arrays and builtins only, never an inline function of
// another header.
//
// kNtGroups x L pixels ride in the lanes of kNtGroups vectors; a lane that reaches a leaf
// writes the leaf index and takes the next pixel, so no lane idles while pixels are left (the
// 16-lane loop of normal_tree.cpp steps every lane max_depth times). Each step runs three passes
// over the groups, so one group's loads overlap the others' arithmetic: (1) read the lanes'
// nodes (scalar; leaves retire here); (2) both probe positions of every lane, in exactly
// normal_tree_feature's arithmetic (round(off * s) as int(off * s + 4096.5) - 4096, then the
// box test and the index in the probe image, exact in float below 2^24); (3) load the two
// probes, decide, step. Only operations the backends give bit for bit (simd.h) are used, so
// the leaves equal the scalar traversal's.
#pragma once

#include <cstddef>
#include <cstdint>

namespace palmtree {
namespace detail {

// What the kernel reads and writes (a plain aggregate: shared by the translation units).
struct NormalTreeInput {
  const std::uint32_t* nodes;  // the tree's nodes, 3 words each (NormalTreeNode)
  const float* probe;          // probe[0]: background; the box's P(q) from probe[1], row-major
  int width, height;           // the box; width * height < 2^24
  const std::int32_t* u;       // pixel i: box coordinates u[i], v[i] and pixels per offset
  const std::int32_t* v;       // step sx[i], sy[i] (NormalTreePixel), |s| <= 2048 / 127
  const float* sx;
  const float* sy;
  int n;                    // pixels
  std::uint32_t* leaf_out;  // pixel i's leaf index
};

// The AVX2 instance (8 lanes), in flat_forest_avx2.cpp (PALMTREE_HAVE_AVX2_KERNEL); call only
// when the CPU has AVX2 (cpu_has_avx2(), traversal_kernel.h).
void run_normal_tree_avx2(const NormalTreeInput& in);
bool cpu_has_avx2();

}  // namespace detail

namespace {

using detail::NormalTreeInput;

inline constexpr std::uint32_t kNtLeafFlag = 0x80000000u;  // ntree::kLeafFlag
// Groups in flight: 2, 4 and 8 measured alike with bench_normals (AVX2); AVX2 hardware gathers
// for the nodes and probes were slower on the development CPU than these scalar loads.
inline constexpr int kNtGroups = 4;

template <class B>
struct NormalTreeGroup {
  static constexpr int L = B::kLanes;
  alignas(32) std::int32_t cur[L];    // node index
  alignas(32) std::int32_t right[L];  // the current node's right child
  alignas(32) std::int32_t off[L];    // its four int8 offsets
  alignas(32) float thr[L];           // its threshold
  alignas(32) std::int32_t u[L];
  alignas(32) std::int32_t v[L];
  alignas(32) float sx[L];
  alignas(32) float sy[L];
  alignas(32) std::int32_t alive[L];  // -1: the lane holds a pixel, 0: idle
  alignas(32) std::int32_t at_a[L];   // probe indices
  alignas(32) std::int32_t at_b[L];
  std::int32_t job[L];
};

#if defined(__GNUC__) && !defined(__clang__)
#define PALMTREE_NT_NOIPA __attribute__((noipa))  // see traversal_kernel.h's noipa
#else
#define PALMTREE_NT_NOIPA
#endif

template <class B>
PALMTREE_NT_NOIPA void run_normal_tree(const NormalTreeInput& in) {
  using f = typename B::f;
  using iv = typename B::i;
  using m = typename B::m;
  constexpr int L = B::kLanes;
  using Group = NormalTreeGroup<B>;
  const std::uint32_t* nodes = in.nodes;
  int next = 0;
  int alive_lanes = 0;
  Group groups[kNtGroups];
  // Lane l of g takes the next pixel at the root, or goes idle (never steps again).
  auto assign = [&](Group& g, int l) {
    if (next >= in.n) {
      if (g.alive[l] != 0) --alive_lanes;
      g.alive[l] = 0;
      return false;
    }
    if (g.alive[l] == 0) ++alive_lanes;
    g.alive[l] = -1;
    g.job[l] = next;
    g.cur[l] = 0;
    g.u[l] = in.u[next];
    g.v[l] = in.v[next];
    g.sx[l] = in.sx[next];
    g.sy[l] = in.sy[next];
    ++next;
    return true;
  };
  for (Group& g : groups) {
    for (int l = 0; l < L; ++l) {
      g.cur[l] = g.right[l] = g.off[l] = g.alive[l] = g.at_a[l] = g.at_b[l] = 0;
      g.u[l] = g.v[l] = g.job[l] = 0;
      g.thr[l] = g.sx[l] = g.sy[l] = 0.f;
    }
    for (int l = 0; l < L; ++l) assign(g, l);
  }

  const f round_bias = B::set1(4096.5f), zero = B::set1(0.f),
          wd = B::set1(static_cast<float>(in.width)), ht = B::set1(static_cast<float>(in.height)),
          one = B::set1(1.f);
  const iv unbias = B::set1_i(-4096), ones = B::set1_i(1), all = B::set1_i(-1);
  const float* probe = in.probe;

  while (alive_lanes > 0) {
    // (1) nodes; a lane at a leaf writes it and takes the next pixel.
    for (Group& g : groups) {
      for (int l = 0; l < L; ++l) {
        const std::uint32_t* nd = nodes + 3 * static_cast<std::size_t>(g.cur[l]);
        if ((nd[2] & kNtLeafFlag) != 0) [[unlikely]] {
          bool live = g.alive[l] != 0;
          while (live && (nd[2] & kNtLeafFlag) != 0) {
            in.leaf_out[g.job[l]] = nd[2] & ~kNtLeafFlag;
            live = assign(g, l);
            nd = nodes + 3 * static_cast<std::size_t>(g.cur[l]);
          }
          if (!live || (nd[2] & kNtLeafFlag) != 0) {  // idle: probe the box origin, never step
            g.off[l] = 0;
            g.right[l] = g.cur[l];
            continue;
          }
        }
        float t;
        __builtin_memcpy(&t, nd, 4);
        g.thr[l] = t;
        g.off[l] = static_cast<std::int32_t>(nd[1]);
        g.right[l] = static_cast<std::int32_t>(nd[2]);
      }
    }
    if (alive_lanes == 0) break;

    // (2) probe positions: x + round(off * s), as normal_tree_feature.
    for (Group& g : groups) {
      const iv w = B::load_i(g.off);
      const f sx = B::load(g.sx), sy = B::load(g.sy);
      const iv u = B::load_i(g.u), v = B::load_i(g.v);
      auto rnd = [&](iv o, f s) {
        return B::iadd(B::trunc(B::add(B::mul(B::to_float(o), s), round_bias)), unbias);
      };
      auto at = [&](iv du, iv dv, std::int32_t* out) {
        const f pu = B::to_float(B::iadd(u, du)), pv = B::to_float(B::iadd(v, dv));
        const m inside = B::mand(B::mand(B::ge(pu, zero), B::ge(pv, zero)),
                                 B::mand(B::lt(pu, wd), B::lt(pv, ht)));
        // 1 + pv * width + pu, exact in float below 2^24; 0 (the background) outside the box.
        B::store_i(out, B::trunc(B::keep(inside, B::add(B::add(B::mul(pv, wd), pu), one))));
      };
      at(rnd(B::template sra<24>(B::template shl<24>(w)), sx),
         rnd(B::template sra<24>(B::template shl<16>(w)), sy), g.at_a);
      at(rnd(B::template sra<24>(B::template shl<8>(w)), sx), rnd(B::template sra<24>(w), sy),
         g.at_b);
    }

    // (3) probes, decisions, steps.
    for (Group& g : groups) {
      alignas(32) float a[L];
      alignas(32) float b[L];
      for (int l = 0; l < L; ++l) {
        a[l] = probe[g.at_a[l]];
        b[l] = probe[g.at_b[l]];
      }
      const f feat = B::sub(B::load(a), B::load(b));
      const iv cur = B::load_i(g.cur);
      // Left child cur + 1 when the feature is below the threshold, else the right child;
      // idle lanes stay.
      const iv nxt =
          B::select_i(B::lt(feat, B::load(g.thr)), B::iadd(cur, ones), B::load_i(g.right));
      B::store_i(g.cur, B::select_i(B::ieq(B::load_i(g.alive), all), nxt, cur));
    }
  }
}

}  // namespace
}  // namespace palmtree
