// Training and evaluating the normal tree on analytic scenes (spheres, finger-like cylinders,
// tilted discs) whose exact normals are known in closed form.
#include <palmtree/normal_tree.h>
#include <palmtree/normals.h>
#include <palmtree/train/normal_tree_train.h>

#include <Eigen/Geometry>
#include <atomic>
#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <random>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

// A scene of 1 sphere (palm-sized), 2-3 cylinders (finger-sized) and sometimes a tilted disc,
// ray cast at the MSRA intrinsics; depth = z of the nearest hit, normals exact.
Frame analytic_frame(std::uint64_t seed) {
  std::mt19937_64 rng(seed * 7919 + 13);
  std::uniform_real_distribution<float> U(0.0f, 1.0f);
  auto uni = [&](float a, float b) { return a + (b - a) * U(rng); };
  Frame f;
  f.resize(Intrinsics::msra());
  f.source = "analytic#" + std::to_string(seed);
  const std::size_t n = static_cast<std::size_t>(f.width()) * f.height();
  f.normals.assign(3 * n, 0.0f);
  const float zc = uni(280.0f, 450.0f);
  struct Sphere {
    Eigen::Vector3f c;
    float r;
  } sphere{{uni(-30, 30), uni(-30, 30), zc}, uni(25.0f, 45.0f)};
  struct Cyl {
    Eigen::Vector3f c, a;
    float r, half;
  };
  std::vector<Cyl> cyls;
  const int nc = 2 + static_cast<int>(U(rng) * 2);
  for (int i = 0; i < nc; ++i) {
    const float ang = uni(0.0f, 6.2832f);
    Eigen::Vector3f a(std::cos(ang), std::sin(ang), uni(-0.6f, 0.6f));
    a.normalize();
    const Eigen::Vector3f c = sphere.c +
                              Eigen::Vector3f(std::cos(ang), std::sin(ang), 0) * (sphere.r + 15) +
                              Eigen::Vector3f(0, 0, uni(-30.0f, 10.0f));
    cyls.push_back(Cyl{c, a, uni(7.0f, 11.0f), uni(20.0f, 45.0f)});
  }
  const bool disc = U(rng) < 0.5f;
  Eigen::Vector3f dn(uni(-0.8f, 0.8f), uni(-0.8f, 0.8f), -1.0f);
  dn.normalize();
  const Eigen::Vector3f dc(uni(-40, 40), uni(-40, 40), zc + uni(-20.0f, 40.0f));
  const float dr = uni(25.0f, 50.0f);

  for (int v = 0; v < f.height(); ++v)
    for (int u = 0; u < f.width(); ++u) {
      const Eigen::Vector3f d((u - f.K.cx) / f.K.fx, (v - f.K.cy) / f.K.fy, 1.0f);
      float best = 1e30f;
      Eigen::Vector3f bn = Eigen::Vector3f::Zero();
      {  // sphere
        const float a = d.dot(d), b = -2 * d.dot(sphere.c),
                    c = sphere.c.squaredNorm() - sphere.r * sphere.r;
        const float disc2 = b * b - 4 * a * c;
        if (disc2 >= 0) {
          const float t = (-b - std::sqrt(disc2)) / (2 * a);
          if (t > 0 && t < best) {
            best = t;
            bn = (t * d - sphere.c) / sphere.r;
          }
        }
      }
      for (const Cyl& cy : cyls) {
        const Eigen::Vector3f dp = d - d.dot(cy.a) * cy.a, cp = cy.c - cy.c.dot(cy.a) * cy.a;
        const float a = dp.dot(dp), b = -2 * dp.dot(cp), c = cp.squaredNorm() - cy.r * cy.r;
        const float disc2 = b * b - 4 * a * c;
        if (a <= 0 || disc2 < 0) continue;
        const float t = (-b - std::sqrt(disc2)) / (2 * a);
        const Eigen::Vector3f p = t * d;
        const float along = (p - cy.c).dot(cy.a);
        if (t > 0 && t < best && std::fabs(along) <= cy.half) {
          best = t;
          bn = ((p - cy.c) - along * cy.a) / cy.r;
        }
      }
      if (disc) {
        const float den = dn.dot(d);
        if (std::fabs(den) > 1e-6f) {
          const float t = dn.dot(dc) / den;
          if (t > 0 && t < best && (t * d - dc).norm() <= dr) {
            best = t;
            bn = dn;
          }
        }
      }
      if (best < 1e29f) {
        const std::size_t i = static_cast<std::size_t>(v) * f.width() + u;
        f.depth[i] = best;
        bn.normalize();
        f.normals[3 * i] = bn.x();
        f.normals[3 * i + 1] = bn.y();
        f.normals[3 * i + 2] = bn.z();
      }
    }
  return f;
}

