// The SIMD lock-step traversal of a flat forest over probe texels (flat_forest.h, Traversal::
// kSimd), as a template over a SIMD backend of L lanes (simd.h's 4-lane ones; an 8-lane AVX2
// one in flat_forest_avx2.cpp). Private to runtime/src.
//
// Everything here has internal linkage (anonymous namespace) and touches raw arrays and
// builtins only, never an inline function of another header: the AVX2 translation unit is
// compiled with -mavx2, and a shared inline function compiled there could be the copy the
// linker keeps for every caller (running AVX2 code on a CPU without it).
//
// kTkGroups x L (point, tree) jobs ride in the lanes of kTkGroups vectors. Each step runs three
// passes over the groups, so one group's memory accesses overlap with the others' arithmetic:
// (1) read the lanes' nodes (scalar; a lane at a leaf writes its result and takes the next job,
// so lanes stay busy); (2) gather the features (one or two 16-byte records per lane,
// transposed), compute both probes of every lane in exactly features.h's order (probe_point,
// probe_pixel); (3) gather one 16-byte texel per probe, decide, step. Idle lanes (no jobs
// left) compute on feature 0 (lanes that never got a job, on node 0's) and never step; their
// values are ignored. Only operations the backends give bit for bit
// (simd.h) are used, so the leaves equal FlatForestView::evaluate_tree's.
#pragma once

#include <cstddef>
#include <cstdint>
#include <type_traits>

