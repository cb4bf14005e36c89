// Difference features on an analytic scene, and forest training / evaluation / serialisation.
#include <palmtree/features.h>
#include <palmtree/forest.h>
#include <palmtree/frames.h>
#include <palmtree/train/forest_train.h>
#include <catch2/catch.hpp>

#include <Eigen/Geometry>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <vector>

using Eigen::Matrix3f;
using Eigen::Vector3f;
using palmtree::FeatureContext;
using palmtree::FeatureKind;

namespace {

// An ellipsoid {x : |S^-1 A^T (x - c)| = 1}: centre c, axes A (rotation), semi-axes S.
struct Ellipsoid {
  Vector3f c;
  Matrix3f A;
  Vector3f s;
};

// Ray-cast depth and exact normals (toward the camera) of a set of ellipsoids.
struct Scene {
  palmtree::Intrinsics K = palmtree::Intrinsics::msra();
  std::vector<float> depth, normals;
  void render(const std::vector<Ellipsoid>& es) {
    const int w = K.width, h = K.height;
    depth.assign(static_cast<std::size_t>(w) * h, 0.0f);
    normals.assign(3 * depth.size(), 0.0f);
    for (int v = 0; v < h; ++v) {
      for (int u = 0; u < w; ++u) {
        const Vector3f d((u - K.cx) / K.fx, (v - K.cy) / K.fy, 1.0f);
        float best = 1e30f;
        Vector3f bn = Vector3f::Zero();
        for (const Ellipsoid& e : es) {
          const Vector3f inv = e.s.cwiseInverse();
          const Vector3f dd = (e.A.transpose() * d).cwiseProduct(inv);
          const Vector3f oo = (e.A.transpose() * (-e.c)).cwiseProduct(inv);
          const float a = dd.squaredNorm(), b = 2.0f * dd.dot(oo), c = oo.squaredNorm() - 1.0f;
          const float disc = b * b - 4 * a * c;
          if (disc < 0) continue;
          const float t = (-b - std::sqrt(disc)) / (2 * a);
          if (t <= 0 || t >= best) continue;
          best = t;
          const Vector3f y = oo + t * dd;  // unit-sphere coordinates
          Vector3f n = e.A * y.cwiseProduct(inv);
          n.normalize();
          if (n.dot(d) > 0) n = -n;
          bn = n;
        }
        if (best < 1e29f) {
          const std::size_t i = static_cast<std::size_t>(v) * w + u;
          depth[i] = best;  // d.z = 1, so t is the depth
          normals[3 * i] = bn.x();
          normals[3 * i + 1] = bn.y();
          normals[3 * i + 2] = bn.z();
        }
      }
    }
  }
  FeatureContext context() const {
    return FeatureContext::full(palmtree::DepthView{depth.data(), K}, normals.data());
  }
  Vector3f point(int u, int v) const {
    return K.backproject(static_cast<float>(u), static_cast<float>(v), depth[v * K.width + u]);
  }
  Vector3f normal(int u, int v) const {
    const std::size_t i = static_cast<std::size_t>(v) * K.width + u;
    return {normals[3 * i], normals[3 * i + 1], normals[3 * i + 2]};
  }
};

Matrix3f random_rotation(std::mt19937& g, float max_angle) {
  std::normal_distribution<float> n(0.0f, 1.0f);
  const Vector3f axis = Vector3f(n(g), n(g), n(g)).normalized();
  const float ang = std::uniform_real_distribution<float>(0.3f * max_angle, max_angle)(g);
  return Eigen::AngleAxisf(ang, axis).toRotationMatrix();
}

Ellipsoid transformed(const Ellipsoid& e, const Matrix3f& Q, const Vector3f& t) {
  return Ellipsoid{Q * e.c + t, Q * e.A, e.s};
}

}  // namespace

TEST_CASE("probes never read out of bounds and misses have the documented values",
          "[fcrf][features]") {
  Scene sc;
  sc.render({Ellipsoid{Vector3f(0, 0, 400), Matrix3f::Identity(), Vector3f(60, 40, 30)}});
  const FeatureContext c = sc.context();
  REQUIRE(c.ok(FeatureKind::kNormalDifference));
  REQUIRE(c.ok(FeatureKind::kDepthDifference));
  const Vector3f p = sc.point(160, 120);
  const Matrix3f R = Matrix3f::Identity();
  const float zero[3] = {0, 0, 0};
  const float off_image[3] = {5000, 0, 0};
  const float behind[3] = {0, 0, -1000};  // q.z < 0
  const float off_hand[3] = {0, 55, 0};   // beyond the 40 mm semi-axis: background pixel
  CHECK(palmtree::normal_difference(c, p, R, zero, zero) == Approx(1.0f));
  CHECK(palmtree::normal_difference(c, p, R, zero, off_image) == palmtree::kNormalMiss);
  CHECK(palmtree::normal_difference(c, p, R, behind, zero) == palmtree::kNormalMiss);
  CHECK(palmtree::normal_difference(c, p, R, off_hand, zero) == palmtree::kNormalMiss);
  const float bg = p.z() + palmtree::kDepthBackgroundOffset;
  CHECK(palmtree::depth_difference(c, p, R, zero, zero) == 0.0f);
  CHECK(palmtree::depth_difference(c, p, R, off_image, zero) == Approx(bg - p.z()));
  CHECK(palmtree::depth_difference(c, p, R, zero, behind) == Approx(p.z() - bg));
  CHECK(palmtree::depth_difference(c, p, R, off_hand, off_image) == 0.0f);
  const float huge[3] = {1e30f, -1e30f, 1e30f};
  const float nan[3] = {std::nanf(""), 0, 0};
  CHECK(palmtree::normal_difference(c, p, R, huge, nan) == palmtree::kNormalMiss);
  // A mask zero at the point turns hits into misses.
  std::vector<std::uint8_t> mask(sc.depth.size(), 1);
  mask[120 * 320 + 160] = 0;
  FeatureContext cm = c;
  cm.mask = mask.data();
  CHECK(palmtree::normal_difference(cm, p, R, zero, zero) == palmtree::kNormalMiss);
  // A crop: the same pixel read through an offset buffer.
  std::vector<float> crop_n(3 * 100 * 80, 0.0f);
  for (int v = 0; v < 80; ++v)
    for (int u = 0; u < 100; ++u)
      for (int k = 0; k < 3; ++k)
        crop_n[3 * (v * 100 + u) + k] = sc.normals[3 * ((v + 80) * 320 + (u + 110)) + k];
  FeatureContext cc = c;
  cc.u0 = 110;
  cc.v0 = 80;
  cc.width = 100;
  cc.height = 80;
  cc.normals = crop_n.data();
  cc.depth = nullptr;
  REQUIRE(cc.ok(FeatureKind::kNormalDifference));
  CHECK_FALSE(cc.ok(FeatureKind::kDepthDifference));
  const float d1[3] = {12, -7, 0}, d2[3] = {-20, 15, 3};
  CHECK(palmtree::normal_difference(cc, p, R, d1, d2) ==
        palmtree::normal_difference(c, p, R, d1, d2));
  CHECK(palmtree::normal_difference(cc, p, R, off_image, zero) == palmtree::kNormalMiss);
}