NormalTreeTrainOptions small_options() {
  NormalTreeTrainOptions o;
  o.max_depth = 16;
  o.theta_levels = 8;
  o.features = 48;
  o.min_samples_leaf = 4;
  o.seed = 5;
  return o;
}

// Under qemu (cross builds) the two kernel tests below train on fewer frames: rendering and
// training the analytic scenes is most of their 28 s and 19 s there, and the kernels they
// compare see the same frames either way (the native and sanitizer builds train on all).
#ifdef PALMTREE_EMULATED
constexpr int kEmulatedDivisor = 2;
#else
constexpr int kEmulatedDivisor = 1;
#endif

NormalTreeTrainSet analytic_set(int frames, int samples, std::uint64_t first = 1000) {
  NormalTreeTrainSet set;
  for (int i = 0; i < frames; ++i)
    set.add_frame(analytic_frame(first + static_cast<std::uint64_t>(i)), samples,
                  static_cast<std::uint64_t>(i));
  return set;
}

// Host reference traversal of the model, straight from the vectors.
void reference_predict(const NormalTreeModel& m, const NormalTreeImage& im, const Intrinsics& K,
                       int u, int v, float out[3]) {
  NormalTreePixel px;
  REQUIRE(normal_tree_pixel(im, K.fx, K.fy, m.radius_mm / 127.0f, u, v, &px));
  double acc[3] = {0, 0, 0};
  std::size_t first = 0;
  for (std::uint32_t size : m.tree_sizes) {
    std::uint32_t i = 0;
    while (!m.nodes[first + i].is_leaf()) {
      const NormalTreeNode& nd = m.nodes[first + i];
      i = normal_tree_feature(im, px, nd.off) < nd.threshold ? i + 1 : nd.child;
    }
    const float* l = &m.leaves[3 * m.nodes[first + i].leaf()];
    for (int k = 0; k < 3; ++k) acc[k] += l[k];
    first += size;
  }
  const double len = std::sqrt(acc[0] * acc[0] + acc[1] * acc[1] + acc[2] * acc[2]);
  for (int k = 0; k < 3; ++k)
    out[k] = static_cast<float>(m.tree_sizes.size() > 1 ? acc[k] / len : acc[k]);
}

}  // namespace