namespace palmtree {
namespace detail {

// What the kernel reads and writes (a plain aggregate: shared by the translation units).
struct TraversalInput {
  const std::uint32_t* nodes;       // 2 words per node: index, link (FlatNode)
  const std::uint32_t* tree_begin;  // trees + 1
  std::uint32_t trees;
  const float* features;  // the feature records (4 floats quantised, 8 exact); null if none
  std::uint32_t num_features;
  float offset_step;           // quantised and compact encodings
  const std::uint16_t* units;  // compact encoding: 8-byte units (flat_forest.h), else null
  const std::uint32_t* words;  // dense encoding: 4-byte words (flat_forest.h), else null
  float threshold_step;        // compact and dense encodings
  std::uint32_t kind_bits;     // compact and dense encodings: the forest's FeatureKind << 29
  const float* p;              // point i: p[3 i .. 3 i + 2], mm
  const float* R;              // frame of point i: R[9 i r_stride ..], column-major
  int r_stride;                // 0: one shared frame
  int n;                       // points
  float fx, fy, cx, cy;        // full-image intrinsics
  int u0, v0, width, height;   // buffer crop; width * height < 2^24
  const float* texels;         // 4 floats per buffer pixel
  std::uint32_t* leaf_out;     // n * trees: point i, tree t at i * trees + t
};

// The AVX2 kernel (8 lanes), in flat_forest_avx2.cpp, built on x86-64 only
// (PALMTREE_HAVE_AVX2_KERNEL); call only when the CPU has AVX2 (cpu_has_avx2()).
void run_traversal_avx2(const TraversalInput& in, int encoding);  // kTkExact, ...
bool cpu_has_avx2();

}  // namespace detail

namespace {

using detail::TraversalInput;

// The link word's fields (flat_forest.h's flat:: constants, repeated as plain values so that
// this header stays self-contained; flat_forest.cpp static_asserts they agree).
inline constexpr std::uint32_t kTkLeafBit = 1u << 31;
inline constexpr std::uint32_t kTkKindMask = 3u << 29;
inline constexpr std::uint32_t kTkOffsetMask = (1u << 29) - 1;
inline constexpr std::uint32_t kTkDepthKind = 1u << 29;      // FeatureKind::kDepthDifference << 29
inline constexpr std::uint32_t kTkDirectionKind = 2u << 29;  // kNormalDirection << 29
// The encodings (template argument of run_traversal).
inline constexpr int kTkExact = 0;      // FlatNode + FlatFeatureF32
inline constexpr int kTkQuantised = 1;  // FlatNode + FlatFeature
inline constexpr int kTkCompact = 2;    // 8-byte units, splits of 2 (flat_forest.h)
inline constexpr int kTkDense = 3;      // 4-byte words, splits of 3, int8 offsets (flat_forest.h)
inline constexpr std::uint16_t kTkUnitLeaf = 0x8000;
inline constexpr std::uint32_t kTkWordLeaf = 1u << 31;
inline constexpr float kTkNormalMiss = 2.0f;     // features.h kNormalMiss
inline constexpr float kTkMinProbeDepth = 1.0f;  // features.h kMinProbeDepth
inline constexpr float kTkBackground = 1000.0f;  // features.h kDepthBackgroundOffset
// Groups in flight, measured with bench_forest (mcp / wrist forest, AVX2): 3 groups 2.6x / 2.9x
// the training layout, 4 2.9x / 3.2x, 6 3.0x / 3.3x, 8 2.9x / 3.3x; prefetching the next
// features or the probed texels was no faster. About 5 KB of stack with 8 lanes.
inline constexpr int kTkGroups = 6;

template <class B>
struct TraversalGroup {
  static constexpr int L = B::kLanes;
  alignas(32) float st[12][L];        // per lane: p (3), then R row-major (9)
  alignas(32) std::int32_t cur[L];    // node index
  alignas(32) std::int32_t link[L];   // the current node's link word (kind, right offset)
  alignas(32) std::int32_t alive[L];  // -1: the lane holds a job, 0: idle
  alignas(32) std::int32_t at_a[L];   // byte offsets of the probed texels
  alignas(32) std::int32_t at_b[L];
  std::size_t job[L];
  const float* fp[L];
  typename B::m in_a, in_b;
  typename B::f thr;
  typename B::f rx, ry, rz, dlen;  // normal direction lanes: R delta2 and |delta2|
  std::uint32_t kinds;  // OR of the lanes' link words' kind bits: any depth / direction split?
};

// GCC 12 at -O3 removed calls to this kernel outright for some backends (its interprocedural
// analysis took them for side-effect free: the results go out through in.leaf_out, a pointer
// in a struct the caller builds on its stack). noipa keeps every caller from drawing such
// conclusions; the tests compare every backend's leaves with evaluate_tree's.
#if defined(__GNUC__) && !defined(__clang__)
#define PALMTREE_TRAVERSAL_NOIPA __attribute__((noipa))
#else
#define PALMTREE_TRAVERSAL_NOIPA
#endif

template <class B, int kEnc>
PALMTREE_TRAVERSAL_NOIPA void run_traversal(const TraversalInput& in) {
  constexpr bool kQuantised = kEnc == kTkQuantised;
  constexpr bool kCompact = kEnc == kTkCompact;
  constexpr bool kDense = kEnc == kTkDense;
  using f = typename B::f;
  using iv = typename B::i;
  using m = typename B::m;
  constexpr int L = B::kLanes;
  using Group = TraversalGroup<B>;
  const std::uint32_t trees = in.trees;
  const std::size_t total = static_cast<std::size_t>(in.n) * trees;
  std::size_t next = 0;  // the next job: point next_i, tree next_t
  std::size_t next_i = 0;
  std::uint32_t next_t = 0;
  int alive_lanes = 0;
  // Lanes whose job is done read feature 0, or this record when there is none.
  alignas(16) static constexpr float kNoFeature[8] = {};
  constexpr std::size_t kStride = kQuantised ? 4 : 8;  // floats per feature record
  const float* feat0 = !kCompact && !kDense && in.num_features > 0 ? in.features : kNoFeature;
  Group groups[kTkGroups];
  // Lane l of g takes the next job, or goes idle (stays where it is, never steps again).
  auto assign = [&](Group& g, int l) {
    if (next >= total) {
      if (g.alive[l] != 0) --alive_lanes;
      g.alive[l] = 0;
      return false;
    }
    if (g.alive[l] == 0) ++alive_lanes;
    g.alive[l] = -1;
    const std::size_t i = next_i;
    g.job[l] = next++;
    g.cur[l] = static_cast<std::int32_t>(in.tree_begin[next_t]);
    if (++next_t == trees) {
      next_t = 0;
      ++next_i;
    }
    const float* pp = in.p + 3 * i;
    const float* RR = in.R + 9 * i * static_cast<std::size_t>(in.r_stride);
    for (int c = 0; c < 3; ++c) g.st[c][l] = pp[c];
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 3; ++c) g.st[3 + 3 * r + c][l] = RR[r + 3 * c];
    return true;
  };
  for (Group& g : groups) {
    for (auto& row : g.st)
      for (float& x : row) x = 0.f;
    for (int l = 0; l < L; ++l) {
      g.cur[l] = g.link[l] = g.alive[l] = g.at_a[l] = g.at_b[l] = 0;
      g.job[l] = 0;
      g.fp[l] = feat0;
    }
    g.kinds = 0;
    for (int l = 0; l < L; ++l) assign(g, l);
  }