TEST_CASE("normal direction: the cosine between n(q1) and R delta2, and its misses",
          "[fcrf][features]") {
  Scene sc;
  sc.render({Ellipsoid{Vector3f(0, 0, 400), Matrix3f::Identity(), Vector3f(60, 40, 30)}});
  const FeatureContext c = sc.context();
  REQUIRE(c.ok(FeatureKind::kNormalDirection));
  FeatureContext no_normals = c;
  no_normals.normals = nullptr;
  CHECK_FALSE(no_normals.ok(FeatureKind::kNormalDirection));
  const Vector3f p = sc.point(160, 120);  // the ellipsoid's front: n = (0, 0, -1)
  REQUIRE(sc.normal(160, 120).z() < -0.999f);
  const Matrix3f I = Matrix3f::Identity();
  const float zero[3] = {0, 0, 0};
  const float toward[3] = {0, 0, -25};    // toward the camera: cos = 1 at any length
  const float sideways[3] = {30, 40, 0};  // in the image plane: cos = 0
  const float tilted[3] = {0, 3, -4};     // cos = 4 / 5
  using palmtree::normal_direction;
  CHECK(normal_direction(c, p, I, zero, toward) == Approx(1.0f).margin(1e-3));
  // Exact where the arithmetic is: a normal (0, 0, -1) against delta2 = (0, 0, -2): 2 / 2.
  std::vector<float> flat_n(sc.normals.size(), 0.0f);
  for (std::size_t i = 0; i < sc.depth.size(); ++i)
    flat_n[3 * i + 2] = sc.depth[i] > 0 ? -1.f : 0.f;
  FeatureContext cf = c;
  cf.normals = flat_n.data();
  const float two[3] = {0, 0, -2};
  CHECK(normal_direction(cf, p, I, zero, two) == 1.0f);
  CHECK(normal_direction(c, p, I, zero, sideways) == Approx(0.0f).margin(1e-3));
  CHECK(normal_direction(c, p, I, zero, tilted) == Approx(0.8f).margin(1e-3));
  // The direction turns with the frame: R maps delta2 = x onto the camera's -z.
  Matrix3f R;
  R << 0, 1, 0, 0, 0, -1, -1, 0, 0;  // columns x = (0, 0, -1), y = (1, 0, 0), z = (0, -1, 0)
  const float along_x[3] = {7, 0, 0};
  CHECK(normal_direction(c, p, R, zero, along_x) == Approx(1.0f).margin(1e-3));
  CHECK(normal_direction(c, p, I, zero, along_x) == Approx(0.0f).margin(1e-3));
  // q1 is probed, q2 is not: a delta2 far off the image still gives a value.
  const float far[3] = {0, 0, -5000};
  CHECK(normal_direction(c, p, I, zero, far) == Approx(1.0f).margin(1e-3));
  // Misses: delta2 = 0 (no direction), q1 off the image, behind the camera, off the hand,
  // a masked pixel, non-finite offsets.
  const float off_image[3] = {5000, 0, 0};
  const float behind[3] = {0, 0, -1000};
  const float off_hand[3] = {0, 55, 0};
  CHECK(normal_direction(c, p, I, zero, zero) == palmtree::kNormalMiss);
  CHECK(normal_direction(c, p, I, off_image, toward) == palmtree::kNormalMiss);
  CHECK(normal_direction(c, p, I, behind, toward) == palmtree::kNormalMiss);
  CHECK(normal_direction(c, p, I, off_hand, toward) == palmtree::kNormalMiss);
  const float nan[3] = {std::nanf(""), 0, 0};
  CHECK(normal_direction(c, p, I, nan, toward) == palmtree::kNormalMiss);
  std::vector<std::uint8_t> mask(sc.depth.size(), 1);
  mask[120 * 320 + 160] = 0;
  FeatureContext cm = c;
  cm.mask = mask.data();
  CHECK(normal_direction(cm, p, I, zero, toward) == palmtree::kNormalMiss);
  // evaluate_feature dispatches on the kind.
  CHECK(palmtree::evaluate_feature(c, FeatureKind::kNormalDirection, p, I, zero, tilted) ==
        normal_direction(c, p, I, zero, tilted));
  CHECK(palmtree::evaluate_feature(c, FeatureKind::kNormalDifference, p, I, zero, tilted) ==
        palmtree::normal_difference(c, p, I, zero, tilted));
}