TEST_CASE("tree trained on analytic scenes predicts held-out normals", "[normal_tree][train]") {
  const NormalTreeTrainSet set = analytic_set(60, 400);
  REQUIRE(set.frames() == 60);
  REQUIRE(set.samples() > 20000);
  std::atomic<std::uint64_t> ticks{0}, total{0};
  const NormalTreeModel m =
      train_normal_tree(set, small_options(), [&](std::uint64_t n, std::uint64_t t) {
        ticks += n;  // called from worker threads
        total = t;
      });
  CHECK(m.tree_sizes.size() == 1);
  CHECK(m.actual_depth() <= 16);
  CHECK(m.actual_depth() >= 8);
  CHECK(m.leaf_count() * 2 - 1 == m.nodes.size());

  NormalTreeHandle h(m);
  REQUIRE(h.tree().init(320, 240));
  NormalErrorStats tree_err, flat_err;
  std::vector<float> normals(320 * 240 * 3), flat(320 * 240 * 3, 0.0f);
  std::vector<std::uint8_t> edge(320 * 240);
  for (int i = 0; i < 12; ++i) {
    const Frame f = analytic_frame(50 + static_cast<std::uint64_t>(i));  // not in the training set
    const std::vector<std::uint8_t> mask = training_hand_mask(f);
    const int got = h.tree().compute(f.view(), mask.data(), normals.data(), edge.data());
    CHECK(got > 1000);
    tree_err.add(f, normals.data(), edge.data());
    for (std::size_t p = 0; p < mask.size(); ++p) {
      flat[3 * p] = 0.0f;
      flat[3 * p + 1] = 0.0f;
      flat[3 * p + 2] = mask[p] ? -1.0f : 0.0f;
    }
    flat_err.add(f, flat.data(), edge.data());
  }
  const double tree_mean = tree_err.interior_mean_deg(), flat_mean = flat_err.interior_mean_deg();
  std::printf(
      "analytic held-out interior error: tree %.2f deg, constant (0,0,-1) %.2f deg, %zu px\n",
      tree_mean, flat_mean, tree_err.interior_pixels());
  CHECK(tree_mean < 12.0);
  CHECK(tree_mean < 0.4 * flat_mean);
  CHECK(tree_err.missing() == 0);
  // Progress increments add up to the announced total: trees x depth x samples.
  CHECK(total == 16ull * 1 * set.samples());
  CHECK(ticks == total);
}

TEST_CASE("runtime evaluation matches a reference traversal", "[normal_tree][train]") {
  const NormalTreeTrainSet set = analytic_set(20 / kEmulatedDivisor, 300);
  NormalTreeTrainOptions o = small_options();
  o.trees = 3;
  o.threads = 1;
  const NormalTreeModel m = train_normal_tree(set, o);
  REQUIRE(m.tree_sizes.size() == 3);
  NormalTreeHandle h(m);
  REQUIRE(h.tree().init(320, 240));
  const Frame f = analytic_frame(7);
  std::vector<std::uint8_t> mask = training_hand_mask(f);
  std::vector<float> normals(320 * 240 * 3, 5.0f);
  std::vector<std::uint8_t> edge(320 * 240, 7);
  const int got = h.tree().compute(f.view(), mask.data(), normals.data(), edge.data());
  const NormalTreeImage im{f.depth.data(), mask.data(), 320, 240, m.background_mm};
  int expect = 0, edges = 0, checked = 0;
  for (int v = 0; v < 240; ++v)
    for (int u = 0; u < 320; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * 320 + u;
      const float* n = &normals[3 * i];
      if (!mask[i]) {
        CHECK((n[0] == 0.0f && n[1] == 0.0f && n[2] == 0.0f));
        CHECK(edge[i] == 0);
        continue;
      }
      if (is_silhouette(mask.data(), 320, 240, u, v)) {
        ++edges;
        CHECK(edge[i] == 1);
        float s[3];
        if (silhouette_normal(mask.data(), 320, 240, u, v, s)) {
          ++expect;
          CHECK((n[0] == s[0] && n[1] == s[1] && n[2] == s[2]));
        }
        continue;
      }
      CHECK(edge[i] == 0);
      float r[3];
      reference_predict(m, im, f.K, u, v, r);
      ++expect;
      ++checked;
      if (!(std::fabs(n[0] - r[0]) < 1e-6f && std::fabs(n[1] - r[1]) < 1e-6f &&
            std::fabs(n[2] - r[2]) < 1e-6f))
        FAIL("pixel " << u << "," << v << " runtime " << n[0] << "," << n[1] << "," << n[2]
                      << " reference " << r[0] << "," << r[1] << "," << r[2]);
      CHECK(std::fabs(n[0] * n[0] + n[1] * n[1] + n[2] * n[2] - 1.0f) < 1e-5f);
    }
  CHECK(got == expect);
  CHECK(edges > 100);
  CHECK(checked > 1000);
  // predict() agrees with compute() on an interior pixel.
  for (int v = 0; v < 240; ++v)
    for (int u = 0; u < 320; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * 320 + u;
      if (mask[i] && !is_silhouette(mask.data(), 320, 240, u, v)) {
        float p[3];
        REQUIRE(h.tree().predict(f.view(), mask.data(), u, v, p));
        CHECK(p[0] == normals[3 * i]);
        CHECK(p[2] == normals[3 * i + 2]);
        v = 240;
        break;
      }
    }
  // Contract: larger frames than init's and null pointers are refused.
  REQUIRE(h.tree().init(160, 120));
  CHECK(h.tree().compute(f.view(), mask.data(), normals.data()) == -1);
  REQUIRE(h.tree().init(320, 240));
  CHECK(h.tree().compute(f.view(), nullptr, normals.data()) == -1);
  CHECK(h.tree().compute(f.view(), mask.data(), nullptr) == -1);
  NormalTree unloaded;
  CHECK_FALSE(unloaded.init(320, 240));
  CHECK(unloaded.compute(f.view(), mask.data(), normals.data()) == -1);
}