  const f fx = B::set1(in.fx), fy = B::set1(in.fy), cx = B::set1(in.cx), cy = B::set1(in.cy),
          u0 = B::set1(static_cast<float>(in.u0)), v0 = B::set1(static_cast<float>(in.v0)),
          half = B::set1(0.5f), wd = B::set1(static_cast<float>(in.width)),
          ht = B::set1(static_cast<float>(in.height)), zero = B::set1(0.f), one = B::set1(1.f),
          min_depth = B::set1(kTkMinProbeDepth), quarter = B::set1(0.25f),
          miss = B::set1(kTkNormalMiss), bg_off = B::set1(kTkBackground),
          step = B::set1(in.offset_step), thr_step = B::set1(in.threshold_step);
  const iv ones = B::set1_i(kDense ? 3 : kCompact ? 2 : 1);  // the left child's distance
  const iv offset_mask = B::set1_i(static_cast<std::int32_t>(kTkOffsetMask));
  const iv kind_mask = B::set1_i(static_cast<std::int32_t>(kTkKindMask));
  const iv depth_kind = B::set1_i(static_cast<std::int32_t>(kTkDepthKind));
  const iv direction_kind = B::set1_i(static_cast<std::int32_t>(kTkDirectionKind));
  const char* tex = reinterpret_cast<const char*>(in.texels);
  const std::uint32_t* nodes = in.nodes;
  const std::uint16_t* units = in.units;
  const std::uint32_t* words = in.words;

