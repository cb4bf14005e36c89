#include <palmtree/flat_forest.h>
#include <palmtree/pipeline.h>

#include "pose_chain.h"

#include <algorithm>
#include <chrono>
#include <cmath>

namespace palmtree {

namespace {

using Clock = std::chrono::steady_clock;
float micros_since(Clock::time_point t0) {
  return std::chrono::duration<float, std::micro>(Clock::now() - t0).count();
}

bool forest_ok(const StageForest& f, std::uint32_t joints) { return f.validate(joints); }

bool finite3(const Eigen::Vector3f& v) { return v.allFinite(); }

// Mean-shifts the votes of each joint of the forest (bandwidth in units of the hand's scale).
void shift_votes(const StageForest& f, const StageSettings& s, float scale, StageScratch& sc,
                 JointEstimate* out) {
  MeanShiftParams mp;
  mp.bandwidth = s.bandwidth_mm * scale;
  mp.tolerance *= scale;
  for (std::uint32_t k = 0; k < f.num_joints(); ++k) {
    const VoteBuffer& b = sc.buffers[k];
    const MeanShiftResult r = mean_shift(b.data, b.count, mp);
    out[k].pos = r.mode;
    out[k].confidence = r.confidence();
    out[k].valid = r.valid;
  }
}

void clear_votes(StageScratch& sc, std::uint32_t joints) {
  for (std::uint32_t k = 0; k < joints && k < sc.buffers.size(); ++k) sc.buffers[k].clear();
}

}  // namespace

namespace {
// A stage's n selected points sc.p[0..n) (frames R, r_stride) vote at the hand's scale
// (ctx.scale: points scaled in, votes back to mm) and each joint's votes are mean-shifted.
void vote_and_shift(const StageForest& f, const FeatureContext& ctx, const Eigen::Matrix3f* R,
                    int r_stride, int n, const StageSettings& s, StageScratch& sc,
                    JointEstimate* out) {
  scale_points(sc.p.data(), n, ctx.scale);
  cast_votes(f, ctx, sc.p.data(), R, r_stride, n, sc.buffers.data());
  unscale_votes(sc.buffers.data(), f.num_joints(), ctx.scale);
  shift_votes(f, s, ctx.scale, sc, out);
}
}  // namespace

void scale_points(Eigen::Vector3f* p, int n, float scale) {
  if (scale == 1.f) return;
  for (int i = 0; i < n; ++i) p[i] = scaled_point(p[i], scale);
}

void unscale_votes(VoteBuffer* buffers, std::uint32_t joints, float scale) {
  if (scale == 1.f) return;
  for (std::uint32_t k = 0; k < joints; ++k)
    for (int i = 0; i < buffers[k].count; ++i) buffers[k].data[i].pos *= scale;
}

void cast_votes(const StageForest& f, const FeatureContext& ctx, const Eigen::Vector3f* p,
                const Eigen::Matrix3f* R, int r_stride, int n, VoteBuffer* buffers) {
  if (f.flat != nullptr) {
    add_votes_batch(*f.flat, ctx, p, R, r_stride, n, buffers);
    return;
  }
  for (int i = 0; i < n; ++i)
    add_votes(f.tree, ctx, p[i], R[static_cast<std::size_t>(i) * r_stride], buffers);
}

bool StageForest::only_kind(FeatureKind kind) const {
  const auto k = static_cast<std::uint32_t>(kind);
  if (flat != nullptr) {
    if (flat->compact() || flat->dense()) return flat->kind == kind;  // one kind a forest
    for (std::uint32_t i = 0; i < flat->num_nodes; ++i)
      if (!flat->nodes[i].is_leaf() && flat->nodes[i].kind() != k) return false;
    return true;
  }
  for (std::uint32_t i = 0; i < tree.num_nodes; ++i)
    if (!tree.nodes[i].is_leaf() && tree.nodes[i].kind != k) return false;
  return true;
}

std::uint32_t StageForest::num_trees() const {
  return flat != nullptr ? flat->num_trees : tree.num_trees;
}
std::uint32_t StageForest::num_joints() const {
  return flat != nullptr ? flat->num_joints : tree.num_joints;
}
bool StageForest::validate(std::uint32_t joints) const {
  if (flat != nullptr) return flat->num_joints == joints && flat->num_trees > 0 && flat->validate();
  return tree.nodes != nullptr && tree.num_joints == joints && tree.num_trees > 0 &&
         tree.validate();
}

std::uint32_t PoseModelView::max_trees() const {
  std::uint32_t t = std::max(wrist.num_trees(), mcp.num_trees());
  for (int k = 0; k < kNumFingers; ++k)
    t = std::max(
        {t, pip[k].num_trees(), dip[k].num_trees(), tip[k].num_trees(), finger[k].num_trees()});
  for (const StageForest& f : refine) t = std::max(t, f.num_trees());
  for (const StageForest& f : tip_refine) t = std::max(t, f.num_trees());
  return std::max({t, scale.num_trees(), hand_class.num_trees(), gesture.num_trees()});
}

int PoseModelView::max_points() const {
  return std::max({wrist_s.max_points, mcp_s.max_points, pip_s.max_points, dip_s.max_points,
                   tip_s.max_points, finger_s.max_points,
                   has_refine() || has_tip_refine() ? refine_s.max_points : 1,
                   scale_norm ? kScalePoints : 1, has_gesture() ? gesture_s.max_points : 1, 1});
}

bool PoseModelView::validate() const {
  if (!forest_ok(wrist, 1) || !forest_ok(mcp, 5)) return false;
  // Refinement: all six forests or none.
  for (const StageForest& f : refine)
    if (has_refine() ? !forest_ok(f, 1) : !f.empty()) return false;
  for (const StageForest& f : tip_refine)  // and all five fingertip forests or none
    if (has_tip_refine() ? !forest_ok(f, 1) : !f.empty()) return false;
  if (scale_norm ? !forest_ok(scale, 1) : !scale.empty()) return false;
  // The hand classifier reads depth only (FramePrep runs it before the normals exist).
  if (has_hand_class() &&
      (!forest_ok(hand_class, 1) || !hand_class.only_kind(FeatureKind::kDepthDifference)))
    return false;
  if (!(hand_check.points >= 1 && hand_check.points <= (1 << 16))) return false;
  if (!(wrist_cut_mm >= 0.f && wrist_cut_mm <= 500.f) || (wrist_cut_mm > 0.f && !has_hand_class()))
    return false;
  if (has_gesture() && !forest_ok(gesture, kNumGestures)) return false;
  for (const auto& g : gesture_template)
    for (const auto& t : g)
      if (!finite3(t)) return false;
  if (finger_mode == FingerMode::kClassify && !has_gesture()) return false;
  if (finger_mode != FingerMode::kProgressive && finger_mode != FingerMode::kWhole &&
      finger_mode != FingerMode::kClassify)
    return false;
  for (int k = 0; k < kNumFingers; ++k) {
    if (finger_mode == FingerMode::kProgressive) {
      if (!forest_ok(pip[k], 1) || !forest_ok(dip[k], 1) || !forest_ok(tip[k], 1)) return false;
    } else if (finger_mode == FingerMode::kWhole && !forest_ok(finger[k], 3)) {
      return false;
    }
    if (!std::isfinite(finger_angle[k])) return false;
    for (const auto& f : fallback[k])
      if (!finite3(f)) return false;
  }
  for (const auto& t : palm_template)
    if (!finite3(t)) return false;
  if (normal_method == NormalMethod::kTree &&
      (normal_tree == nullptr || !verify_normal_tree(normal_tree, normal_tree_bytes).ok()))
    return false;
  const StageSettings* all[] = {&wrist_s, &pip_s,    &mcp_s,    &dip_s,
                                &tip_s,   &finger_s, &refine_s, &gesture_s};
  for (const StageSettings* s : all)
    if (s->max_points < 1 || s->max_points > (1 << 16) || !(s->bandwidth_mm > 0.f) ||
        !(s->radius_mm >= 0.f))
      return false;
  return std::isfinite(pip_lateral_limit) && pip_lateral_limit >= 0.f;
}

namespace {
// The points of pts[0, n) in the image rows a ball (centre, radius) can reach: [*lo, *hi).
// A point within radius of centre has y in [c.y - r, c.y + r] and z in [c.z - r, c.z + r], so
// its row v = fy y / z + cy lies between the extremes of y / z over those corners; two rows of
// margin cover the rounding of backproject. Pixel indices are the context's buffer's (a crop's
// row v - v0 at (v - v0) * width). The whole list when the ball reaches z <= 1 mm.
void ball_rows(const HandPoint* pts, int n, const Eigen::Vector3f& centre, float radius,
               const FeatureContext& c, int* lo, int* hi) {
  *lo = 0;
  *hi = n;
  const float z0 = centre.z() - radius, z1 = centre.z() + radius;
  const float y0 = centre.y() - radius, y1 = centre.y() + radius;
  if (!(z0 > 1.f) || !std::isfinite(z1) || !std::isfinite(y0) || !std::isfinite(y1) ||
      c.width <= 0 || !(c.K.fy > 0.f))
    return;
  const float tmin = std::min(y0 / z0, y0 / z1), tmax = std::max(y1 / z0, y1 / z1);
  const float vmin = std::floor(c.K.fy * tmin + c.K.cy) - 2.f - static_cast<float>(c.v0);
  const float vmax = std::ceil(c.K.fy * tmax + c.K.cy) + 2.f - static_cast<float>(c.v0);
  if (!(vmin < 1e7f) || !(vmax > -1e7f)) return;
  const long long w = c.width;
  const long long first = static_cast<long long>(std::max(vmin, 0.f)) * w;
  const long long last = (static_cast<long long>(std::max(vmax, -1.f)) + 1) * w;  // exclusive
  auto by_pixel = [](const HandPoint& h, long long p) { return h.pixel < p; };
  *lo = static_cast<int>(std::lower_bound(pts, pts + n, first, by_pixel) - pts);
  *hi = static_cast<int>(std::lower_bound(pts + *lo, pts + n, last, by_pixel) - pts);
}
}  // namespace

namespace {
// The evenly strided choice of up to `budget` of the points in [lo, hi) that `eligible` keeps:
// eligible point number floor((j + 0.5) * count / budget).
// (Inlined into select_points, so that each use is compiled with its own test: a call per
// selection cost the stages a third more instructions.)
template <class Eligible>
[[gnu::always_inline]] inline int strided_choice(const HandPoint* pts, int lo, int hi, int budget,
                                                 int* out, int* scratch, int cap,
                                                 Eligible eligible) {
  int count = 0;
  if (scratch != nullptr && cap > 0) {
    for (int i = lo; i < hi; ++i) {
      if (!eligible(pts[i])) continue;
      if (count < cap) scratch[count] = i;
      ++count;
    }
  } else {
    for (int i = lo; i < hi; ++i) count += eligible(pts[i]) ? 1 : 0;
  }
  if (count == 0) return 0;
  const int take = std::min(count, budget);
  if (scratch != nullptr && count <= cap) {
    // The eligible points are all in the scratch: the choice is read from it.
    for (int j = 0; j < take; ++j) out[j] = scratch[((2LL * j + 1) * count) / (2LL * take)];
    return take;
  }
  int j = 0, seen = 0;
  long long next = static_cast<long long>(count) / (2LL * take);
  for (int i = lo; i < hi && j < take; ++i) {
    if (!eligible(pts[i])) continue;
    if (seen == next) {
      out[j++] = i;
      next = ((2LL * j + 1) * count) / (2LL * take);
    }
    ++seen;
  }
  return j;
}
}  // namespace

int select_points(const HandPoint* pts, int n, PointFilter filter, const Eigen::Vector3f& centre,
                  float radius, int budget, int* out, const FeatureContext* rows,
                  const Eigen::Vector4f* half, int* scratch, int scratch_cap) {
  if (budget <= 0 || n <= 0) return 0;
  const float r2 = radius * radius;
  auto eligible = [&](const HandPoint& h) {
    if (filter == PointFilter::kEdge && !h.edge) return false;
    if (filter == PointFilter::kInterior && h.edge) return false;
    return radius <= 0.f || (h.p - centre).squaredNorm() <= r2;
  };
  if (rows != nullptr && filter == PointFilter::kAll && radius <= 0.f && half == nullptr) {
    // Every point eligible: the strided choice below, computed directly.
    const int take = std::min(n, budget);
    for (int j = 0; j < take; ++j) out[j] = static_cast<int>(((2LL * j + 1) * n) / (2LL * take));
    return take;
  }
  int lo = 0, hi = n;
  if (rows != nullptr && radius > 0.f) ball_rows(pts, n, centre, radius, *rows, &lo, &hi);
  if (half == nullptr)
    return strided_choice(pts, lo, hi, budget, out, scratch, scratch_cap, eligible);
  // (Its own loop: the half-space test would slow every stage's selection.)
  const Eigen::Vector3f hn = half->head<3>();
  const float hw = half->w();
  return strided_choice(pts, lo, hi, budget, out, scratch, scratch_cap,
                        [&](const HandPoint& h) { return hn.dot(h.p) + hw <= 0.f && eligible(h); });
}

void StageScratch::reserve(int joints, int capacity, int max_points) {
  votes.assign(static_cast<std::size_t>(joints) * capacity, Vote{});
  buffers.resize(static_cast<std::size_t>(joints));
  for (int k = 0; k < joints; ++k)
    buffers[k] = VoteBuffer(votes.data() + static_cast<std::size_t>(k) * capacity, capacity);
  indices.assign(static_cast<std::size_t>(max_points), 0);
  p.assign(static_cast<std::size_t>(max_points), Eigen::Vector3f::Zero());
  values.assign(static_cast<std::size_t>(max_points), 0.f);
  R.assign(static_cast<std::size_t>(max_points), Eigen::Matrix3f::Identity());
  eligible.assign(static_cast<std::size_t>(kEligibleScratch), 0);
}

LocalFrame wrist_point_frame(const HandPoint& h) { return wrist_frame(h.n); }
LocalFrame mcp_point_frame(const HandPoint& h, const Eigen::Vector3f& wrist) {
  return mcp_frame(h.n, h.p, wrist);
}

namespace {
// The points pts[idx[i]], i in [lo, hi), whose frame_of(point) is valid, with those frames,
// into p[0..k) and R[0..k); returns k.
template <class FrameOf>
int collect_frames(const HandPoint* pts, const int* idx, int lo, int hi, FrameOf frame_of,
                   Eigen::Vector3f* p, Eigen::Matrix3f* R) {
  int k = 0;
  for (int i = lo; i < hi; ++i) {
    const HandPoint& h = pts[idx[i]];
    const LocalFrame fr = frame_of(h);
    if (!fr.valid) continue;
    p[k] = h.p;
    R[k++] = fr.R;
  }
  return k;
}
}  // namespace

int mcp_frames(const HandPoint* pts, const int* idx, int lo, int hi, const Eigen::Vector3f& wrist,
               Eigen::Vector3f* p, Eigen::Matrix3f* R) {
  return collect_frames(
      pts, idx, lo, hi, [&](const HandPoint& h) { return mcp_point_frame(h, wrist); }, p, R);
}

int run_wrist_stage(const StageForest& f, const FeatureContext& ctx, const HandPoint* pts, int n,
                    const StageSettings& s, StageScratch& sc, JointEstimate* out) {
  const int budget = std::min<int>(s.max_points, static_cast<int>(sc.indices.size()));
  const int m = sc.select(pts, n, PointFilter::kEdge, Eigen::Vector3f::Zero(), 0.f, budget, &ctx);
  clear_votes(sc, f.num_joints());
  const int k =
      collect_frames(pts, sc.indices.data(), 0, m, wrist_point_frame, sc.p.data(), sc.R.data());
  vote_and_shift(f, ctx, sc.R.data(), 1, k, s, sc, out);
  return m;
}

int run_mcp_stage(const StageForest& f, const FeatureContext& ctx, const HandPoint* pts, int n,
                  const Eigen::Vector3f& wrist, const StageSettings& s, StageScratch& sc,
                  JointEstimate* out, const Eigen::Vector4f* half) {
  const int budget = std::min<int>(s.max_points, static_cast<int>(sc.indices.size()));
  const int m =
      sc.select(pts, n, PointFilter::kInterior, wrist, s.radius_mm * ctx.scale, budget, &ctx, half);
  clear_votes(sc, f.num_joints());
  const int k = mcp_frames(pts, sc.indices.data(), 0, m, wrist, sc.p.data(), sc.R.data());
  vote_and_shift(f, ctx, sc.R.data(), 1, k, s, sc, out);
  return m;
}

int run_shared_frame_stage(const StageForest& f, const FeatureContext& ctx, const HandPoint* pts,
                           int n, const Eigen::Vector3f& centre, const Eigen::Matrix3f& R,
                           const StageSettings& s, StageScratch& sc, JointEstimate* out) {
  const int budget = std::min<int>(s.max_points, static_cast<int>(sc.indices.size()));
  const int m = sc.select(pts, n, PointFilter::kAll, centre, s.radius_mm * ctx.scale, budget, &ctx);
  clear_votes(sc, f.num_joints());
  for (int i = 0; i < m; ++i) sc.p[i] = pts[sc.indices[i]].p;
  vote_and_shift(f, ctx, &R, 0, m, s, sc, out);
  return m;
}

JointEstimate second_mode(VoteBuffer& votes, const Eigen::Vector3f& first, float bandwidth_mm,
                          float separation_mm, float min_support) {
  JointEstimate out;
  const float min_d2 = separation_mm * separation_mm;
  if (!(min_d2 > 0.f) || !std::isfinite(min_d2)) return out;
  float total = 0.f, far_weight = 0.f;
  int far = 0;
  for (int i = 0; i < votes.count; ++i) {
    const Vote v = votes.data[i];
    if (!(v.weight > 0.f) || !std::isfinite(v.weight)) continue;  // as mean_shift ignores them
    total += v.weight;
    if ((v.pos - first).squaredNorm() > min_d2) {
      votes.data[far++] = v;
      far_weight += v.weight;
    }
  }
  if (far == 0 || !(total > 0.f)) return out;
  // A mode's support (kernel peak 1) is at most the weight of the votes it is taken from.
  if (far_weight < min_support * total) return out;
  MeanShiftParams mp;
  mp.bandwidth = bandwidth_mm;
  const MeanShiftResult r = mean_shift(votes.data, far, mp);
  out.pos = r.mode;
  out.confidence = r.valid ? r.support / total : 0.f;
  out.valid = r.valid;
  return out;
}

JointEstimate mode_near(const VoteBuffer& votes, const Eigen::Vector3f& seed, float bandwidth_mm,
                        int max_iterations) {
  JointEstimate out;
  if (!(bandwidth_mm > 0.f) || !std::isfinite(bandwidth_mm)) return out;
  MeanShiftParams mp;
  mp.bandwidth = bandwidth_mm;
  mp.max_iterations = max_iterations;
  const MeanShiftResult r = mean_shift_from(votes.data, votes.count, seed, mp);
  if (!r.valid) return out;
  out.pos = r.mode;
  out.confidence = r.confidence();
  out.valid = true;
  return out;
}

JointEstimate alternative_wrist(VoteBuffer& votes, const Eigen::Vector3f& first,
                                const StageSettings& s, float separation) {
  return second_mode(votes, first, s.bandwidth_mm, separation * s.bandwidth_mm);
}

float mean_confidence(const std::array<float, kNumJoints>& confidence) {
  float s = 0;
  for (float c : confidence) s += c;
  return s / kNumJoints;
}

PalmPose fit_palm(const PoseModelView& m, const Eigen::Vector3f& wrist, const JointEstimate* mcp) {
  Eigen::Vector3f src[6], dst[6];
  float w[6];
  src[0] = m.palm_template[0];
  dst[0] = wrist;
  w[0] = 1.f;
  for (int k = 0; k < 5; ++k) {
    src[k + 1] = m.palm_template[k + 1];
    dst[k + 1] = mcp[k].pos;
    w[k + 1] = mcp[k].valid ? std::max(mcp[k].confidence, 0.05f) : 0.f;
  }
  RigidFit fit = fit_rigid(src, dst, w, 6, true);
  const float s_lo = m.scale_norm ? kHandScaleMin : 0.8f,
              s_hi = m.scale_norm ? kHandScaleMax : 1.25f;
  if (fit.valid && (fit.s < s_lo || fit.s > s_hi)) {
    // Implausible scale: keep the rotation of a rigid fit and the template's own size.
    fit = fit_rigid(src, dst, w, 6, false);
  }
  PalmPose out;
  if (!fit.valid) {
    // Too few usable MCPs: place the template facing the camera, fingers up, at the wrist.
    fit.R = palm_frame(wrist, wrist + Eigen::Vector3f(0, -1, 0), camera_toward()).R;
    fit.s = 1.f;
    fit.t = wrist - fit.R * m.palm_template[0];
  }
  for (int k = 0; k < 5; ++k) out.mcp[k] = fit.apply(m.palm_template[k + 1]);
  out.wrist = fit.apply(m.palm_template[0]);
  out.frame = palm_frame(out.wrist, out.mcp[kMiddle], fit.R.col(2));
  out.frame.valid = out.frame.valid && fit.valid;
  out.scale = fit.s;
  out.rms = fit.rms;
  return out;
}

FeatureContext palm_context(const PoseModelView& m, const FeatureContext& ctx,
                            const PalmPose& palm) {
  FeatureContext c = ctx;
  if (m.scale_norm) c.scale = palm.frame.valid ? palm.scale : 1.f;
  return c;
}

float hand_scale(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                 StageScratch& sc) {
  if (!m.scale_norm || m.scale.empty()) return 1.f;
  FeatureContext c = ctx;
  c.scale = 1.f;
  const int budget = std::min(
      {kScalePoints, static_cast<int>(sc.indices.size()), static_cast<int>(sc.values.size())});
  const int sel = sc.select(pts, n, PointFilter::kEdge, Eigen::Vector3f::Zero(), 0.f, budget, &ctx);
  const int k =
      collect_frames(pts, sc.indices.data(), 0, sel, wrist_point_frame, sc.p.data(), sc.R.data());
  int got = 0;
  if (m.scale.flat != nullptr) {
    // The flat forest: the points' leaves in batches (one traversal for many points), then each
    // point's votes as push_votes makes them (p + R o, weight > 0), summed in tree order: the
    // values of the one-point casts below, bit for bit.
    const FlatForestView& f = *m.scale.flat;
    constexpr int kLeaves = 64;
    std::uint32_t leaves[kLeaves];
    const int trees = static_cast<int>(f.num_trees);
    const int chunk = std::max(1, kLeaves / std::max(trees, 1));
    for (int i0 = 0; i0 < k; i0 += chunk) {
      const int cn = std::min(chunk, k - i0);
      evaluate_batch(f, c, &sc.p[i0], &sc.R[i0], 1, cn, leaves);
      for (int i = i0; i < i0 + cn; ++i) {
        const Eigen::Vector3f& p = sc.p[i];
        const Eigen::Matrix3f& R = sc.R[i];
        float sw = 0.f, sx = 0.f;
        for (int t = 0; t < trees; ++t) {
          const LeafVote lv = f.vote(leaves[(i - i0) * trees + t], 0);
          if (!(lv.weight > 0.f)) continue;
          const Eigen::Vector3f o(lv.offset[0], lv.offset[1], lv.offset[2]);
          const Eigen::Vector3f pos = p + R * o;
          const float w = 1.f * lv.weight;
          if (!(w > 0.f) || !std::isfinite(w) || !pos.allFinite()) continue;
          sw += w;
          sx += w * R.col(0).dot(pos - p);
        }
        if (sw > 0.f && std::isfinite(sx)) sc.values[got++] = sx / (sw * kScaleUnit);
      }
    }
  } else {
    for (int i = 0; i < k; ++i) {
      // One point at a time, so that every vote in the buffer is this point's.
      VoteBuffer& b = sc.buffers[0];
      b.clear();
      cast_votes(m.scale, c, &sc.p[i], &sc.R[i], 1, 1, &b);
      float sw = 0.f, sx = 0.f;
      for (int j = 0; j < b.count; ++j) {
        const Vote& v = b.data[j];
        if (!(v.weight > 0.f) || !std::isfinite(v.weight) || !v.pos.allFinite()) continue;
        sw += v.weight;
        sx += v.weight * sc.R[i].col(0).dot(v.pos - sc.p[i]);
      }
      if (sw > 0.f && std::isfinite(sx)) sc.values[got++] = sx / (sw * kScaleUnit);
    }
  }
  if (got == 0) return 1.f;
  float* mid = sc.values.data() + got / 2;
  std::nth_element(sc.values.data(), mid, sc.values.data() + got);
  return std::clamp(*mid, kHandScaleMin, kHandScaleMax);
}

RefineInput refine_input(const PoseModelView& m, const PalmPose& palm, int j) {
  if (j == 0) return {palm.wrist, palm.frame.R};
  return {palm.mcp[j - 1], pip_frame(palm.frame.R, m.finger_angle[j - 1]).R};
}

void refine_palm_joint(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts,
                       int n, const PalmPose& palm, int j, StageScratch& sc, JointEstimate* out) {
  const RefineInput in = refine_input(m, palm, j);
  run_shared_frame_stage(m.refine[static_cast<std::size_t>(j)], ctx, pts, n, in.centre, in.R,
                         m.refine_s, sc, out);
}

RefineInput tip_refine_input(const PalmPose& palm, const Eigen::Vector3f& dip,
                             const Eigen::Vector3f& tip) {
  return {tip, chain_frame(tip, dip, palm.frame.R.col(2)).R};
}

PalmPose refit_palm(const PoseModelView& m, const JointEstimate* refined, JointEstimate& wrist,
                    JointEstimate* mcp) {
  if (refined[0].valid) wrist = refined[0];
  for (int k = 0; k < kNumFingers; ++k)
    if (refined[1 + k].valid) mcp[k] = refined[1 + k];
  return fit_palm(m, wrist.pos, mcp);
}

GestureEstimate classify_gesture(const PoseModelView& m, const FeatureContext& ctx,
                                 const HandPoint* pts, int n, const PalmPose& palm,
                                 StageScratch& sc) {
  GestureEstimate out;
  if (!m.has_gesture() || m.gesture.num_joints() != kNumGestures || n <= 0) return out;
  // kNumGestures buffers laid over the scratch's vote storage; the points vote in chunks that
  // fit them. Every leaf has a vote of positive weight for every class (its mode's share), so a
  // chunk of c points gives each class c * trees votes in point order (cast_votes keeps the
  // order of successive points): vote i * trees + t is point i's in tree t. A vote's class is
  // read from its offset to its point. Should a count differ, the chunk is cast again one point
  // at a time.
  const int cap = static_cast<int>(sc.votes.size() / kNumGestures);
  const int trees = static_cast<int>(m.gesture.num_trees());
  if (cap < trees || trees < 1) return out;
  VoteBuffer bufs[kNumGestures];
  for (int g = 0; g < kNumGestures; ++g)
    bufs[g] = VoteBuffer(sc.votes.data() + static_cast<std::size_t>(g) * cap, cap);
  const int budget =
      std::min<int>(m.gesture_s.max_points,
                    std::min(static_cast<int>(sc.indices.size()), static_cast<int>(sc.p.size())));
  const Eigen::Vector3f centre = 0.5f * (palm.wrist + palm.mcp[kMiddle]);
  const int k =
      sc.select(pts, n, PointFilter::kAll, centre, m.gesture_s.radius_mm * ctx.scale, budget, &ctx);
  const Eigen::Matrix3f& R = palm.frame.R;
  const Eigen::Vector3f x_axis = R.col(0);
  for (int i = 0; i < k; ++i) sc.p[i] = scaled_point(pts[sc.indices[i]].p, ctx.scale);
  double sum[kNumGestures] = {};
  // Point i's share of class g: the mean over its trees' votes (vote index first + t, t < T).
  auto add_shares = [&](int point, int first) {
    for (int g = 0; g < kNumGestures; ++g) {
      float share = 0.f, votes = 0.f;
      for (int t = 0; t < trees; ++t) {
        const Vote& v = bufs[g].data[first + t];
        if (!(v.weight >= 0.f && v.weight <= 1.f) || !v.pos.allFinite()) continue;
        const bool mine = x_axis.dot(v.pos - sc.p[point]) > 0.5f * kGestureUnit;
        share += mine ? v.weight : 1.f - v.weight;
        votes += 1.f;
      }
      if (votes > 0.f) sum[g] += share / votes;
    }
  };
  const int chunk = std::max(1, cap / trees);
  for (int lo = 0; lo < k; lo += chunk) {
    const int c = std::min(chunk, k - lo);
    for (auto& b : bufs) b.clear();
    cast_votes(m.gesture, ctx, sc.p.data() + lo, &R, 0, c, bufs);
    bool ordered = true;
    for (const auto& b : bufs) ordered = ordered && b.count == c * trees && b.dropped == 0;
    if (ordered) {
      for (int i = 0; i < c; ++i) add_shares(lo + i, i * trees);
      continue;
    }
    for (int i = 0; i < c; ++i) {
      for (auto& b : bufs) b.clear();
      cast_votes(m.gesture, ctx, sc.p.data() + lo + i, &R, 0, 1, bufs);
      bool full = true;
      for (const auto& b : bufs) full = full && b.count == trees;
      if (full) add_shares(lo + i, 0);
    }
  }
  double total = 0.0;
  int best = -1;
  for (int g = 0; g < kNumGestures; ++g) {
    total += sum[g];
    if (sum[g] > 0.0 && (best < 0 || sum[g] > sum[best])) best = g;
  }
  if (best < 0 || !(total > 0.0)) return out;
  out.gesture = best;
  for (int g = 0; g < kNumGestures; ++g) out.probs[g] = static_cast<float>(sum[g] / total);
  out.p = out.probs[best];
  return out;
}

void fuse_gesture(const PoseModelView& m, const PalmPose& palm, const Joints& joints,
                  GestureEstimate& g) {
  const GestureFusion& f = m.gesture_fusion;
  if (!f.enabled || !g.valid() || m.finger_mode == FingerMode::kClassify || !(f.tau_mm > 0.f) ||
      !(palm.scale > 0.f))
    return;
  // The finger joints in the template's frame and units.
  std::array<Eigen::Vector3f, 15> local;
  const float inv = 1.f / palm.scale;
  for (int k = 0; k < kNumFingers; ++k)
    for (int l = 0; l < 3; ++l)
      local[static_cast<std::size_t>(3 * k + l)] =
          (palm.frame.R.transpose() * (joints[finger_joint(k, l + 1)] - palm.wrist)) * inv;
  std::array<double, kNumGestures> score{};
  double top = -1e300;
  for (int c = 0; c < kNumGestures; ++c) {
    double d = 0.0;
    for (int j = 0; j < 15; ++j)
      d += (local[static_cast<std::size_t>(j)] -
            m.gesture_template[static_cast<std::size_t>(c)][static_cast<std::size_t>(j)])
               .norm();
    score[c] = std::log(std::max(static_cast<double>(g.probs[c]), 1e-4)) - d / 15.0 / f.tau_mm;
    if (!std::isfinite(score[c])) return;  // a joint off the map: keep the forest's answer
    top = std::max(top, score[c]);
  }
  double total = 0.0;
  for (double& v : score) total += (v = std::exp(v - top));
  int best = 0;
  for (int c = 0; c < kNumGestures; ++c) {
    g.probs[c] = static_cast<float>(score[c] / total);
    if (g.probs[c] > g.probs[best]) best = c;
  }
  g.gesture = best;
  g.p = g.probs[best];
}

void template_fingers(const PoseModelView& m, const PalmPose& palm, const GestureEstimate& g,
                      Joints& joints, float* confidence) {
  constexpr int kOpenHand = 4;  // "5"
  const int t = g.valid() && g.gesture < kNumGestures ? g.gesture : kOpenHand;
  const float c = g.valid() ? g.p : 0.f;
  for (int k = 0; k < kNumFingers; ++k)
    for (int l = 0; l < 3; ++l) {
      const Eigen::Vector3f& o =
          m.gesture_template[static_cast<std::size_t>(t)][static_cast<std::size_t>(3 * k + l)];
      joints[finger_joint(k, l + 1)] = palm.wrist + palm.scale * (palm.frame.R * o);
      confidence[finger_joint(k, l + 1)] = c;
    }
}

StageSettings PoseModelView::mcp_run_settings() const {
  StageSettings s = mcp_s;
  const float f =
      std::isfinite(mcp_bandwidth_factor)
          ? std::clamp(mcp_bandwidth_factor, kMinMcpBandwidthFactor, kMaxMcpBandwidthFactor)
          : 1.f;
  s.bandwidth_mm *= f;
  return s;
}

int refine_passes(const PoseModelView& m) {
  return std::clamp(m.refine_passes, 1, PoseModelView::kMaxRefinePasses);
}

PalmPose refine_palm(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                     const PalmPose& palm, StageScratch& sc, JointEstimate& wrist,
                     JointEstimate* mcp) {
  PalmPose out = palm;
  const int passes = refine_passes(m);
  for (int pass = 0; pass < passes; ++pass) {
    const FeatureContext c = pass == 0 ? ctx : palm_context(m, ctx, out);
    JointEstimate refined[6];
    for (int j = 0; j < 6; ++j) refine_palm_joint(m, c, pts, n, out, j, sc, &refined[j]);
    out = refit_palm(m, refined, wrist, mcp);
  }
  return out;
}

Eigen::Vector3f constrain_pip(const PoseModelView& m, int finger, const PalmPose& palm,
                              const Eigen::Vector3f& mcp, const Eigen::Vector3f& pip) {
  const Eigen::Matrix3f R = pip_frame(palm.frame.R, m.finger_angle[finger]).R;
  Eigen::Vector3f d = R.transpose() * (pip - mcp);
  const float lim = m.pip_lateral_limit * std::hypot(d.y(), d.z());
  d.x() = std::clamp(d.x(), -lim, lim);
  return mcp + R * d;
}

namespace {
// Fingertip refinement of finger k (when the model has it): the TIP again from the points near
// its estimate; an invalid estimate (no point near) keeps the first one. Timed with the TIPs.
void refine_tip(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                const PalmPose& palm, int k, StageScratch& sc, Joints& joints, float* confidence,
                float* stage_us) {
  if (!m.has_tip_refine()) return;
  const auto t0 = Clock::now();
  const int j_dip = finger_joint(k, 2), j_tip = finger_joint(k, 3);
  const RefineInput in = tip_refine_input(palm, joints[j_dip], joints[j_tip]);
  JointEstimate e;
  run_shared_frame_stage(m.tip_refine[static_cast<std::size_t>(k)], ctx, pts, n, in.centre, in.R,
                         m.refine_s, sc, &e);
  if (e.valid) {
    joints[j_tip] = e.pos;
    confidence[j_tip] = e.confidence;
  }
  stage_us[2] += micros_since(t0);
}
}  // namespace

float free_space_violation(const FeatureContext& ctx, const Eigen::Vector3f& a,
                           const Eigen::Vector3f& b, const FingerCheck& fc) {
  if (ctx.depth == nullptr || ctx.width <= 0 || ctx.height <= 0) return 0.f;
  float sum = 0.f;
  const int per_bone = std::clamp(fc.samples_per_bone, 1, 64);
  const float w = static_cast<float>(ctx.width), h = static_cast<float>(ctx.height);
  for (int i = 1; i <= per_bone; ++i) {
    const float t = static_cast<float>(i) / static_cast<float>(per_bone);
    const Eigen::Vector3f q = a + t * (b - a);
    if (!q.allFinite() || !(q.z() > 1.f)) continue;
    const Eigen::Vector2f uv = ctx.K.project(q);
    const float r = std::min(ctx.K.fx * fc.radius_mm / q.z(), 8.f);
    const float du[5] = {0.f, r, -r, 0.f, 0.f}, dv[5] = {0.f, 0.f, 0.f, r, -r};
    float nearest = INFINITY;
    bool seen = false;
    for (int k = 0; k < 5; ++k) {
      const float fu = std::floor(uv.x() + du[k] + 0.5f) - static_cast<float>(ctx.u0);
      const float fv = std::floor(uv.y() + dv[k] + 0.5f) - static_cast<float>(ctx.v0);
      if (!(fu >= 0.f && fv >= 0.f && fu < w && fv < h)) continue;  // also NaN
      seen = true;
      const std::size_t px = static_cast<std::size_t>(fv) * static_cast<std::size_t>(ctx.width) +
                             static_cast<std::size_t>(fu);
      const float d = ctx.depth[px];
      if (d > 0.f && d < INFINITY)
        nearest = std::min(nearest, d);
      else if (ctx.mask != nullptr && ctx.mask[px] != 0)
        nearest = std::min(nearest, q.z());  // a hole on the hand: nothing known
    }
    if (!seen) continue;
    const float excess = nearest - q.z() - fc.tolerance_mm;
    if (excess > 0.f) sum += std::min(excess, fc.cap_mm);
  }
  return sum;
}

bool keep_in_view(const FeatureContext& ctx, const Eigen::Vector3f& parent, VoteBuffer& votes,
                  const StageSettings& s, const FingerCheck& fc, JointEstimate& est) {
  if (!fc.enabled || !est.valid) return false;
  const float first = free_space_violation(ctx, parent, est.pos, fc);
  if (!(first > 0.f)) return false;
  int kept = 0;
  float total = 0.f;
  for (int i = 0; i < votes.count; ++i) {
    const Vote v = votes.data[i];
    if (!(v.weight > 0.f) || !std::isfinite(v.weight) || !v.pos.allFinite()) continue;
    total += v.weight;
    if (free_space_violation(ctx, parent, v.pos, fc) > 0.f) continue;
    votes.data[kept++] = v;
  }
  if (kept == 0 || !(total > 0.f)) return false;
  MeanShiftParams mp;
  mp.bandwidth = s.bandwidth_mm;
  const MeanShiftResult r = mean_shift(votes.data, kept, mp);
  if (!r.valid || !(free_space_violation(ctx, parent, r.mode, fc) < first)) return false;
  est.pos = r.mode;
  est.confidence = r.support / total;
  return true;
}

namespace {
[[gnu::always_inline]] inline float segment_dist2(const Eigen::Vector3f& p,
                                                  const Eigen::Vector3f& a,
                                                  const Eigen::Vector3f& b) {
  const Eigen::Vector3f ab = b - a;
  const float l2 = ab.squaredNorm();
  const float t = l2 > 0.f ? std::clamp((p - a).dot(ab) / l2, 0.f, 1.f) : 0.f;
  return (p - (a + t * ab)).squaredNorm();
}
}  // namespace

float finger_explained(const FeatureContext& ctx, const HandPoint* pts, int n, const PalmPose& palm,
                       const Eigen::Vector3f& mcp, const Eigen::Vector3f* j, const FingerCheck& fc,
                       const Joints* others, int finger) {
  if (pts == nullptr || n <= 0) return 0.f;
  const float r2 = fc.explain_radius_mm * fc.explain_radius_mm;
  const int budget = std::max(fc.explain_points, 1);
  const int stride = n / budget + (n % budget != 0 ? 1 : 0);
  int explained = 0, sampled = 0;
  // The finger's bones' box grown by the radius and 1 mm: a point outside it is farther than
  // the radius from every bone (the 1 mm dwarfs float rounding), so its segment distances need
  // not be computed: the same count.
  const Eigen::Vector3f grow = Eigen::Vector3f::Constant(fc.explain_radius_mm + 1.f);
  const Eigen::Vector3f lo = mcp.cwiseMin(j[0]).cwiseMin(j[1]).cwiseMin(j[2]) - grow;
  const Eigen::Vector3f hi = mcp.cwiseMax(j[0]).cwiseMax(j[1]).cwiseMax(j[2]) + grow;
  for (int i = 0; i < n; i += stride) {
    ++sampled;
    const Eigen::Vector3f& p = pts[i].p;
    if (!(p.x() >= lo.x() && p.x() <= hi.x() && p.y() >= lo.y() && p.y() <= hi.y() &&
          p.z() >= lo.z() && p.z() <= hi.z()))
      continue;
    if (!(segment_dist2(p, mcp, j[0]) <= r2 || segment_dist2(p, j[0], j[1]) <= r2 ||
          segment_dist2(p, j[1], j[2]) <= r2))
      continue;
    bool elsewhere = false;
    for (int f = 0; f < kNumFingers && !elsewhere; ++f)
      elsewhere = segment_dist2(p, palm.wrist, palm.mcp[f]) <= r2;
    for (int f = 0; others != nullptr && f < kNumFingers && !elsewhere; ++f) {
      if (f == finger) continue;
      const Joints& o = *others;
      const int b = finger_joint(f, 0);
      elsewhere = segment_dist2(p, o[b], o[b + 1]) <= r2 ||
                  segment_dist2(p, o[b + 1], o[b + 2]) <= r2 ||
                  segment_dist2(p, o[b + 2], o[b + 3]) <= r2;
    }
    explained += elsewhere ? 0 : 1;
  }
  const float violation = free_space_violation(ctx, mcp, j[0], fc) +
                          free_space_violation(ctx, j[0], j[1], fc) +
                          free_space_violation(ctx, j[1], j[2], fc);
  return static_cast<float>(explained) / static_cast<float>(sampled) -
         fc.violation_weight * violation;
}

namespace {

// The DIP and TIP stages of finger k from a PIP estimate (fallback: the model's mean offset),
// the PIP constrained first.
// Tracking: the frame's mode `e` of `votes`, or their mode nearest the prior q when that one
// has the larger support times exp(-d^2 / (2 sigma^2)), d its distance from q. Returns the mode
// nearest q (invalid when e is, or sigma is not positive).
JointEstimate prefer_tracked(const VoteBuffer& votes, const Eigen::Vector3f& q, float bandwidth_mm,
                             float sigma_mm, JointEstimate& e) {
  if (!e.valid || !(sigma_mm > 0.f)) return JointEstimate{};
  const JointEstimate near = mode_near(votes, q, bandwidth_mm);
  if (!near.valid) return near;
  const float inv = 1.f / (2.f * sigma_mm * sigma_mm);
  const float s_near = near.confidence * std::exp(-(near.pos - q).squaredNorm() * inv);
  const float s_own = e.confidence * std::exp(-(e.pos - q).squaredNorm() * inv);
  if (s_near > s_own) e = near;
  return near;
}

FingerChain finger_chain(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts,
                         int n, const PalmPose& palm, int k, const JointEstimate& pip_est,
                         StageScratch& sc, float* stage_us, const Joints* prior = nullptr,
                         float prior_mm = 0.f) {
  FingerChain ch;
  const FingerCheck& fc = m.finger_check;
  const Eigen::Vector3f mcp = palm.mcp[k];
  const Eigen::Vector3f z_palm = palm.frame.R.col(2);
  auto t0 = Clock::now();
  const Eigen::Matrix3f R_pip = pip_frame(palm.frame.R, m.finger_angle[k]).R;
  const Eigen::Vector3f pip = constrain_pip(
      m, k, palm, mcp,
      pip_est.valid ? pip_est.pos : Eigen::Vector3f(mcp + ctx.scale * (R_pip * m.fallback[k][0])));
  ch.j[0] = pip;
  ch.c[0] = pip_est.valid ? pip_est.confidence : 0.f;
  stage_us[0] += micros_since(t0);

  JointEstimate est[3];
  t0 = Clock::now();
  const Eigen::Matrix3f R_dip = chain_frame(pip, mcp, z_palm).R;
  run_shared_frame_stage(m.dip[k], ctx, pts, n, pip, R_dip, m.dip_s, sc, est);
  ch.moved += keep_in_view(ctx, pip, sc.buffers[0], m.dip_s, fc, est[0]);
  if (prior != nullptr)
    prefer_tracked(sc.buffers[0], (*prior)[static_cast<std::size_t>(finger_joint(k, 2))],
                   m.dip_s.bandwidth_mm * ctx.scale, prior_mm, est[0]);
  const Eigen::Vector3f dip =
      est[0].valid ? est[0].pos : Eigen::Vector3f(pip + ctx.scale * (R_dip * m.fallback[k][1]));
  ch.j[1] = dip;
  ch.c[1] = est[0].valid ? est[0].confidence : 0.f;
  stage_us[1] += micros_since(t0);

  t0 = Clock::now();
  const Eigen::Matrix3f R_tip = chain_frame(dip, pip, z_palm).R;
  run_shared_frame_stage(m.tip[k], ctx, pts, n, dip, R_tip, m.tip_s, sc, est);
  ch.moved += keep_in_view(ctx, dip, sc.buffers[0], m.tip_s, fc, est[0]);
  if (prior != nullptr)
    prefer_tracked(sc.buffers[0], (*prior)[static_cast<std::size_t>(finger_joint(k, 3))],
                   m.tip_s.bandwidth_mm * ctx.scale, prior_mm, est[0]);
  ch.j[2] =
      est[0].valid ? est[0].pos : Eigen::Vector3f(dip + ctx.scale * (R_tip * m.fallback[k][2]));
  ch.c[2] = est[0].valid ? est[0].confidence : 0.f;
  stage_us[2] += micros_since(t0);
  return ch;
}
}  // namespace

void run_finger(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                const PalmPose& palm, int k, StageScratch& sc, Joints& joints, float* confidence,
                float* stage_us, FingerTally* tally, FingerAlternative* alt, const Joints* prior,
                float prior_mm) {
  if (alt != nullptr) *alt = FingerAlternative{};
  if (m.finger_mode == FingerMode::kClassify) return;  // no finger forests: template_fingers
  JointEstimate est[3];
  {
    const Eigen::Vector3f mcp = palm.mcp[k];
    const Eigen::Matrix3f R_pip = pip_frame(palm.frame.R, m.finger_angle[k]).R;
    const int j_pip = finger_joint(k, 1);
    if (m.finger_mode == FingerMode::kWhole) {
      const auto t0 = Clock::now();
      run_shared_frame_stage(m.finger[k], ctx, pts, n, mcp, R_pip, m.finger_s, sc, est);
      for (int l = 0; l < 3; ++l) {
        const int j = finger_joint(k, l + 1);
        joints[j] = est[l].valid ? est[l].pos
                                 : Eigen::Vector3f(mcp + ctx.scale * (R_pip * m.fallback[k][l]));
        confidence[j] = est[l].valid ? est[l].confidence : 0.f;
      }
      joints[j_pip] = constrain_pip(m, k, palm, mcp, joints[j_pip]);
      stage_us[0] += micros_since(t0);
      if (alt == nullptr) refine_tip(m, ctx, pts, n, palm, k, sc, joints, confidence, stage_us);
      return;
    }
    const auto t0 = Clock::now();
    run_shared_frame_stage(m.pip[k], ctx, pts, n, mcp, R_pip, m.pip_s, sc, est);
    const FingerCheck& fc = m.finger_check;
    const int pip_moved = keep_in_view(ctx, mcp, sc.buffers[0], m.pip_s, fc, est[0]) ? 1 : 0;
    // (The mode nearest the prior, before second_mode below reorders the votes.)
    const JointEstimate near =
        prior != nullptr ? prefer_tracked(sc.buffers[0], (*prior)[static_cast<std::size_t>(j_pip)],
                                          m.pip_s.bandwidth_mm * ctx.scale, prior_mm, est[0])
                         : JointEstimate{};
    JointEstimate second;
    if (alt != nullptr && fc.enabled && fc.second_pip && est[0].valid) {
      second = second_mode(sc.buffers[0], est[0].pos, m.pip_s.bandwidth_mm, fc.second_separation_mm,
                           fc.second_min_support);
      second.valid = second.valid && second.confidence >= fc.second_min_support &&
                     (second.pos - est[0].pos).norm() > fc.second_separation_mm;
    }
    // Tracking: the mode nearest the last frame's PIP, when it is another mode than the
    // frame's own, is the hypothesis resolve_fingers weighs against it.
    if (alt != nullptr && fc.enabled && near.valid && est[0].valid &&
        near.confidence >= 0.5f * fc.second_min_support &&
        (near.pos - est[0].pos).norm() > fc.second_separation_mm)
      second = near;
    stage_us[0] += micros_since(t0);

    FingerChain chain =
        finger_chain(m, ctx, pts, n, palm, k, est[0], sc, stage_us, prior, prior_mm);
    chain.moved += pip_moved;
    if (alt != nullptr) {
      alt->first_moved = chain.moved;
      if (second.valid) {
        alt->chain = finger_chain(m, ctx, pts, n, palm, k, second, sc, stage_us, prior, prior_mm);
        alt->valid = true;
      }
    }
    for (int l = 0; l < 3; ++l) {
      joints[finger_joint(k, l + 1)] = chain.j[l];
      confidence[finger_joint(k, l + 1)] = chain.c[l];
    }
    if (alt != nullptr) return;  // resolve_fingers decides, counts and refines
    refine_tip(m, ctx, pts, n, palm, k, sc, joints, confidence, stage_us);
    if (tally != nullptr) tally->moved += chain.moved;
  }
}

void resolve_fingers(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                     const PalmPose& palm, const FingerAlternative* alt, StageScratch& sc,
                     Joints& joints, float* confidence, float* stage_us, FingerTally* tally,
                     const Joints* prior, float prior_mm) {
  const FingerCheck& fc = m.finger_check;
  const auto t0 = Clock::now();
  for (int k = 0; k < kNumFingers; ++k) {
    const FingerAlternative& a = alt[k];
    int moved = a.first_moved;
    if (a.valid) {
      const Eigen::Vector3f mcp = palm.mcp[k];
      const Eigen::Vector3f first[3] = {joints[finger_joint(k, 1)], joints[finger_joint(k, 2)],
                                        joints[finger_joint(k, 3)]};
      float pen_alt = 0.f, pen_first = 0.f;
      if (prior != nullptr && prior_mm > 0.f) {
        for (int l = 0; l < 3; ++l) {
          const Eigen::Vector3f& q = (*prior)[static_cast<std::size_t>(finger_joint(k, l + 1))];
          pen_alt += (a.chain.j[l] - q).norm();
          pen_first += (first[l] - q).norm();
        }
        pen_alt *= fc.second_margin / (3.f * prior_mm);
        pen_first *= fc.second_margin / (3.f * prior_mm);
      }
      if (finger_explained(ctx, pts, n, palm, mcp, a.chain.j, fc, &joints, k) - pen_alt >
          finger_explained(ctx, pts, n, palm, mcp, first, fc, &joints, k) - pen_first +
              fc.second_margin) {
        for (int l = 0; l < 3; ++l) {
          joints[finger_joint(k, l + 1)] = a.chain.j[l];
          confidence[finger_joint(k, l + 1)] = a.chain.c[l];
        }
        moved = a.chain.moved;
        if (tally != nullptr) ++tally->switched;
      }
    }
    if (tally != nullptr) tally->moved += moved;
  }
  stage_us[0] += micros_since(t0);
  for (int k = 0; k < kNumFingers; ++k)
    refine_tip(m, ctx, pts, n, palm, k, sc, joints, confidence, stage_us);
}

void run_finger_stages(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts,
                       int n, const PalmPose& palm, StageScratch& sc, Joints& joints,
                       float* confidence, float* stage_us, FingerTally* tally, const Joints* prior,
                       float prior_mm) {
  FingerAlternative alt[kNumFingers];
  for (int k = 0; k < kNumFingers; ++k)
    run_finger(m, ctx, pts, n, palm, k, sc, joints, confidence, stage_us, nullptr, &alt[k], prior,
               prior_mm);
  resolve_fingers(m, ctx, pts, n, palm, alt, sc, joints, confidence, stage_us, tally, prior,
                  prior_mm);
}

// ---- FramePrep --------------------------------------------------------------------------------

bool FramePrep::init(int max_w, int max_h, const PoseModelView& m) {
  if (max_w <= 0 || max_h <= 0) return false;
  m_ = &m;
  max_w_ = max_w;
  max_h_ = max_h;
  const std::size_t px = static_cast<std::size_t>(max_w) * max_h;
  seg_scratch_.assign(Segmenter::scratch_bytes(max_w, max_h), 0);
  if (!segmenter_.init(seg_scratch_.data(), seg_scratch_.size(), max_w, max_h, m.segment))
    return false;
  if (m.normal_method == NormalMethod::kPca) {
    if (!pca_.init(max_w, max_h, m.pca)) return false;
  } else if (m.normal_tree == nullptr || !tree_.load(m.normal_tree, m.normal_tree_bytes).ok() ||
             !tree_.init(max_w, max_h)) {
    return false;
  }
  mask_.assign(px, 0);
  edge_.assign(px, 0);
  texels_.assign(4 * px, 0.f);
  max_hand_points_ = static_cast<int>(std::max<std::size_t>(px / 5, 1));
  points_.resize(static_cast<std::size_t>(max_hand_points_));
  if (m.has_hand_class()) {
    alt_mask_.assign(px, 0);
    class_votes_.assign(static_cast<std::size_t>(m.hand_class.num_trees()), Vote{});
    if (m.wrist_cut_mm > 0.f) {
      cut_s_.assign(kWristCutPoints, 0.f);
      cut_p_.assign(kWristCutPoints, 0.f);
      cut_order_.assign(kWristCutPoints, 0);
    }
  }
  return true;
}

Eigen::Matrix3f hand_class_frame(const Eigen::Vector3f& axis) {
  const float n = std::hypot(axis.x(), axis.y());
  Eigen::Matrix3f R = Eigen::Matrix3f::Identity();
  if (!(n >= 0.2f) || !std::isfinite(n)) return R;
  const float s = axis.x() / n, c = -axis.y() / n;  // R (0, -1, 0) = (s, -c, 0)
  R << c, -s, 0.f, s, c, 0.f, 0.f, 0.f, 1.f;
  return R;
}

float FramePrep::hand_probability(const FeatureContext& ctx, const Eigen::Vector3f& p,
                                  const Eigen::Matrix3f& R) {
  VoteBuffer buf(class_votes_.data(), static_cast<int>(class_votes_.size()));
  return palmtree::hand_probability(*m_, ctx, p, R, buf);
}

float hand_probability(const PoseModelView& m, const FeatureContext& ctx, const Eigen::Vector3f& p,
                       const Eigen::Matrix3f& R, VoteBuffer& buf) {
  buf.clear();
  cast_votes(m.hand_class, ctx, &p, &R, 0, 1, &buf);
  float pw = 0.f, n = 0.f;
  for (int j = 0; j < buf.count; ++j) {
    const Vote& vt = buf.data[j];
    if (!(vt.weight >= 0.f && vt.weight <= 1.f) || !vt.pos.allFinite()) continue;
    const bool hand = R.col(0).dot(vt.pos - p) > 0.5f * kHandClassUnit;
    pw += hand ? vt.weight : 1.f - vt.weight;
    n += 1.f;
  }
  return n > 0.f ? pw / n : -1.f;
}

namespace {
// Calls fn(p) with the 3D point of every stride-th pixel of `mask` in seg's box (raster order)
// whose depth is measured; stops when fn returns false.
template <class Fn>
void for_sampled_mask_points(const DepthView& depth, const std::uint8_t* mask,
                             const SegmentResult& seg, int stride, Fn&& fn) {
  const int w = depth.width();
  int seen = 0;
  for (int v = seg.v_min; v <= seg.v_max; ++v)
    for (int u = seg.u_min; u <= seg.u_max; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * w + u;
      if (!mask[i] || (seen++ % stride) != 0) continue;
      const float z = depth.depth[i];
      if (!(z > 0.f) || !std::isfinite(z)) continue;
      if (!fn(depth.K.backproject(static_cast<float>(u), static_cast<float>(v), z))) return;
    }
}
}  // namespace

float FramePrep::score_hand(const DepthView& depth, const std::uint8_t* mask,
                            const SegmentResult& seg, const Eigen::Vector3f& axis) {
  if (m_ == nullptr || !m_->has_hand_class() || class_votes_.size() == 0 || !seg.found) return -1.f;
  const int stride = std::max(1, seg.pixels / std::max(1, m_->hand_check.points));
  const FeatureContext ctx = FeatureContext::full(depth, nullptr, nullptr);
  const Eigen::Matrix3f R = hand_class_frame(axis);
  double sum = 0;
  int scored = 0;
  for_sampled_mask_points(depth, mask, seg, stride, [&](const Eigen::Vector3f& p) {
    const float pr = hand_probability(ctx, p, R);
    if (pr >= 0.f) {
      sum += pr;
      ++scored;
    }
    return true;
  });
  return scored > 0 ? static_cast<float>(sum / scored) : -1.f;
}

void FramePrep::cut_at_wrist(const DepthView& depth) {
  wrist_depth_mm_ = -1.f;
  if (!(m_->wrist_cut_mm > 0.f) || !m_->has_hand_class() || cut_s_.size() == 0 || !seg_.found)
    return;
  const Eigen::Vector3f a = seg_.axis;
  if (!(a.squaredNorm() > 0.5f) || !a.allFinite()) return;
  const int w = depth.width();
  // (Rounded up, so that the samples span the whole mask before the buffer is full.)
  const int stride = std::max(1, (seg_.pixels + kWristCutPoints - 1) / kWristCutPoints);
  const FeatureContext ctx = FeatureContext::full(depth, nullptr, nullptr);
  const Eigen::Matrix3f R = hand_class_frame(a);
  // The scored pixels: s = p . a (larger toward the fingertips) and their hand probability.
  int k = 0;
  for_sampled_mask_points(depth, mask_.data(), seg_, stride, [&](const Eigen::Vector3f& p) {
    const float pr = hand_probability(ctx, p, R);
    if (pr >= 0.f) {
      cut_s_[static_cast<std::size_t>(k)] = p.dot(a);
      cut_p_[static_cast<std::size_t>(k++)] = pr;
    }
    return k < kWristCutPoints;
  });
  if (k < 16) return;
  // Nearest the fingertips first; the fingertip end is the keep-th largest s (the top 1 %, at
  // most 4 pixels, are taken as strays), and the pixels' distances from it follow this order.
  for (int j = 0; j < k; ++j) cut_order_[static_cast<std::size_t>(j)] = j;
  std::sort(cut_order_.data(), cut_order_.data() + k, [&](int x, int y) {
    return cut_s_[static_cast<std::size_t>(x)] > cut_s_[static_cast<std::size_t>(y)];
  });
  auto s_at = [&](int j) {
    return cut_s_[static_cast<std::size_t>(cut_order_[static_cast<std::size_t>(j)])];
  };
  const float tip = s_at(std::clamp(k / 100, 1, 4) - 1);
  // The wrist: the distance c that best splits the pixels into hand before it and not hand past
  // it, i.e. maximises the sum over the pixels nearer than c of (p - 0.5); at least
  // kWristCutMinMm, and only where pixels past it read as not hand (a gain over no cut).
  double acc = 0, best = 0;
  float cut = -1.f;
  for (int j = 0; j + 1 < k; ++j) {
    acc += cut_p_[static_cast<std::size_t>(cut_order_[static_cast<std::size_t>(j)])] - 0.5f;
    const float d = tip - s_at(j);
    if (d >= kWristCutMinMm && acc > best + 1e-6) {
      best = acc;
      cut = 0.5f * (d + tip - s_at(j + 1));
    }
  }
  acc += cut_p_[static_cast<std::size_t>(cut_order_[static_cast<std::size_t>(k - 1)])] - 0.5f;
  // No cut when nothing past it reads as not hand: the total is then at least as large.
  if (cut < 0.f || !(best > acc + 0.5 * kWristCutMinGain)) return;
  wrist_depth_mm_ = cut;
  wrist_plane_mm_ = tip - wrist_depth_mm_;
  const float s_min = tip - wrist_depth_mm_ - m_->wrist_cut_mm;
  // Drop the pixels past the cut; the segmentation's figures follow the mask.
  Eigen::Vector3d c = Eigen::Vector3d::Zero();
  int kept = 0, measured_n = 0, u0 = w, v0 = depth.height(), u1 = -1, v1 = -1;
  for (int v = seg_.v_min; v <= seg_.v_max; ++v)
    for (int u = seg_.u_min; u <= seg_.u_max; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * w + u;
      if (!mask_[i]) continue;
      const float z = depth.depth[i];
      const Eigen::Vector3f p =
          depth.K.backproject(static_cast<float>(u), static_cast<float>(v), z);
      const bool measured = z > 0.f && std::isfinite(z);
      if (measured && p.dot(a) < s_min) {
        mask_[i] = 0;
        continue;
      }
      if (measured) {
        c += p.cast<double>();
        ++measured_n;
      }
      ++kept;
      u0 = std::min(u0, u);
      u1 = std::max(u1, u);
      v0 = std::min(v0, v);
      v1 = std::max(v1, v);
    }
  seg_.pixels = kept;  // (at least the fingertip end's pixels: they lie before the cut)
  if (measured_n > 0) seg_.centroid = (c / measured_n).cast<float>();
  seg_.u_min = u0;
  seg_.u_max = u1;
  seg_.v_min = v0;
  seg_.v_max = v1;
  seg_.trimmed = true;
}

bool FramePrep::run(const DepthView& depth, const std::uint8_t* mask, const SegmentRoi* roi,
                    std::uint8_t* component, const std::uint8_t* exclude) {
  num_points_ = 0;
  seg_ = SegmentResult{};
  seg_us_ = normals_us_ = 0;
  hand_score_ = wrist_depth_mm_ = -1.f;
  end_flipped_ = no_hand_ = false;
  if (m_ == nullptr || depth.depth == nullptr || depth.width() <= 0 || depth.height() <= 0 ||
      depth.width() > max_w_ || depth.height() > max_h_)
    return false;
  const int w = depth.width(), h = depth.height();
  const std::size_t px = static_cast<std::size_t>(w) * h;
  auto t0 = Clock::now();
  if (mask != nullptr) {
    std::copy(mask, mask + px, mask_.begin());
    seg_.found = true;
  } else {
    seg_ = segmenter_.run(depth, mask_.data(), false, roi, component, exclude);
    if (seg_.found && m_->has_hand_class() && m_->hand_check.enabled) {
      const HandCheck& hc = m_->hand_check;
      hand_score_ = score_hand(depth, mask_.data(), seg_, seg_.axis);
      // An untrimmed blob's axis is a guess (toward its nearer end): both ways.
      if (!seg_.trimmed) {
        const float back = score_hand(depth, mask_.data(), seg_, -seg_.axis);
        if (back > hand_score_) {
          hand_score_ = back;
          seg_.axis = -seg_.axis;  // toward the end that reads as the hand
        }
      }
      if (seg_.trimmed && hand_score_ < hc.flip_below) {
        // (The same blob from the other end: the segmenter repeats only its trim.)
        const SegmentResult other = segmenter_.rerun(depth, alt_mask_.data(), true);
        const float s = score_hand(depth, alt_mask_.data(), other, other.axis);
        if (other.found && s > hand_score_ + hc.flip_margin) {
          std::copy(alt_mask_.data(), alt_mask_.data() + px, mask_.data());
          seg_ = other;
          hand_score_ = s;
          end_flipped_ = true;
        }
      }
      if (hand_score_ >= 0.f && hand_score_ < hc.no_hand_below) {
        no_hand_ = true;
        seg_.found = false;
      }
      cut_at_wrist(depth);
    }
  }
  seg_us_ = micros_since(t0);
  if (!seg_.found) return false;

  t0 = Clock::now();
  // The normals straight into the texels (every texel of the frame zeroed first), then each
  // mask pixel's texel completed in place by probe_texel's rule.
  float* T = texels_.data();
  int got = 0;
  // The box the texel pass visits: a segmented mask's pixels all lie in the hand pixels' box
  // (PCA), a given mask's may be anywhere (a mask pixel without a valid depth still gets its
  // texel).
  int rows0 = 0, rows1 = h, cols0 = 0, cols1 = w;
  if (m_->normal_method == NormalMethod::kPca) {
    // Only the hand's box is computed (and zeroed first).
    // (A segmented mask lies within the segmenter's box; a given one may be anywhere.)
    const bool boxed = mask == nullptr;
    if (!pca_.prepare(depth, mask_.data(), boxed ? seg_.v_min : 0, boxed ? seg_.v_max + 1 : -1)) {
      normals_us_ = micros_since(t0);
      return false;
    }
    int v0 = 0, v1 = 0, c0 = 0, c1 = 0;
    pca_.box_rows(&v0, &v1);
    pca_.box_cols(&c0, &c1);
    if (dirty_w_ != w) {  // another frame size: its rows are laid out differently
      dirty_v0_ = 0;
      dirty_v1_ = max_h_;  // (max_h_ rows of any width <= max_w_ lie inside the buffers)
      dirty_u0_ = 0;
      dirty_u1_ = w;
    }
    // Only the box the last frame wrote (texels, edge flags) is non-zero: zeroed, the buffers
    // are zero everywhere, and compute_rows writes this frame's box without clearing it again.
    // The texels are then zero off the mask as compute() would leave them, without clearing
    // the whole frame. (A given mask's box is the whole frame.)
    for (int v = dirty_v0_; v < dirty_v1_; ++v) {
      const std::size_t a = static_cast<std::size_t>(v) * w + dirty_u0_,
                        b = static_cast<std::size_t>(v) * w + dirty_u1_;
      std::fill(T + 4 * a, T + 4 * b, 0.f);
      std::fill(edge_.data() + a, edge_.data() + b, std::uint8_t{0});
    }
    got = pca_.compute_rows(v0, v1, T, edge_.data(), 4, /*zeroed=*/true);
    if (boxed) {
      rows0 = v0;
      rows1 = v1;
      cols0 = c0;
      cols1 = c1;
    }
    dirty_v0_ = rows0;
    dirty_v1_ = rows1;
    dirty_u0_ = cols0;
    dirty_u1_ = cols1;
    dirty_w_ = w;
  } else {
    got = tree_.compute(depth, mask_.data(), T, edge_.data(), 4);
  }
  if (got <= 0) {
    normals_us_ = micros_since(t0);
    return false;
  }
  FeatureContext fc = FeatureContext::full(depth, T, mask_.data());
  fc.normal_stride = 4;
  // More pixels with a normal than the point list holds (a fifth of the largest frame's: at
  // 320 x 240 and f 241, a hand nearer than about 20 cm): every stride-th of them, in raster
  // order.
  const int stride = (got + max_hand_points_ - 1) / max_hand_points_;
  int seen = 0;
  for (int v = rows0; v < rows1; ++v) {
    for (int u = cols0; u < cols1; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * w + u;
      if (!mask_[i]) continue;
      float* t = T + 4 * i;
      const bool has_normal = t[0] != 0.f || t[1] != 0.f || t[2] != 0.f;
      const Eigen::Vector3f n(t[0], t[1], t[2]);
      probe_texel(fc, i, t);  // (reads the normal in place before it writes)
      if (!has_normal) continue;
      const float z = depth.depth[i];
      if (!(z > 0.f) || !std::isfinite(z)) continue;
      if (seen++ % stride != 0 || num_points_ == max_hand_points_) continue;
      HandPoint& hp = points_[static_cast<std::size_t>(num_points_++)];
      hp.p = depth.K.backproject(static_cast<float>(u), static_cast<float>(v), z);
      hp.n = n;
      hp.pixel = static_cast<std::int32_t>(i);
      hp.edge = edge_[i];
    }
  }
  normals_us_ = micros_since(t0);
  return num_points_ > 0;
}

void FramePrep::copy_normals(float* out, std::size_t pixels) const {
  for (std::size_t i = 0; i < pixels && 4 * i < texels_.size(); ++i)
    for (int k = 0; k < 3; ++k) out[3 * i + k] = texels_[4 * i + k];
}

FeatureContext FramePrep::context(const DepthView& depth) const {
  FeatureContext c = FeatureContext::full(depth, texels_.data(), mask_.data());
  c.normal_stride = 4;
  c.texels = texels_.data();
  return c;
}

// ---- PosePipeline -----------------------------------------------------------------------------

float PoseResult::mean_confidence() const { return palmtree::mean_confidence(confidence); }

bool PosePipeline::init(const PoseModelView& model, int max_w, int max_h) {
  m_ = nullptr;
  if (!model.validate()) return false;
  if (!prep_.init(max_w, max_h, model)) return false;
  if (model.depth_repair.enabled) {
    work_.assign(static_cast<std::size_t>(max_w) * max_h, 0.f);
    rows_.assign(kRepairScratchRows * static_cast<std::size_t>(max_w), 0.f);
  }
  const int budget = model.max_points();
  scratch_.reserve(5, budget * static_cast<int>(model.max_trees()), budget);
  m_ = &model;
  return true;
}

PoseResult PosePipeline::estimate(const DepthView& depth, const std::uint8_t* mask) {
  return run(depth, mask, nullptr);
}

PoseResult PosePipeline::estimate_given_palm(const DepthView& depth, const Joints& given,
                                             const std::uint8_t* mask) {
  return run(depth, mask, &given);
}

PoseResult PosePipeline::run(const DepthView& given_depth, const std::uint8_t* mask,
                             const Joints* given) {
  PoseResult r;
  for (auto& j : r.joints) j.setZero();  // Eigen does not zero on value-initialisation
  if (m_ == nullptr) return r;
  const auto t_all = Clock::now();
  DepthView depth = given_depth;
  const std::size_t px = static_cast<std::size_t>(std::max(depth.width(), 0)) *
                         static_cast<std::size_t>(std::max(depth.height(), 0));
  float repair_us = 0.f;
  if (m_->depth_repair.enabled && depth.depth != nullptr && px <= work_.size()) {
    std::copy(depth.depth, depth.depth + px, work_.data());
    r.repaired = repair_depth(work_.data(), depth.width(), depth.height(), depth.K.fx,
                              m_->depth_repair, rows_.data());
    depth.depth = work_.data();
    repair_us = micros_since(t_all);
  }
  const bool ok = prep_.run(depth, mask);
  r.stage_us[kStageSegment] = prep_.segment_us() + repair_us;  // the repair timed with it
  r.stage_us[kStageNormals] = prep_.normals_us();
  r.hand_points = prep_.num_points();
  if (!ok) {
    r.total_us = micros_since(t_all);
    return r;
  }
  detail::PoseOutcome o;
  detail::estimate_prepared(*m_, prep_, depth, scratch_, nullptr, given, nullptr, r.stage_us.data(),
                            &o);
  detail::copy_outcome(o, r);
  r.gesture_probs = o.gesture.probs;
  r.found = true;
  r.total_us = micros_since(t_all);
  return r;
}

}  // namespace palmtree