constexpr Traversal kAllTraversals[] = {Traversal::kAuto, Traversal::kLanes, Traversal::kSimd,
                                        Traversal::kSimd4, Traversal::kSimdScalar};

TEST_CASE("hostile depth values never crash the evaluation", "[normal_tree][train]") {
  const NormalTreeModel m = train_normal_tree(analytic_set(10, 200), small_options());
  NormalTreeHandle h(m);
  Intrinsics K{40.0f, 40.0f, 32.0f, 24.0f, 64, 48};
  std::vector<float> depth(64 * 48);
  std::vector<std::uint8_t> mask(64 * 48, 1);
  const float odd[] = {0.0f, -5.0f,    1e-30f,    0.5f, 1.0f,   2.0f,
                       1e9f, INFINITY, -INFINITY, NAN,  300.0f, 1e-3f};
  for (std::size_t i = 0; i < depth.size(); ++i) depth[i] = odd[(i * 7) % 12];
  std::vector<float> first;
  for (Traversal how : kAllTraversals) {
    REQUIRE(h.tree().init(64, 48, NormalTreeParams{how}));
    std::vector<float> normals(64 * 48 * 3);
    const int got = h.tree().compute(DepthView{depth.data(), K}, mask.data(), normals.data());
    CHECK(got >= 0);
    for (float x : normals) CHECK(std::isfinite(x));
    if (first.empty()) first = normals;
    CHECK(std::memcmp(first.data(), normals.data(), normals.size() * sizeof(float)) == 0);
  }
}