  while (alive_lanes > 0) {
    // (1) nodes; a lane at a leaf finishes its job and takes the next one.
    for (Group& g : groups) {
      std::uint32_t kinds = 0;
      if constexpr (kDense || kCompact) {
        // A node's first word (dense: a leaf's bit 31) or its unit's first u16 (compact: a
        // leaf's bit 15); a split's is its right offset (its kind is the forest's). The lane's
        // result is the leaf's word or unit.
        auto node = [&](std::int32_t i) {
          if constexpr (kDense)
            return reinterpret_cast<const float*>(words + i);
          else
            return reinterpret_cast<const float*>(units + 4 * static_cast<std::size_t>(i));
        };
        auto head = [&](const float* at) -> std::uint32_t {
          if constexpr (kDense)
            return *reinterpret_cast<const std::uint32_t*>(at);
          else
            return *reinterpret_cast<const std::uint16_t*>(at);
        };
        constexpr std::uint32_t kLeaf = kDense ? kTkWordLeaf : kTkUnitLeaf;
        for (int l = 0; l < L; ++l) {
          const float* at = node(g.cur[l]);
          if ((head(at) & kLeaf) != 0) [[unlikely]] {
            bool live = g.alive[l] != 0;
            while (live && (head(at) & kLeaf) != 0) {
              in.leaf_out[g.job[l]] = static_cast<std::uint32_t>(g.cur[l]);
              live = assign(g, l);
              at = node(g.cur[l]);
            }
            if (!live || (head(at) & kLeaf) != 0) {
              g.fp[l] = feat0;
              g.link[l] = 0;
              continue;
            }
          }
          g.fp[l] = at;
          g.link[l] = static_cast<std::int32_t>(head(at) | in.kind_bits);
        }
        g.kinds = in.kind_bits;
        continue;
      }
      for (int l = 0; l < L; ++l) {
        const std::uint32_t* nd = nodes + 2 * static_cast<std::size_t>(g.cur[l]);
        if ((nd[1] & kTkLeafBit) != 0) [[unlikely]] {
          bool live = g.alive[l] != 0;
          while (live && (nd[1] & kTkLeafBit) != 0) {
            in.leaf_out[g.job[l]] = nd[0];
            live = assign(g, l);
            nd = nodes + 2 * static_cast<std::size_t>(g.cur[l]);
          }
          if (!live || (nd[1] & kTkLeafBit) != 0) {
            g.fp[l] = feat0;
            g.link[l] = 0;
            continue;
          }
        }
        g.fp[l] = in.features + kStride * nd[0];
        g.link[l] = static_cast<std::int32_t>(nd[1]);
        kinds |= nd[1];
      }
      g.kinds = kinds & kTkKindMask;
    }
    if (alive_lanes == 0) break;

    // (2) features and probes.
    for (Group& g : groups) {
      f d1x, d1y, d1z, d2x, d2y, d2z, thr;
      if constexpr (kDense) {
        // 16 bytes a lane from the split's first word (12 bytes and the left child's first
        // word, unused): {offset}, {int16 threshold, d1x, d1y}, {d1z, d2x, d2y, d2z} (int8).
        f w[4];
        B::gather(g.fp, 0, w[0], w[1], w[2], w[3]);
        auto byte = [&](f x, auto shift) {
          constexpr int kShl = 24 - decltype(shift)::value;
          const iv xi = B::as_int(x);
          if constexpr (kShl == 0)
            return B::mul(B::to_float(B::template sra<24>(xi)), step);
          else
            return B::mul(B::to_float(B::template sra<24>(B::template shl<kShl>(xi))), step);
        };
        using S0 = std::integral_constant<int, 0>;
        using S8 = std::integral_constant<int, 8>;
        using S16 = std::integral_constant<int, 16>;
        using S24 = std::integral_constant<int, 24>;
        d1x = byte(w[1], S16{});
        d1y = byte(w[1], S24{});
        d1z = byte(w[2], S0{});
        d2x = byte(w[2], S8{});
        d2y = byte(w[2], S16{});
        d2z = byte(w[2], S24{});
        thr = B::mul(B::to_float(B::template sra<16>(B::template shl<16>(B::as_int(w[1])))),
                     thr_step);
      } else if constexpr (kQuantised || kCompact) {
        // 16 bytes a lane. Quantised: {d1x, d1y}, {d1z, d2x}, {d2y, d2z}, f32 threshold.
        // Compact (a split's own units): {offset, int16 threshold}, then the same three words.
        f w[4];
        B::gather(g.fp, 0, w[0], w[1], w[2], w[3]);
        auto lo = [&](f x) {
          return B::mul(B::to_float(B::template sra<16>(B::template shl<16>(B::as_int(x)))), step);
        };
        auto hi = [&](f x) { return B::mul(B::to_float(B::template sra<16>(B::as_int(x))), step); };
        constexpr int o = kCompact ? 1 : 0;  // the first offset word
        d1x = lo(w[o]);
        d1y = hi(w[o]);
        d1z = lo(w[o + 1]);
        d2x = hi(w[o + 1]);
        d2y = lo(w[o + 2]);
        d2z = hi(w[o + 2]);
        if constexpr (kCompact)
          thr = B::mul(B::to_float(B::template sra<16>(B::as_int(w[0]))), thr_step);
        else
          thr = w[3];
      } else {
        f unused;
        B::gather(g.fp, 0, d1x, d1y, d1z, d2x);
        B::gather(g.fp, 4, d2y, d2z, thr, unused);
      }
      g.thr = thr;
      const f px = B::load(g.st[0]), py = B::load(g.st[1]), pz = B::load(g.st[2]);
      const f r00 = B::load(g.st[3]), r01 = B::load(g.st[4]), r02 = B::load(g.st[5]);
      const f r10 = B::load(g.st[6]), r11 = B::load(g.st[7]), r12 = B::load(g.st[8]);
      const f r20 = B::load(g.st[9]), r21 = B::load(g.st[10]), r22 = B::load(g.st[11]);
      // rotate_offset, probe_point and probe_pixel, lane by lane. Lanes not in front of the
      // camera compute with depth 1 and are then selected away, as the scalar code's iz = 0.
      auto rotate = [&](f dx, f dy, f dz, f& rx, f& ry, f& rz) {
        rx = B::add(B::mul(r00, dx), B::add(B::mul(r01, dy), B::mul(r02, dz)));
        ry = B::add(B::mul(r10, dx), B::add(B::mul(r11, dy), B::mul(r12, dz)));
        rz = B::add(B::mul(r20, dx), B::add(B::mul(r21, dy), B::mul(r22, dz)));
      };
      auto probe = [&](f rx, f ry, f rz, m& inside, std::int32_t* at) {
        const f qx = B::add(px, rx);
        const f qy = B::add(py, ry);
        const f qz = B::add(pz, rz);
        const m front = B::ge(qz, min_depth);
        const f iz = B::div(one, B::max(qz, min_depth));
        const f fu = B::add(B::sub(B::add(B::mul(B::mul(fx, qx), iz), cx), u0), half);
        const f fv = B::add(B::sub(B::add(B::mul(B::mul(fy, qy), iz), cy), v0), half);
        inside = B::mand(B::mand(front, B::mand(B::ge(fu, zero), B::ge(fv, zero))),
                         B::mand(B::lt(fu, wd), B::lt(fv, ht)));
        // Pixel index iv * width + iu in float arithmetic, exact below 2^24 pixels, then the
        // texel's byte offset (16 bytes a texel).
        const f iu = B::to_float(B::trunc(B::keep(inside, fu)));
        const f ivf = B::to_float(B::trunc(B::keep(inside, fv)));
        B::store_i(at, B::template shl<4>(B::trunc(B::add(B::mul(ivf, wd), iu))));
      };
      f rx, ry, rz;
      rotate(d1x, d1y, d1z, rx, ry, rz);
      probe(rx, ry, rz, g.in_a, g.at_a);
      rotate(d2x, d2y, d2z, rx, ry, rz);
      probe(rx, ry, rz, g.in_b, g.at_b);
      if ((g.kinds & kTkDirectionKind) != 0) {
        g.rx = rx;
        g.ry = ry;
        g.rz = rz;
        g.dlen = B::sqrt(B::add(B::add(B::mul(d2x, d2x), B::mul(d2y, d2y)), B::mul(d2z, d2z)));
      }
    }

    // (3) texels, decisions, steps.
    for (Group& g : groups) {
      const float* ta[L];
      const float* tb[L];
      for (int l = 0; l < L; ++l) {
        ta[l] = reinterpret_cast<const float*>(tex + g.at_a[l]);
        tb[l] = reinterpret_cast<const float*>(tex + g.at_b[l]);
      }
      f ax, ay, az, ad, bx, by, bz, bd;
      B::gather(ta, 0, ax, ay, az, ad);
      B::gather(tb, 0, bx, by, bz, bd);
      // normal_difference on texels (the mask is folded into them).
      const f aa = B::add(B::add(B::mul(ax, ax), B::mul(ay, ay)), B::mul(az, az));
      const f bb = B::add(B::add(B::mul(bx, bx), B::mul(by, by)), B::mul(bz, bz));
      const m hit =
          B::mand(B::mand(g.in_a, g.in_b), B::mand(B::ge(aa, quarter), B::ge(bb, quarter)));
      const f dot = B::add(B::add(B::mul(ax, bx), B::mul(ay, by)), B::mul(az, bz));
      f v = B::select(hit, dot, miss);
      const iv link = B::load_i(g.link);
      if ((g.kinds & kTkDirectionKind) != 0) {
        // normal_direction_value: probe a's normal along R delta2, over |delta2|.
        const f dd = B::add(B::add(B::mul(ax, g.rx), B::mul(ay, g.ry)), B::mul(az, g.rz));
        const m len_ok = B::gt(g.dlen, zero);
        const m hit_a = B::mand(B::mand(g.in_a, B::ge(aa, quarter)), len_ok);
        const f dv = B::select(hit_a, B::div(dd, B::select(len_ok, g.dlen, one)), miss);
        v = B::select(B::ieq(B::iand(link, kind_mask), direction_kind), dv, v);
      }
      if ((g.kinds & kTkDepthKind) != 0) {
        // depth_difference: misses read the background p.z + 1000 mm.
        const f bg = B::add(B::load(g.st[2]), bg_off);
        const f da = B::select(B::mand(g.in_a, B::gt(ad, zero)), ad, bg);
        const f db = B::select(B::mand(g.in_b, B::gt(bd, zero)), bd, bg);
        v = B::select(B::ieq(B::iand(link, kind_mask), depth_kind), B::sub(da, db), v);
      }
      // Left child i + 1 when v < threshold, else i + offset; idle lanes stay.
      const iv stride = B::select_i(B::lt(v, g.thr), ones, B::iand(link, offset_mask));
      B::store_i(g.cur, B::iadd(B::load_i(g.cur), B::iand(stride, B::load_i(g.alive))));
    }
  }
}

}  // namespace
}  // namespace palmtree