TEST_CASE("normal difference is invariant to rigid motions, depth difference is not",
          "[fcrf][features]") {
  std::mt19937 g(5);
  const Ellipsoid base{Vector3f(0, 0, 450), Matrix3f::Identity(), Vector3f(90, 70, 45)};
  Scene s0;
  s0.render({base});
  const FeatureContext c0 = s0.context();
  std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
  int n_total = 0, n_agree = 0, d_agree = 0, n_miss_mismatch = 0, n_both = 0, n_both_agree = 0;
  int r_agree = 0, r_both = 0, r_both_agree = 0;  // the normal direction feature
  for (int trial = 0; trial < 8; ++trial) {
    const Matrix3f Q = random_rotation(g, 0.7f);  // up to 40 degrees
    const Vector3f t = base.c - Q * base.c + Vector3f(uni(g) * 30, uni(g) * 30, uni(g) * 50);
    Scene s1;
    s1.render({transformed(base, Q, t)});
    const FeatureContext c1 = s1.context();
    for (int k = 0; k < 40; ++k) {
      // A surface point seen fairly frontally before and after the motion.
      const int u = 160 + static_cast<int>(uni(g) * 40), v = 120 + static_cast<int>(uni(g) * 30);
      const Vector3f p = s0.point(u, v), n = s0.normal(u, v);
      if (n.z() > -0.6f) continue;
      const Vector3f p1 = Q * p + t;
      if ((Q * n).z() > -0.6f) continue;
      // Frame from the normal and a fixed reference point of the object (as eq. 10).
      const Vector3f ref = base.c + Vector3f(0, 60, -20);
      const palmtree::LocalFrame f0 = palmtree::mcp_frame(n, p, ref);
      const palmtree::LocalFrame f1 = palmtree::mcp_frame(Q * n, p1, Q * ref + t);
      // The probe point in s1 is the transformed point: use s1's own surface point at p1.
      for (int j = 0; j < 25; ++j) {
        // Probes near the tangent plane (the paper's offsets reach along the surface).
        const float d1[3] = {uni(g) * 40, uni(g) * 40, uni(g) * 4};
        const float d2[3] = {uni(g) * 40, uni(g) * 40, uni(g) * 4};
        const float fn0 = palmtree::normal_difference(c0, p, f0.R, d1, d2);
        const float fn1 = palmtree::normal_difference(c1, p1, f1.R, d1, d2);
        const float fd0 = palmtree::depth_difference(c0, p, f0.R, d1, d2);
        const float fd1 = palmtree::depth_difference(c1, p1, f1.R, d1, d2);
        ++n_total;
        n_agree += std::fabs(fn0 - fn1) < 0.1f;
        n_miss_mismatch += (fn0 == palmtree::kNormalMiss) != (fn1 == palmtree::kNormalMiss);
        if (fn0 != palmtree::kNormalMiss && fn1 != palmtree::kNormalMiss) {
          ++n_both;
          n_both_agree += std::fabs(fn0 - fn1) < 0.1f;
        }
        d_agree += std::fabs(fd0 - fd1) < 3.0f;
        const float fr0 = palmtree::normal_direction(c0, p, f0.R, d1, d2);
        const float fr1 = palmtree::normal_direction(c1, p1, f1.R, d1, d2);
        r_agree += std::fabs(fr0 - fr1) < 0.1f;
        if (fr0 != palmtree::kNormalMiss && fr1 != palmtree::kNormalMiss) {
          ++r_both;
          r_both_agree += std::fabs(fr0 - fr1) < 0.1f;
        }
      }
    }
  }
  REQUIRE(n_total > 2000);
  const double fn = static_cast<double>(n_agree) / n_total;
  const double fd = static_cast<double>(d_agree) / n_total;
  std::printf(
      "feature invariance over %d probes: normal diff agrees (|df| < 0.1) %.1f %% (hit/miss "
      "differs %.1f %%; %.1f %% of the probes hitting in both), depth diff agrees (|df| < 3 mm) "
      "%.1f %%\n",
      n_total, 100 * fn, 100.0 * n_miss_mismatch / n_total, 100.0 * n_both_agree / n_both,
      100 * fd);
  CHECK(fn > 0.8);
  CHECK(static_cast<double>(n_both_agree) / n_both > 0.95);
  CHECK(fd < 0.6);
  CHECK(fn > fd + 0.3);
  REQUIRE(r_both > 1000);
  const double fr = static_cast<double>(r_agree) / n_total;
  std::printf("normal direction agrees (|df| < 0.1) %.1f %% (%.1f %% of those hitting in both)\n",
              100 * fr, 100.0 * r_both_agree / r_both);
  CHECK(fr > 0.8);
  CHECK(static_cast<double>(r_both_agree) / r_both > 0.95);
  CHECK(fr > fd + 0.3);
}

