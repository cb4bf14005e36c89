#include <palmtree/segment.h>

#include <Eigen/Eigenvalues>
#include <algorithm>
#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>

namespace palmtree {
namespace {

constexpr std::int32_t kIneligible = -2;
constexpr std::int32_t kEligible = -1;
constexpr std::int32_t kFlying = -3;  // measured and in range, but a flying pixel (step 1)

struct Blob {
  int size = 0;
  double area_px = 0;  // sum of z^2 over the pixels: metric area = area_px / (fx fy)
  float near = std::numeric_limits<float>::infinity();
  int near_index = -1;
  float far = -std::numeric_limits<float>::infinity();  // its farthest depth
  // Within the tracking region (SegmentRoi): pixels, and the nearest of them.
  int roi_px = 0;
  float roi_near = std::numeric_limits<float>::infinity();
  int roi_near_index = -1;
  int u_min = 1 << 30, v_min = 1 << 30, u_max = -1, v_max = -1;  // its pixels' box
};

bool in_roi(const SegmentRoi* r, int u, int v, float z) {
  return r != nullptr && u >= r->u_min && u <= r->u_max && v >= r->v_min && v <= r->v_max &&
         z >= r->z_min && z <= r->z_max;
}

// The 4-neighbours of pixel i = v * w + u; -1 off the image.
void neighbours4(int i, int u, int v, int w, int h, int nb[4]) {
  nb[0] = u > 0 ? i - 1 : -1;
  nb[1] = u + 1 < w ? i + 1 : -1;
  nb[2] = v > 0 ? i - w : -1;
  nb[3] = v + 1 < h ? i + w : -1;
}

// Neighbours with these depths belong to one component (both in range).
bool joins(float a, float b, float jump) { return std::fabs(a - b) < jump; }

// The component of seed: the eligible pixels joined to it through 4-neighbours whose depths
// differ by less than jump, each labelled `label`. A scanline fill: a pixel taken from the stack
// grows into the run of its row's pixels joined to it left and right, and each pixel of the run
// puts the pixel above and below on the stack when they join it and are eligible, one a run of
// them joined to each other. Every pixel is labelled when it is first reached, so the stack
// holds each at most once (at most w * h entries). The blob's figures do not depend on the order:
// the nearest pixel is the first in raster order of those at the least depth.
Blob fill(const float* d, std::int32_t* labels, std::int32_t* stack, int w, int h, int seed,
          std::int32_t label, float jump, const SegmentRoi* roi = nullptr) {
  Blob b;
  int top = 0;
  labels[seed] = label;
  stack[top++] = seed;
  while (top > 0) {
    const int s = stack[--top];
    const int v = s / w, us = s - v * w;
    const float* row = d + static_cast<std::ptrdiff_t>(v) * w;
    std::int32_t* lab = labels + static_cast<std::ptrdiff_t>(v) * w;
    // The run through s: left and right while the next pixel is eligible and joins.
    int u0 = us, u1 = us;
    while (u0 > 0 && lab[u0 - 1] == kEligible && joins(row[u0 - 1], row[u0], jump)) {
      lab[--u0] = label;
    }
    while (u1 + 1 < w && lab[u1 + 1] == kEligible && joins(row[u1 + 1], row[u1], jump)) {
      lab[++u1] = label;
    }
    const int n = u1 - u0 + 1;
    b.size += n;
    b.u_min = std::min(b.u_min, u0);
    b.u_max = std::max(b.u_max, u1);
    b.v_min = std::min(b.v_min, v);
    b.v_max = std::max(b.v_max, v);
    for (int u = u0; u <= u1; ++u) {
      const float di = row[u];
      b.area_px += static_cast<double>(di) * di;
      b.far = std::max(b.far, di);
      const int i = v * w + u;
      if (di < b.near || (di == b.near && i < b.near_index)) {
        b.near = di;
        b.near_index = i;
      }
      if (roi != nullptr && in_roi(roi, u, v, di)) {
        ++b.roi_px;
        if (di < b.roi_near || (di == b.roi_near && i < b.roi_near_index)) {
          b.roi_near = di;
          b.roi_near_index = i;
        }
      }
    }
    // The rows above and below: a new stack entry for each pixel there that joins the run's
    // pixel beside it, unless it joins the entry just put left of it (its run will reach it).
    for (int dv = -1; dv <= 1; dv += 2) {
      const int vv = v + dv;
      if (vv < 0 || vv >= h) continue;
      const float* r2 = d + static_cast<std::ptrdiff_t>(vv) * w;
      std::int32_t* l2 = labels + static_cast<std::ptrdiff_t>(vv) * w;
      int last = -2;  // the column of the last pixel put on the stack from this row
      for (int u = u0; u <= u1; ++u) {
        if (l2[u] != kEligible || !joins(r2[u], row[u], jump)) continue;
        if (last == u - 1 && joins(r2[u], r2[u - 1], jump)) {
          last = u;  // (reached from there: left unlabelled for that run to take)
          continue;
        }
        l2[u] = label;
        stack[top++] = vv * w + u;
        last = u;
      }
    }
  }
  return b;
}

// Calls f(i, u, v) for the pixels of the box [u0, u1] x [v0, v1] of a w-wide frame in raster
// order (the order of a whole-frame pass).
template <class F>
void for_box(int u0, int u1, int v0, int v1, int w, F&& f) {
  for (int v = v0; v <= v1; ++v)
    for (int u = u0; u <= u1; ++u) f(static_cast<std::size_t>(v) * w + u, u, v);
}

}  // namespace

std::size_t Segmenter::scratch_bytes(int max_width, int max_height) {
  if (max_width <= 0 || max_height <= 0) return 0;
  const std::size_t n = static_cast<std::size_t>(max_width) * max_height;
  return (2 * n + kAxisBins) * sizeof(std::int32_t);
}

bool Segmenter::init(void* scratch, std::size_t bytes, int max_width, int max_height,
                     const SegmentParams& params) {
  labels_ = queue_ = hist_ = nullptr;
  max_w_ = max_h_ = 0;
  last_ = Kept{};
  if (scratch == nullptr || max_width <= 0 || max_height <= 0) return false;
  if (max_width > (1 << 14) || max_height > (1 << 14)) return false;
  if (reinterpret_cast<std::uintptr_t>(scratch) % alignof(std::int32_t) != 0) return false;
  if (bytes < scratch_bytes(max_width, max_height)) return false;
  const std::size_t n = static_cast<std::size_t>(max_width) * max_height;
  auto* base = static_cast<std::int32_t*>(scratch);
  labels_ = base;
  queue_ = base + n;
  hist_ = base + 2 * n;
  max_w_ = max_width;
  max_h_ = max_height;
  params_ = params;
  return true;
}

SegmentResult Segmenter::run(const DepthView& view, std::uint8_t* mask_out, bool flip_end,
                             const SegmentRoi* roi, std::uint8_t* component_out,
                             const std::uint8_t* exclude) {
  SegmentResult res;
  last_ = Kept{};
  const int w = view.width();
  const int h = view.height();
  if (labels_ == nullptr || w <= 0 || h <= 0 || w > max_w_ || h > max_h_) return res;
  const std::size_t n = static_cast<std::size_t>(w) * h;
  if (mask_out != nullptr) std::memset(mask_out, 0, n);
  if (component_out != nullptr) std::memset(component_out, 0, n);
  if (view.depth == nullptr || mask_out == nullptr) return res;
  const float* d = view.depth;
  const SegmentParams& P = params_;
  const float fxfy = view.K.fx * view.K.fy;

  // --- 1. components over all measured pixels ----------------------------------------------
  // (Two branch-free loops, so that each vectorises.)
  const float zlo = P.min_depth, zhi = P.max_depth;
  for (std::size_t i = 0; i < n; ++i)
    labels_[i] = (d[i] >= zlo) & (d[i] <= zhi) ? kEligible : kIneligible;
  if (exclude != nullptr)
    for (std::size_t i = 0; i < n; ++i) labels_[i] = exclude[i] ? kIneligible : labels_[i];
  // Flying pixels: a pixel whose depth lies between its two neighbours along a row or a column,
  // more than flying_step from each, is a mixed measurement at a depth edge (ToF sensors), not
  // a surface. They join no component (a chain of them would join a hand to the surface behind
  // it); those beside the kept blob are given back to it in step 2.
  int n_flying = 0;
  if (P.flying_step > 0.f && w >= 3 && h >= 3) {
    const float t = P.flying_step;
    // (Branch-free, so that a block's tests vectorise.)
    auto between = [t](float a, float c, float b) {
      const float lo = c - a, hi = b - c;
      return (a > 0.f) & (b > 0.f) & ((std::min(lo, hi) > t) | (std::max(lo, hi) < -t));
    };
    auto test = [&](const float* r, std::int32_t* l, int u) {
      const bool fly = (between(r[u - 1], r[u], r[u + 1]) | between(r[u - w], r[u], r[u + w])) &
                       (l[u] == kEligible);
      n_flying += fly;
      l[u] = fly ? kFlying : l[u];
    };
    for (int v = 1; v + 1 < h; ++v) {
      const float* r = d + static_cast<std::size_t>(v) * w;
      std::int32_t* l = labels_ + static_cast<std::size_t>(v) * w;
      int u = 1;
      // Blocks of 8 without an eligible pixel are skipped at once (the background of a hand).
      for (; u + 8 < w; u += 8) {
        int any = 0;
        for (int k = 0; k < 8; ++k) any |= l[u + k] == kEligible;
        if (!any) continue;
        for (int k = 0; k < 8; ++k) test(r, l, u + k);
      }
      for (; u + 1 < w; ++u) test(r, l, u);
    }
  }
  std::int32_t next = 0;
  std::int32_t best = -1;
  Blob best_blob;
  const double small_area = static_cast<double>(P.small_area_fraction) * P.min_area * fxfy;
  // The largest small blobs (not sizeable, but with min_pixels and small_area), by area, the
  // first found first on a tie: the largest is the hand when no blob is sizeable, and one lying
  // more than front_margin in front of the sizeable blob is (below).
  constexpr int kFront = 8;
  std::int32_t front[kFront];
  Blob front_blob[kFront];
  int n_front = 0;
  for (std::size_t i = 0; i < n; ++i) {
    // Blocks of 8 without an eligible pixel are skipped at once (a vectorised test).
    if ((i & 7) == 0 && i + 8 <= n) {
      int any = 0;
      for (int k = 0; k < 8; ++k) any |= labels_[i + k] == kEligible;
      if (!any) {
        i += 7;
        continue;
      }
    }
    if (labels_[i] != kEligible) continue;
    const Blob b = fill(d, labels_, queue_, w, h, static_cast<int>(i), next, P.max_jump, roi);
    // Sizeable: enough pixels and enough metric (fronto-parallel) area, each pixel counting
    // z^2 / (fx fy) mm^2, so an oblique hand reaching toward the camera still qualifies.
    const bool sizeable = b.size >= P.min_pixels && b.area_px >= P.min_area * fxfy;
    if (roi != nullptr) {
      // Tracking: the sizeable blob with the most pixels in the region (the nearer on a tie),
      // its band taken from its nearest pixel in the region.
      if (sizeable && b.roi_px >= P.min_pixels &&
          (b.roi_px > best_blob.roi_px ||
           (b.roi_px == best_blob.roi_px && b.roi_near < best_blob.roi_near))) {
        best = next;
        best_blob = b;
      }
    } else if (sizeable && b.near < best_blob.near) {
      best = next;
      best_blob = b;
    }
    if (!sizeable && P.small_area_fraction > 0.f && b.size >= P.min_pixels &&
        b.area_px >= small_area) {
      // Kept in order of area, the largest first (the smallest drops out of a full list).
      int k = -1;
      if (n_front < kFront)
        k = n_front++;
      else if (b.area_px > front_blob[kFront - 1].area_px)
        k = kFront - 1;
      if (k >= 0) {
        for (; k > 0 && front_blob[k - 1].area_px < b.area_px; --k) {
          front[k] = front[k - 1];
          front_blob[k] = front_blob[k - 1];
        }
        front[k] = next;
        front_blob[k] = b;
      }
    }
    ++next;
  }
  if (best < 0 && roi == nullptr && n_front > 0) {
    best = front[0];
    best_blob = front_blob[0];
  } else if (best >= 0 && roi == nullptr && P.front_margin > 0.f) {
    // A hand held close in front of a scene (a body, a table, a wall) can show less than
    // min_area, or fall apart where a finger occludes the palm by more than max_jump: the
    // largest small blob lying more than front_margin in front of the sizeable one is taken.
    for (int k = 0; k < n_front; ++k)
      if (front_blob[k].near < best_blob.near - P.front_margin) {
        best = front[k];
        best_blob = front_blob[k];
        break;
      }
  }
  if (best < 0) return res;
  res.near_depth = best_blob.near;

  // --- 2. depth band within that component ------------------------------------------------
  // From here on only the component's box is read and written: every pixel of it lies there.
  // Outside the box the labels keep step 1's values (component ids and kIneligible, never
  // kEligible, so no fill leaves the box), and no later pass looks at them. Later passes know
  // the kept blob by its label alone, and other labels in the box are never it.
  int bu0 = best_blob.u_min, bu1 = best_blob.u_max, bv0 = best_blob.v_min, bv1 = best_blob.v_max;
  auto in_box = [&](auto&& f) { for_box(bu0, bu1, bv0, bv1, w, f); };
  const float zmax = best_blob.near + P.band;
  std::int32_t keep = -1;
  int keep_size = 0;
  if (best_blob.far <= zmax) {
    // The whole component lies within the band: it is the band's one component (the same pixels
    // joined the same way, filled from the same first pixel), kept with step 1's label.
    if (component_out != nullptr)
      in_box([&](std::size_t i, int, int) { component_out[i] = labels_[i] == best ? 1 : 0; });
    keep = best;
    keep_size = best_blob.size;
  } else {
    in_box([&](std::size_t i, int, int) {
      const bool in_best = labels_[i] == best;
      if (component_out != nullptr) component_out[i] = in_best ? 1 : 0;
      labels_[i] = (in_best && d[i] <= zmax) ? kEligible
                   : labels_[i] == kFlying   ? kFlying
                                             : kIneligible;
    });
    next = 0;
    std::int32_t largest = -1;
    int largest_size = 0;
    double keep_area = 0;
    in_box([&](std::size_t i, int, int) {
      if (labels_[i] != kEligible) return;
      const Blob b = fill(d, labels_, queue_, w, h, static_cast<int>(i), next, P.max_jump);
      if (b.size > largest_size) {
        largest_size = b.size;
        largest = next;
      }
      if (labels_[best_blob.near_index] == next) {
        keep = next;
        keep_size = b.size;
        keep_area = b.area_px;
      }
      ++next;
    });
    if (keep < 0 || keep_size < P.min_pixels || keep_area < P.min_area * fxfy) {
      keep = largest;
      keep_size = largest_size;
    }
  }
  if (keep < 0) return res;
  // The flying pixels within the band beside the kept blob are given back to it (one pixel deep,
  // as the blob would have had them without step 1's test); the box grows by a pixel for them.
  if (n_flying > 0) {
    const int u0 = std::max(0, bu0 - 1), u1 = std::min(w - 1, bu1 + 1);
    const int v0 = std::max(0, bv0 - 1), v1 = std::min(h - 1, bv1 + 1);
    // The new ring's pixels hold step 1's labels: none of them is of the kept blob.
    auto clear = [&](int u, int v) {
      std::int32_t& l = labels_[static_cast<std::size_t>(v) * w + u];
      if (l != kFlying) l = kIneligible;
    };
    for (int u = u0; u <= u1; ++u) {
      if (v0 < bv0) clear(u, v0);
      if (v1 > bv1) clear(u, v1);
    }
    for (int v = bv0; v <= bv1; ++v) {
      if (u0 < bu0) clear(u0, v);
      if (u1 > bu1) clear(u1, v);
    }
    // Queued first, then given back: one given back does not put its neighbour beside the blob.
    // (The blob's pixels lie in the box as it was; past it the labels are step 1's.)
    auto kept = [&](int u, int v) {
      return u >= bu0 && u <= bu1 && v >= bv0 && v <= bv1 &&
             labels_[static_cast<std::size_t>(v) * w + u] == keep;
    };
    int added = 0;
    for (int v = v0; v <= v1; ++v)
      for (int u = u0; u <= u1; ++u) {
        const int i = v * w + u;
        if (labels_[i] != kFlying || d[i] > zmax) continue;
        if (kept(u - 1, v) || kept(u + 1, v) || kept(u, v - 1) || kept(u, v + 1))
          queue_[added++] = i;
      }
    for (int k = 0; k < added; ++k) labels_[queue_[k]] = keep;
    keep_size += added;
    bu0 = u0;
    bu1 = u1;
    bv0 = v0;
    bv1 = v1;
  }
  res.blob_pixels = keep_size;
  last_ = Kept{view.depth, w, h, keep, bu0, bu1, bv0, bv1, zmax, res.near_depth, keep_size};
  return finish(view, mask_out, flip_end);
}

SegmentResult Segmenter::rerun(const DepthView& view, std::uint8_t* mask_out, bool flip_end) {
  const int w = view.width(), h = view.height();
  if (mask_out != nullptr && w > 0 && h > 0 && w <= max_w_ && h <= max_h_)
    std::memset(mask_out, 0, static_cast<std::size_t>(w) * h);
  if (labels_ == nullptr || mask_out == nullptr || last_.depth == nullptr ||
      view.depth != last_.depth || w != last_.w || h != last_.h)
    return {};
  return finish(view, mask_out, flip_end);
}

SegmentResult Segmenter::finish(const DepthView& view, std::uint8_t* mask_out, bool flip_end) {
  SegmentResult res;
  res.near_depth = last_.near;
  res.blob_pixels = last_.size;
  const int w = last_.w, h = last_.h;
  const float* d = view.depth;
  const SegmentParams& P = params_;
  const std::int32_t keep = last_.label;
  const float zmax = last_.zmax;
  auto in_box = [&](auto&& f) { for_box(last_.u0, last_.u1, last_.v0, last_.v1, w, f); };

  // --- 3. main axis and forearm trim ----------------------------------------------------------
  const Intrinsics& K = view.K;
  Eigen::Vector3d s1 = Eigen::Vector3d::Zero();
  Eigen::Matrix3d s2 = Eigen::Matrix3d::Zero();
  int cnt = 0;
  // Each box row's first and last column of the blob, kept in queue_ (free once the components
  // are filled): the passes after this one visit only those spans, in the same order, so they
  // see the same pixels in the same order as over the whole box.
  std::int32_t* span = queue_;
  for (int v = last_.v0; v <= last_.v1; ++v) {
    std::int32_t* sv = span + 2 * static_cast<std::ptrdiff_t>(v - last_.v0);
    sv[0] = last_.u1 + 1;
    sv[1] = last_.u0 - 1;
  }
  in_box([&](std::size_t i, int u, int v) {
    if (labels_[i] != keep) return;
    std::int32_t* sv = span + 2 * static_cast<std::ptrdiff_t>(v - last_.v0);
    sv[0] = std::min(sv[0], u);
    sv[1] = u;
    const Eigen::Vector3d p =
        K.backproject(static_cast<float>(u), static_cast<float>(v), d[i]).cast<double>();
    s1 += p;
    s2 += p * p.transpose();
    ++cnt;
  });
  auto in_spans = [&](auto&& f) {
    for (int v = last_.v0; v <= last_.v1; ++v) {
      const std::int32_t* sv = span + 2 * static_cast<std::ptrdiff_t>(v - last_.v0);
      for (int u = sv[0]; u <= sv[1]; ++u) f(static_cast<std::size_t>(v) * w + u, u, v);
    }
  };
  const Eigen::Vector3d c = s1 / cnt;
  const Eigen::Matrix3d cov = s2 / cnt - c * c.transpose();
  Eigen::SelfAdjointEigenSolver<Eigen::Matrix3d> eig;
  eig.computeDirect(cov);
  Eigen::Vector3f a = eig.eigenvectors().col(2).cast<float>();
  if (!a.allFinite() || a.squaredNorm() < 0.5f) a = Eigen::Vector3f(0.0f, -1.0f, 0.0f);
  a.normalize();
  const Eigen::Vector3f cf = c.cast<float>();

  float t_keep_lo = -std::numeric_limits<float>::infinity();
  float t_keep_hi = std::numeric_limits<float>::infinity();
  Eigen::Vector3f tip_axis = a;
  if (P.trim_forearm && cnt > 0) {
    constexpr float kBin = 5.0f;
    constexpr float kT0 = -kBin * kAxisBins / 2;
    std::fill(hist_, hist_ + kAxisBins, 0);
    in_spans([&](std::size_t i, int u, int v) {
      if (labels_[i] != keep) return;
      const float t =
          (K.backproject(static_cast<float>(u), static_cast<float>(v), d[i]) - cf).dot(a);
      const int b = std::clamp(static_cast<int>(std::floor((t - kT0) / kBin)), 0, kAxisBins - 1);
      ++hist_[b];
    });
    const int q = std::max(1, cnt / 100);
    int acc = 0, blo = 0, bhi = kAxisBins - 1;
    for (int b = 0; b < kAxisBins; ++b) {
      acc += hist_[b];
      if (acc >= q) {
        blo = b;
        break;
      }
    }
    acc = 0;
    for (int b = kAxisBins - 1; b >= 0; --b) {
      acc += hist_[b];
      if (acc >= q) {
        bhi = b;
        break;
      }
    }
    const float t_lo = kT0 + kBin * blo;
    const float t_hi = kT0 + kBin * (bhi + 1);
    if (t_hi - t_lo > P.hand_length) {
      // An end leaves the view where it touches the image border, or where the band cut it: a
      // neighbour outside the band that step 1 joined to the blob (measured, in range, a step
      // below max_jump), i.e. the surface goes on more than `band` behind the nearest point.
      int border_lo = 0, border_hi = 0, cut_lo = 0, cut_hi = 0, n_lo = 0, n_hi = 0;
      double z_lo = 0.0, z_hi = 0.0;
      const int m = P.border_margin;
      in_spans([&](std::size_t i, int u, int v) {
        if (labels_[i] != keep) return;
        const float t =
            (K.backproject(static_cast<float>(u), static_cast<float>(v), d[i]) - cf).dot(a);
        const bool lo = t < t_lo + P.end_slice;
        const bool hi = t > t_hi - P.end_slice;
        if (!lo && !hi) return;
        const bool border = u < m || v < m || u >= w - m || v >= h - m;
        bool cut = false;
        int nb[4];
        neighbours4(static_cast<int>(i), u, v, w, h, nb);
        for (int j : nb)
          cut = cut ||
                (j >= 0 && d[j] > zmax && d[j] <= P.max_depth && joins(d[j], d[i], P.max_jump));
        if (lo) {
          ++n_lo;
          z_lo += d[i];
          border_lo += border;
          cut_lo += cut;
        }
        if (hi) {
          ++n_hi;
          z_hi += d[i];
          border_hi += border;
          cut_hi += cut;
        }
      });
      constexpr int kTouch = 3;
      const bool leaves_lo = border_lo >= kTouch || cut_lo >= kTouch;
      const bool leaves_hi = border_hi >= kTouch || cut_hi >= kTouch;
      bool arm_hi;
      if (leaves_hi != leaves_lo) {
        arm_hi = leaves_hi;
      } else {
        const double mz_lo = n_lo > 0 ? z_lo / n_lo : 0.0;
        const double mz_hi = n_hi > 0 ? z_hi / n_hi : 0.0;
        arm_hi = mz_hi >= mz_lo;
      }
      if (flip_end) arm_hi = !arm_hi;
      if (arm_hi) {
        t_keep_hi = t_lo + P.hand_length;
        tip_axis = -a;
      } else {
        t_keep_lo = t_hi - P.hand_length;
        tip_axis = a;
      }
      res.trimmed = true;
    } else {
      // Untrimmed: orient the axis toward the nearer end (a guess, documented as such).
      tip_axis = a.z() > 0.0f ? Eigen::Vector3f(-a) : a;
    }
  }
  res.axis = tip_axis;

  // --- 4. output ----------------------------------------------------------------------------
  Eigen::Vector3d sum = Eigen::Vector3d::Zero();
  int kept = 0;
  int umin = w, vmin = h, umax = -1, vmax = -1;
  in_spans([&](std::size_t i, int u, int v) {
    if (labels_[i] != keep) return;
    const Eigen::Vector3f p = K.backproject(static_cast<float>(u), static_cast<float>(v), d[i]);
    const float t = (p - cf).dot(a);
    if (t < t_keep_lo || t > t_keep_hi) return;
    mask_out[i] = 1;
    sum += p.cast<double>();
    ++kept;
    umin = std::min(umin, u);
    umax = std::max(umax, u);
    vmin = std::min(vmin, v);
    vmax = std::max(vmax, v);
  });
  if (kept == 0) return res;
  res.found = true;
  res.pixels = kept;
  res.centroid = (sum / kept).cast<float>();
  res.u_min = umin;
  res.v_min = vmin;
  res.u_max = umax;
  res.v_max = vmax;
  return res;
}

}  // namespace palmtree