TEST_CASE("every traversal kernel gives the same normals, bit for bit", "[normal_tree][train]") {
  // 1 and 3 trees, on analytic frames whose depths give step scales from a fraction of a
  // pixel to the 2048-pixel clamp (probes far outside the box), and a frame of hostile depths.
  std::printf("normal tree SIMD backend here: %s\n", simd_traversal_name());
  for (int trees : {1, 3}) {
    NormalTreeTrainOptions o = small_options();
    o.trees = trees;
    const NormalTreeModel m = train_normal_tree(analytic_set(12 / kEmulatedDivisor, 250), o);
    NormalTreeHandle h(m);
    for (std::uint64_t seed : {3u, 9u, 17u}) {
      Frame f = analytic_frame(seed);
      std::vector<std::uint8_t> mask = training_hand_mask(f);
      if (seed == 17u)  // near depths: large pixel offsets
        for (float& z : f.depth)
          if (z > 0.0f) z = 1.0f + std::fmod(z, 40.0f);
      std::vector<float> ref;
      int ref_got = -2;
      for (Traversal how : kAllTraversals) {
        REQUIRE(h.tree().init(320, 240, NormalTreeParams{how}));
        std::vector<float> normals(320 * 240 * 3, 9.0f);
        const int got = h.tree().compute(f.view(), mask.data(), normals.data());
        REQUIRE(got > 100);
        if (ref.empty()) {
          ref = normals;
          ref_got = got;
          continue;
        }
        CHECK(got == ref_got);
        CHECK(std::memcmp(ref.data(), normals.data(), normals.size() * sizeof(float)) == 0);
        // Into probe texels (stride 4, as FramePrep writes them): the same normals, the
        // fourth float zeroed.
        std::vector<float> texels(320 * 240 * 4, 9.0f);
        CHECK(h.tree().compute(f.view(), mask.data(), texels.data(), nullptr, 4) == ref_got);
        for (std::size_t i = 0; i < 320 * 240; ++i) {
          REQUIRE(std::memcmp(&texels[4 * i], &ref[3 * i], 3 * sizeof(float)) == 0);
          REQUIRE(texels[4 * i + 3] == 0.0f);
        }
        CHECK(h.tree().compute(f.view(), mask.data(), texels.data(), nullptr, 5) == -1);
      }
    }
  }
}

TEST_CASE("training is deterministic and independent of the thread count", "[normal_tree][train]") {
  const NormalTreeTrainSet set = analytic_set(16, 300);
  NormalTreeTrainOptions o = small_options();
  o.threads = 2;
  const std::vector<std::uint8_t> a = serialize_normal_tree(train_normal_tree(set, o));
  const std::vector<std::uint8_t> b = serialize_normal_tree(train_normal_tree(set, o));
  o.threads = 1;
  const std::vector<std::uint8_t> c = serialize_normal_tree(train_normal_tree(set, o));
  CHECK(a == b);
  CHECK(a == c);
  o.seed = 6;
  const std::vector<std::uint8_t> d = serialize_normal_tree(train_normal_tree(set, o));
  CHECK(a != d);
}

TEST_CASE("save/load round trip is bit-exact", "[normal_tree][train]") {
  const NormalTreeModel m = train_normal_tree(analytic_set(12, 300), small_options());
  const std::string path = "normal_tree_roundtrip_test.ptn";
  save_normal_tree(path, m);
  const NormalTreeModel r = load_normal_tree(path);
  CHECK(r.radius_mm == m.radius_mm);
  CHECK(r.background_mm == m.background_mm);
  CHECK(r.max_depth == m.max_depth);
  CHECK(r.theta_levels == m.theta_levels);
  CHECK(r.tree_sizes == m.tree_sizes);
  REQUIRE(r.nodes.size() == m.nodes.size());
  CHECK(std::memcmp(r.nodes.data(), m.nodes.data(), m.nodes.size() * sizeof(NormalTreeNode)) == 0);
  CHECK(r.leaves == m.leaves);
  CHECK(read_file_bytes(path) == serialize_normal_tree(r));
  std::remove(path.c_str());
  // Missing file: the error names it.
  try {
    load_normal_tree("/nonexistent/dir/x.ptn");
    FAIL("no exception");
  } catch (const Error& e) {
    CHECK(std::string(e.what()).find("/nonexistent/dir/x.ptn") != std::string::npos);
  }
}

TEST_CASE("bad training input is refused with a message", "[normal_tree][train]") {
  NormalTreeTrainSet empty;
  CHECK_THROWS_AS(train_normal_tree(empty, small_options()), Error);
  Frame f;
  f.resize(Intrinsics::msra());
  f.source = "nonormals";
  NormalTreeTrainSet set;
  CHECK_THROWS_WITH(set.add_frame(f, 10, 1), Catch::Contains("nonormals"));
  NormalTreeTrainOptions o = small_options();
  o.max_depth = 40;
  const NormalTreeTrainSet s2 = analytic_set(2, 50);
  CHECK_THROWS_WITH(train_normal_tree(s2, o), Catch::Contains("depth"));
}