namespace {

// Toy regression: per frame a "palm" ellipsoid with a "finger" ellipsoid; two joints, the palm
// centre and the finger tip, from surface points with the frame of eq. (10) built with a
// reference point straight above the point (a reference AT the target, the palm centre, makes
// the frame spin for points right above it). The normal differences tell where on the shape a
// point lies, hence its offsets.
struct ToyData {
  std::vector<Scene> scenes;
  std::vector<Vector3f> tips;
  palmtree::train::ForestTrainSet set;
  std::vector<int> frame_of;  // per sample
};

ToyData make_toy(int frames, int points_per_frame, std::uint32_t seed) {
  ToyData d;
  d.scenes.resize(frames);
  d.set.num_joints = 2;
  std::mt19937 g(seed);
  std::uniform_real_distribution<float> uni(-1.0f, 1.0f);
  for (int f = 0; f < frames; ++f) {
    // A "palm" ellipsoid and a "finger" ellipsoid sticking out at its +x end, bent toward +y
    // by a random angle: the target is the finger's tip (unambiguous, unlike a lone ellipsoid).
    const Matrix3f A = random_rotation(g, 1.0f);  // palm roughly facing the camera
    const Ellipsoid palm{Vector3f(uni(g) * 30, uni(g) * 30, 430 + uni(g) * 40), A,
                         Vector3f(50 + 8 * uni(g), 40 + 6 * uni(g), 18 + 3 * uni(g))};
    const float bend = 0.6f * uni(g);
    const Matrix3f B = A * Eigen::AngleAxisf(bend, Vector3f::UnitZ()).toRotationMatrix();
    const float len = 35 + 8 * uni(g);
    const Vector3f base = palm.c + A.col(0) * (palm.s.x() - 5);
    const Ellipsoid finger{base + B.col(0) * len, B, Vector3f(len, 9, 8)};
    d.scenes[f].render({palm, finger});
    const Vector3f tip = finger.c + B.col(0) * len;
    d.tips.push_back(tip);
    const std::uint32_t ci = d.set.add_context(d.scenes[f].context());
    int got = 0;
    for (int tries = 0; got < points_per_frame && tries < 50 * points_per_frame; ++tries) {
      const int u = 160 + static_cast<int>(uni(g) * 110), v = 120 + static_cast<int>(uni(g) * 100);
      if (d.scenes[f].depth[v * 320 + u] <= 0) continue;
      const Vector3f p = d.scenes[f].point(u, v), n = d.scenes[f].normal(u, v);
      const palmtree::LocalFrame fr = palmtree::mcp_frame(n, p, p + Vector3f(0, -100, 0));
      if (!fr.valid) continue;
      const Vector3f joints[2] = {palm.c, tip};
      d.set.add(ci, p, fr.R, joints);
      d.frame_of.push_back(f);
      ++got;
    }
  }
  return d;
}

// Weighted mean of the trees' leaf offsets for sample i of a set.
Vector3f predict(const palmtree::ForestView& fv, const palmtree::train::ForestTrainSet& s,
                 std::size_t i, int joint) {
  const palmtree::train::ForestSample& x = s.samples[i];
  Vector3f acc = Vector3f::Zero();
  float w = 0.0f;
  for (std::uint32_t t = 0; t < fv.num_trees; ++t) {
    const palmtree::LeafVote& lv =
        fv.leaf(fv.evaluate_tree(t, s.contexts[x.context], x.p, x.R))[joint];
    acc += (lv.weight + 1e-3f) * Vector3f(lv.offset[0], lv.offset[1], lv.offset[2]);
    w += lv.weight + 1e-3f;
  }
  return acc / w;
}

// Joint k's target (offset) of sample i.
Vector3f target(const palmtree::train::ForestTrainSet& set, std::size_t i, int k) {
  const float* t = set.targets.data() + 6 * i + 3 * k;
  return Vector3f(t[0], t[1], t[2]);
}

// Nodes of a forest splitting on kind k; with no kind given, all split nodes.
int count_splits(const palmtree::train::Forest& f, const FeatureKind* k = nullptr) {
  int c = 0;
  for (const palmtree::ForestNode& n : f.nodes)
    c += !n.is_leaf() && (k == nullptr || n.kind == static_cast<std::uint8_t>(*k));
  return c;
}
int count_splits(const palmtree::train::Forest& f, FeatureKind k) { return count_splits(f, &k); }

}  // namespace

TEST_CASE("a forest beats the constant-mean baseline on held-out data", "[fcrf][forest]") {
  ToyData train = make_toy(40, 250, 1);
  ToyData test = make_toy(10, 100, 2);
  palmtree::train::ForestTrainParams P;
  P.num_trees = 3;
  P.max_depth = 12;
  P.min_samples_leaf = 10;
  P.candidate_features = 100;
  P.offset_range = 40.0f;
  P.seed = 42;
  std::size_t calls = 0, last_done = 0, last_total = 0;
  palmtree::train::ForestTrainStats st;
  const palmtree::train::Forest forest = palmtree::train::train_forest(
      train.set, FeatureKind::kNormalDifference, P,
      [&](std::size_t done, std::size_t total) {
        ++calls;
        CHECK(done >= last_done);
        last_done = done;
        last_total = total;
      },
      &st);
  const palmtree::ForestView fv = forest.view();
  REQUIRE(fv.validate());
  CHECK(fv.num_trees == 3);
  CHECK(calls > 0);
  CHECK(last_done == last_total);
  CHECK(last_total == 3 * train.set.size());
  CHECK(st.depth_reached <= 12);

  for (int k = 0; k < 2; ++k) {
    Vector3f mean = Vector3f::Zero();
    for (std::size_t i = 0; i < train.set.size(); ++i) mean += target(train.set, i, k);
    mean /= static_cast<float>(train.set.size());
    double err_forest = 0, err_base = 0, err_train = 0;
    for (std::size_t i = 0; i < test.set.size(); ++i) {
      err_forest += (predict(fv, test.set, i, k) - target(test.set, i, k)).norm();
      err_base += (mean - target(test.set, i, k)).norm();
    }
    for (std::size_t i = 0; i < train.set.size(); ++i) {
      err_train += (predict(fv, train.set, i, k) - target(train.set, i, k)).norm();
    }
    err_forest /= test.set.size();
    err_base /= test.set.size();
    err_train /= train.set.size();
    std::printf(
        "toy regression, joint %d (%s), held out: forest %.1f mm, constant mean %.1f mm; "
        "training set: forest %.1f mm (%zu nodes)\n",
        k, k == 0 ? "palm centre" : "finger tip", err_forest, err_base, err_train,
        forest.nodes.size());
    CHECK(err_forest < 0.7 * err_base);
    CHECK(err_train < err_forest);
  }

  // Votes through the runtime API land near the truth for a typical held-out point.
  palmtree::Vote storage[2][8];
  palmtree::VoteBuffer buf[2] = {{storage[0], 8}, {storage[1], 8}};
  const palmtree::train::ForestSample& x = test.set.samples[0];
  CHECK(palmtree::add_votes(fv, test.set.contexts[x.context], x.p, x.R, buf) == 6);
  CHECK(buf[0].count == 3);
  CHECK(buf[1].count == 3);
}

TEST_CASE("training is deterministic for any thread count, and blobs round-trip",
          "[fcrf][forest]") {
  ToyData d = make_toy(12, 200, 9);
  palmtree::train::ForestTrainParams P;
  P.num_trees = 2;
  P.max_depth = 20;
  P.min_samples_leaf = 5;
  P.candidate_features = 60;
  P.max_split_samples = 500;
  P.sample_fraction = 0.8f;
  P.seed = 77;
  P.num_threads = 1;
  P.offset_grid = 0.f;  // continuous offsets: every split in the float layout (33 bytes)
  const auto f1 = palmtree::train::train_forest(d.set, FeatureKind::kNormalDifference, P);
  P.num_threads = 2;
  const auto f2 = palmtree::train::train_forest(d.set, FeatureKind::kNormalDifference, P);
  P.num_threads = 3;
  const auto f3 = palmtree::train::train_forest(d.set, FeatureKind::kNormalDifference, P);
  const std::vector<std::uint8_t> b1 = f1.serialize(), b2 = f2.serialize(), b3 = f3.serialize();
  CHECK(f1.nodes.size() > 50);
  CHECK(b1 == b2);
  CHECK(b1 == b3);
  P.seed = 78;
  const auto f4 = palmtree::train::train_forest(d.set, FeatureKind::kNormalDifference, P);
  CHECK(f4.serialize() != b1);

  // Round trip.
  const palmtree::train::Forest r = palmtree::train::Forest::deserialize(b1.data(), b1.size());
  CHECK(r.serialize() == b1);
  CHECK(r.view().validate());
  // Corruptions are refused.
  std::vector<std::uint8_t> bad = b1;
  bad[0] = 'X';
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(bad.data(), bad.size()),
                  palmtree::train::Error);
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(b1.data(), b1.size() - 1),
                  palmtree::train::Error);
  // Version 4 (the trainer's pre-order): a leaf is its tag byte; a split its tag, 6 float
  // offsets (off the grid here) and its threshold as int16 steps of the compact grid; votes of 8
  // bytes (on the compact grids); no right-child or leaf indices (rebuilt from the pre-order).
  const std::size_t node0 = 24 + 4 * (f1.num_trees() + 1);  // versions 1-3: no flags word
  const std::size_t node4 = node0 + 4;
  std::size_t leaves = 0;
  for (const auto& n : f1.nodes) leaves += n.is_leaf() ? 1 : 0;
  CHECK(b1[4] == 4);
  CHECK(b1.size() == node4 + leaves + 27 * (f1.nodes.size() - leaves) + 8 * f1.leaves.size());
  CHECK(std::memcmp(r.nodes.data(), f1.nodes.data(),
                    sizeof(palmtree::ForestNode) * f1.nodes.size()) == 0);
  CHECK(std::memcmp(r.leaves.data(), f1.leaves.data(),
                    sizeof(palmtree::LeafVote) * f1.leaves.size()) == 0);
  // A leaf's tag turned into a split kind, or the first split's into a leaf: the pre-order no
  // longer fits the header's counts or ends a tree in a split.
  REQUIRE(f1.nodes[0].kind != palmtree::kLeafNode);
  std::size_t at = node4, first_leaf = 0;
  while (!f1.nodes[first_leaf].is_leaf()) {
    at += 27;
    ++first_leaf;
  }
  bad = b1;
  bad[at] = static_cast<std::uint8_t>(FeatureKind::kNormalDifference);
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(bad.data(), bad.size()),
                  palmtree::train::Error);
  bad = b1;
  bad[node4] = palmtree::kLeafNode;
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(bad.data(), bad.size()),
                  palmtree::train::Error);
  bad = b1;
  bad[24] = 0x02;  // an unknown flag
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(bad.data(), bad.size()),
                  palmtree::train::Error);
  // Version 1 blobs (36 bytes per node, written before 14 Dec 2026) still load, to the same nodes.
  std::vector<std::uint8_t> v1(b1.begin(), b1.begin() + 24);  // magic, version, counts
  v1[4] = 1;
  const auto put = [&v1](const void* p, std::size_t n) {
    const auto* c = static_cast<const std::uint8_t*>(p);
    v1.insert(v1.end(), c, c + n);
  };
  put(f1.tree_begin.data(), 4 * f1.tree_begin.size());
  REQUIRE(v1.size() == node0);
  for (const auto& n : f1.nodes) {
    put(n.delta1, 12);
    put(n.delta2, 12);
    put(&n.threshold, 4);
    put(&n.right, 4);
    const std::uint32_t kind = n.kind;
    put(&kind, 4);
  }
  put(f1.leaves.data(), 16 * f1.leaves.size());
  const palmtree::train::Forest old = palmtree::train::Forest::deserialize(v1.data(), v1.size());
  CHECK(old.serialize() == b1);  // written again as version 4
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(v1.data(), v1.size() - 16),
                  palmtree::train::Error);
  // On the default offset grid every split's offsets are int16 steps, and version 4 stores
  // such a split in 15 bytes; read back, the nodes are the same bit for bit.
  P.offset_grid = palmtree::train::kOffsetGridMm;
  const auto g = palmtree::train::train_forest(d.set, FeatureKind::kNormalDifference, P);
  std::size_t g_leaves = 0;
  for (const auto& n : g.nodes) {
    std::int16_t q[6];
    if (n.is_leaf())
      ++g_leaves;
    else
      CHECK(palmtree::train::offsets_on_grid(n, q));
  }
  const std::vector<std::uint8_t> bg = g.serialize();
  const std::size_t g0 = 28 + 4 * (g.num_trees() + 1);
  CHECK(bg.size() == g0 + g_leaves + 15 * (g.nodes.size() - g_leaves) + 8 * g.leaves.size());
  const palmtree::train::Forest gr = palmtree::train::Forest::deserialize(bg.data(), bg.size());
  REQUIRE(gr.nodes.size() == g.nodes.size());
  CHECK(std::memcmp(gr.nodes.data(), g.nodes.data(),
                    sizeof(palmtree::ForestNode) * g.nodes.size()) == 0);
  CHECK(gr.serialize() == bg);
  CHECK_THROWS_AS(palmtree::train::Forest::deserialize(bg.data(), bg.size() - 1),
                  palmtree::train::Error);
  // A split off the grid (here a -0 offset, which would read back as +0) keeps the float layout.
  palmtree::train::Forest mixed_layout = g;
  std::size_t first_split = 0;
  while (mixed_layout.nodes[first_split].is_leaf()) ++first_split;
  mixed_layout.nodes[first_split].delta2[0] = -0.0f;
  const std::vector<std::uint8_t> bm = mixed_layout.serialize();
  CHECK(bm.size() == bg.size() + 12);
  const palmtree::train::Forest mr = palmtree::train::Forest::deserialize(bm.data(), bm.size());
  CHECK(std::signbit(mr.nodes[first_split].delta2[0]));

  // A classification forest (every vote (0, 0, 0) or (100, 0, 0), two joints here; the gesture
  // forest's) stores each vote in 2 bytes, the same votes bit for bit; a bad class offset throws.
  palmtree::train::Forest cls = g;
  cls.num_joints = 2;
  cls.leaves.clear();
  for (std::size_t l = 0; l < g.leaves.size() / g.num_joints; ++l)
    for (int k = 0; k < 2; ++k) {
      palmtree::LeafVote v = g.leaves[l * g.num_joints];
      v.offset[0] = (l + static_cast<std::size_t>(k)) % 3 == 0 ? 100.0f : 0.0f;
      v.offset[1] = v.offset[2] = 0.0f;
      cls.leaves.push_back(v);
    }
  REQUIRE(cls.view().validate());
  const std::vector<std::uint8_t> bc = cls.serialize();
  palmtree::train::Forest not_cls = cls;
  not_cls.leaves[1].offset[1] = palmtree::train::kVoteGridMm;  // one vote off the classes
  const std::vector<std::uint8_t> bn = not_cls.serialize();
  CHECK(bc.size() + 6 * cls.leaves.size() == bn.size() + 4);
  const palmtree::train::Forest cr = palmtree::train::Forest::deserialize(bc.data(), bc.size());
  REQUIRE(cr.leaves.size() == cls.leaves.size());
  CHECK(std::memcmp(cr.leaves.data(), cls.leaves.data(),
                    cls.leaves.size() * sizeof(palmtree::LeafVote)) == 0);
  std::vector<std::uint8_t> bad_unit = bc;
  const std::size_t unit_at = 28;  // magic, version, 4 counts, flags, then the unit
  REQUIRE(bad_unit.size() > unit_at + 4);
  std::memset(bad_unit.data() + unit_at, 0, 4);
  CHECK_THROWS_WITH(palmtree::train::Forest::deserialize(bad_unit.data(), bad_unit.size()),
                    Catch::Contains("class vote offset"));

  // Depth difference forests train too.
  P.num_trees = 1;
  const auto fd = palmtree::train::train_forest(d.set, FeatureKind::kDepthDifference, P);
  CHECK(fd.view().validate());
  CHECK(fd.nodes[0].kind == static_cast<std::uint8_t>(FeatureKind::kDepthDifference));

  // Input errors throw.
  palmtree::train::ForestTrainSet empty;
  CHECK_THROWS_AS(palmtree::train::train_forest(empty, FeatureKind::kNormalDifference, P),
                  palmtree::train::Error);
  palmtree::train::ForestTrainSet wrong = d.set;
  wrong.samples[3].context = 999;
  CHECK_THROWS_AS(palmtree::train::train_forest(wrong, FeatureKind::kNormalDifference, P),
                  palmtree::train::Error);
}

// Training speed (not a pass/fail test): run with `test_fcrf "[.speed]"`.
TEST_CASE("bagging: bootstrap replicates, deterministic, and still beats the constant mean",
          "[fcrf][forest]") {
  ToyData train = make_toy(40, 250, 1);
  ToyData test = make_toy(10, 100, 2);
  palmtree::train::ForestTrainParams P;
  P.num_trees = 3;
  P.max_depth = 12;
  P.min_samples_leaf = 10;
  P.candidate_features = 100;
  P.offset_range = 40.0f;
  P.seed = 42;
  P.num_threads = 1;
  const auto plain = palmtree::train::train_forest(train.set, FeatureKind::kNormalDifference, P);
  P.bootstrap = true;
  std::size_t last_total = 0;
  const auto bag =
      palmtree::train::train_forest(train.set, FeatureKind::kNormalDifference, P,
                                    [&](std::size_t, std::size_t total) { last_total = total; });
  P.num_threads = 2;
  const auto bag2 = palmtree::train::train_forest(train.set, FeatureKind::kNormalDifference, P);
  CHECK(bag.serialize() == bag2.serialize());
  CHECK(bag.serialize() != plain.serialize());
  // Each sample has Poisson(1) copies per tree (a Poisson bootstrap, drawn from its id): about
  // N per tree in all (sd sqrt(3 N) = 173 here), with some samples absent and some repeated.
  const double n3 = 3.0 * static_cast<double>(train.set.size());
  CHECK(std::abs(static_cast<double>(last_total) - n3) < 4.0 * std::sqrt(n3));
  CHECK(last_total != 3 * train.set.size());
  const palmtree::ForestView fv = bag.view();
  REQUIRE(fv.validate());
  CHECK(fv.num_trees == 3);
  for (int k = 0; k < 2; ++k) {
    Vector3f mean = Vector3f::Zero();
    for (std::size_t i = 0; i < train.set.size(); ++i) mean += target(train.set, i, k);
    mean /= static_cast<float>(train.set.size());
    double err_forest = 0, err_base = 0;
    for (std::size_t i = 0; i < test.set.size(); ++i) {
      err_forest += (predict(fv, test.set, i, k) - target(test.set, i, k)).norm();
      err_base += (mean - target(test.set, i, k)).norm();
    }
    CHECK(err_forest < 0.7 * err_base);
  }
}

TEST_CASE("mixed forests split on both kinds, as their fraction says", "[fcrf][forest]") {
  using palmtree::SplitFeatures;
  ToyData d = make_toy(12, 200, 9);
  palmtree::train::ForestTrainParams P;
  P.num_trees = 2;
  P.max_depth = 12;
  P.min_samples_leaf = 5;
  P.candidate_features = 40;
  P.seed = 5;
  P.num_threads = 2;
  const auto mixed = palmtree::train::train_forest(d.set, SplitFeatures::kMixed, P);
  REQUIRE(mixed.view().validate());
  const int nn = count_splits(mixed, FeatureKind::kNormalDifference);
  const int nd = count_splits(mixed, FeatureKind::kDepthDifference);
  INFO("normal splits " << nn << ", depth splits " << nd);
  CHECK(nn > 0);
  CHECK(nd > 0);
  // Deterministic whatever the thread count.
  P.num_threads = 1;
  CHECK(palmtree::train::train_forest(d.set, SplitFeatures::kMixed, P).serialize() ==
        mixed.serialize());
  // The fraction decides the kinds: 0 -> normal differences only, 1 -> depth differences only.
  P.mixed_depth_fraction = 0.0f;
  const auto only_n = palmtree::train::train_forest(d.set, SplitFeatures::kMixed, P);
  CHECK(count_splits(only_n, FeatureKind::kDepthDifference) == 0);
  CHECK(count_splits(only_n, FeatureKind::kNormalDifference) > 0);
  P.mixed_depth_fraction = 1.0f;
  const auto only_d = palmtree::train::train_forest(d.set, SplitFeatures::kMixed, P);
  CHECK(count_splits(only_d, FeatureKind::kNormalDifference) == 0);
  CHECK(count_splits(only_d, FeatureKind::kDepthDifference) > 0);
  // Leaves reached through the runtime view equal the training-side evaluation for every sample:
  // the runtime dispatches each node on its own kind.
  const palmtree::ForestView fv = mixed.view();
  int agree = 0;
  for (std::size_t i = 0; i < d.set.size(); ++i) {
    const palmtree::train::ForestSample& x = d.set.samples[i];
    const palmtree::FeatureContext& c = d.set.contexts[x.context];
    std::uint32_t node = fv.tree_begin[0];
    while (!fv.nodes[node].is_leaf()) {
      const palmtree::ForestNode& n = fv.nodes[node];
      const float v = n.kind == static_cast<std::uint8_t>(FeatureKind::kDepthDifference)
                          ? palmtree::depth_difference(c, x.p, x.R, n.delta1, n.delta2)
                          : palmtree::normal_difference(c, x.p, x.R, n.delta1, n.delta2);
      node = v < n.threshold ? node + 1 : n.right;
    }
    agree += fv.evaluate_tree(0, c, x.p, x.R) == fv.nodes[node].right;
  }
  CHECK(agree == static_cast<int>(d.set.size()));
  // Bad fractions, and contexts without normals, are refused for mixed forests.
  P.mixed_depth_fraction = 1.5f;
  CHECK_THROWS_AS(palmtree::train::train_forest(d.set, SplitFeatures::kMixed, P),
                  palmtree::train::Error);
  P.mixed_depth_fraction = 0.5f;
  palmtree::train::ForestTrainSet no_normals = d.set;
  for (auto& c : no_normals.contexts) c.normals = nullptr;
  CHECK_THROWS_AS(palmtree::train::train_forest(no_normals, SplitFeatures::kMixed, P),
                  palmtree::train::Error);
  CHECK(palmtree::train::train_forest(no_normals, SplitFeatures::kDepth, P).view().validate());
}

TEST_CASE("normal direction forests split on that kind only and beat the constant mean",
          "[fcrf][forest]") {
  using palmtree::SplitFeatures;
  ToyData train = make_toy(40, 250, 1);
  ToyData test = make_toy(10, 100, 2);
  palmtree::train::ForestTrainParams P;
  P.num_trees = 2;
  P.max_depth = 12;
  P.min_samples_leaf = 10;
  P.candidate_features = 100;
  P.offset_range = 40.0f;
  P.seed = 42;
  P.num_threads = 2;
  const auto forest = palmtree::train::train_forest(train.set, SplitFeatures::kDirection, P);
  const palmtree::ForestView fv = forest.view();
  REQUIRE(fv.validate());
  const int splits = count_splits(forest);
  CHECK(splits > 20);
  CHECK(count_splits(forest, FeatureKind::kNormalDirection) == splits);
  // Deterministic whatever the thread count.
  P.num_threads = 1;
  CHECK(palmtree::train::train_forest(train.set, SplitFeatures::kDirection, P).serialize() ==
        forest.serialize());
  // The finger tip from held-out frames: better than the training targets' mean.
  double err_forest = 0, err_base = 0;
  Vector3f mean = Vector3f::Zero();
  for (std::size_t i = 0; i < train.set.size(); ++i) mean += target(train.set, i, 1);
  mean /= static_cast<float>(train.set.size());
  for (std::size_t i = 0; i < test.set.size(); ++i) {
    err_forest += (predict(fv, test.set, i, 1) - target(test.set, i, 1)).norm();
    err_base += (mean - target(test.set, i, 1)).norm();
  }
  std::printf("toy regression, finger tip, normal direction forest %.1f mm, constant mean %.1f\n",
              err_forest / test.set.size(), err_base / test.set.size());
  CHECK(err_forest < 0.7 * err_base);
  // The runtime view refuses an unknown kind (3) and a nonzero offset below 2^-60 mm.
  palmtree::train::Forest bad = forest;
  bad.nodes[0].kind = 3;
  CHECK_FALSE(bad.view().validate());
  bad = forest;
  bad.nodes[0].delta2[1] = 1e-20f;
  CHECK_FALSE(bad.view().validate());
  // Direction-or-depth forests split on both of those kinds and no other.
  P.num_threads = 2;
  const auto dd = palmtree::train::train_forest(train.set, SplitFeatures::kDirectionDepth, P);
  REQUIRE(dd.view().validate());
  const int dd_dir = count_splits(dd, FeatureKind::kNormalDirection);
  const int dd_depth = count_splits(dd, FeatureKind::kDepthDifference);
  const int dd_splits = count_splits(dd);
  CHECK(dd_dir > 0);
  CHECK(dd_depth > 0);
  CHECK(dd_dir + dd_depth == dd_splits);
  // Contexts without normals are refused.
  palmtree::train::ForestTrainSet no_normals = train.set;
  for (auto& c : no_normals.contexts) c.normals = nullptr;
  CHECK_THROWS_AS(palmtree::train::train_forest(no_normals, SplitFeatures::kDirection, P),
                  palmtree::train::Error);
}

TEST_CASE("forest training speed", "[.speed]") {
  const int frames = 50, per = 1000;
  ToyData d = make_toy(frames, per, 21);
  for (int threads : {1, 2}) {
    palmtree::train::ForestTrainParams P;
    P.num_trees = 2;
    P.max_depth = 20;
    P.min_samples_leaf = 20;
    P.candidate_features = 300;
    P.thresholds_per_feature = 10;
    P.max_split_samples = 2048;
    P.num_threads = threads;
    palmtree::train::ForestTrainStats st;
    const auto f = palmtree::train::train_forest(d.set, FeatureKind::kNormalDifference, P, {}, &st);
    std::printf(
        "speed: %zu samples, %d trees, depth <= 20 (reached %d), %d candidates, %d threads: "
        "%.1f s (%.1f s per tree), %.0f samples/s per tree, %.1f ns per feature "
        "evaluation (%.2e evaluations), %zu nodes\n",
        d.set.size(), P.num_trees, st.depth_reached, P.candidate_features, threads, st.seconds,
        st.seconds / P.num_trees, d.set.size() * P.num_trees / st.seconds,
        1e9 * st.seconds * threads / st.feature_evaluations, st.feature_evaluations,
        f.nodes.size());
  }
  SUCCEED();
}

TEST_CASE("merge_similar_leaves merges sibling leaves within the distance, bottom up",
          "[fcrf][forest]") {
  // Tree 0: split 0 -> (split 1 -> leaf A (0, 0, 0) w 0.5, leaf B (1, 0, 0) w 0.3), leaf C (10, 0,
  // 0) w 1. Tree 1: split -> leaf D, leaf E, two joints each: joint 0 equal, joint 1 30 mm apart.
  auto split = [](std::uint32_t right) {
    palmtree::ForestNode n{};
    n.kind = static_cast<std::uint8_t>(FeatureKind::kNormalDirection);
    n.delta2[0] = 1.f;
    n.threshold = 0.5f;
    n.right = right;
    return n;
  };
  auto leaf = [](std::uint32_t index) {
    palmtree::ForestNode n{};
    n.kind = palmtree::kLeafNode;
    n.right = index;
    return n;
  };
  palmtree::train::Forest f;
  f.num_joints = 2;
  f.nodes = {split(4), split(3), leaf(0), leaf(1), leaf(2), split(7), leaf(3), leaf(4)};
  f.tree_begin = {0, 5, 8};
  f.leaves = {{{0, 0, 0}, 0.5f}, {{0, 0, 0}, 0.5f}, {{1, 0, 0}, 0.3f}, {{1, 0, 0}, 0.3f},
              {{10, 0, 0}, 1.f}, {{10, 0, 0}, 1.f}, {{2, 2, 2}, 0.2f}, {{0, 0, 0}, 0.2f},
              {{2, 2, 2}, 0.6f}, {{0, 30, 0}, 0.6f}};
  REQUIRE(f.view().validate());
  SECTION("nothing within the distance") {
    palmtree::train::Forest g = f;
    CHECK(palmtree::train::merge_similar_leaves(g, 0.5f, false) == 0);
    CHECK(g.serialize() == f.serialize());
  }
  SECTION("one level") {
    palmtree::train::Forest g = f;
    CHECK(palmtree::train::merge_similar_leaves(g, 2.f, false) == 1);
    REQUIRE(g.view().validate());
    CHECK(g.nodes.size() == 6);
    CHECK(g.tree_begin == std::vector<std::uint32_t>{0, 3, 6});
    REQUIRE(g.num_leaves() == 4);
    CHECK(g.nodes[1].is_leaf());
    CHECK(g.nodes[0].right == 2);
    // (0.5 * 0 + 0.3 * 1) / 0.8 = 0.375; weight (0.5 + 0.3) / 2.
    const palmtree::LeafVote& m = g.leaves[2 * g.nodes[1].right];
    CHECK(m.offset[0] == Approx(0.375f));
    CHECK(m.weight == Approx(0.4f));
    // Tree 1 keeps its split: joint 1's votes are 30 mm apart.
    CHECK_FALSE(g.nodes[3].is_leaf());
  }
  SECTION("two levels, and the compact grids") {
    palmtree::train::Forest g = f;
    CHECK(palmtree::train::merge_similar_leaves(g, 20.f) == 2);
    REQUIRE(g.view().validate());
    CHECK(g.tree_begin == std::vector<std::uint32_t>{0, 1, 4});
    CHECK(g.nodes[0].is_leaf());
    const palmtree::LeafVote& m = g.leaves[2 * g.nodes[0].right];
    // (0.4 * 0.375 + 1 * 10) / 1.4 = 7.25 (on the 2^-5 mm grid), weight 0.7 (on k / 32767).
    CHECK(m.offset[0] == 7.25f);
    CHECK(m.weight == std::nearbyint(0.7f * palmtree::train::kWeightGridSteps) /
                          palmtree::train::kWeightGridSteps);
    CHECK(palmtree::train::merge_similar_leaves(g, 40.f) == 1);  // now tree 1 too
    CHECK(g.nodes.size() == 2);
  }
}
