#include <palmtree/crc32c.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/frame_ops.h>
#include <palmtree/train/metrics.h>
#include <palmtree/train/pose_model.h>
#include <palmtree/train/renderer.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <limits>
#include <memory>
#include <string>

#include <fcntl.h>
#include <sys/file.h>
#include <unistd.h>

using namespace palmtree;
using namespace palmtree::train;

namespace {

PoseTrainConfig tiny_config() {
  PoseTrainConfig c;
  c.forest.num_trees = 1;
  c.forest.max_depth = 8;
  c.forest.candidate_features = 40;
  c.forest.min_samples_leaf = 5;
  c.wrist_samples = 24;
  c.mcp_samples = 32;
  c.finger_samples = 12;
  c.threads = 2;
  c.seed = 3;
  c.refine_tips = true;  // tested here (off by default)
  return c;
}

SynthConfig narrow_views() {
  SynthConfig s;
  s.yaw_min = -30;
  s.yaw_max = 30;
  s.pitch_min = -10;
  s.pitch_max = 30;
  s.dist_min = 300;
  s.dist_max = 450;
  return s;
}

// One tiny model shared by the test cases of this file. ctest runs each test case in a process
// of its own and training takes 20-40 s under ASan or qemu, so the first process to need it saves
// it next to the test binary, under a name keyed by the binary's size and time (a rebuilt binary
// trains afresh), and the others wait for it and load it: the file round trip is exact (tested
// below).
const LoadedPoseModel& tiny_model() {
  static std::unique_ptr<LoadedPoseModel> m = [] {
    namespace fs = std::filesystem;
    std::error_code ec;
    const fs::path exe = fs::read_symlink("/proc/self/exe", ec);
    std::string cache;
    if (!ec) {
      const auto size = fs::file_size(exe, ec);
      const auto time = fs::last_write_time(exe, ec).time_since_epoch().count();
      if (!ec)
        cache = (exe.parent_path() /
                 ("tiny_model_" + std::to_string(size) + "_" + std::to_string(time) + ".ptpm"))
                    .string();
    }
    // One process trains while the others wait on the lock, then load (the lock goes with the
    // descriptor, closed on return).
    struct Lock {
      int fd = -1;
      ~Lock() {
        if (fd >= 0) ::close(fd);
      }
    } lock;
    if (!cache.empty()) {
      lock.fd = ::open((cache + ".lock").c_str(), O_RDWR | O_CREAT | O_CLOEXEC, 0644);
      if (lock.fd >= 0) ::flock(lock.fd, LOCK_EX);
    }
    if (!cache.empty() && fs::exists(cache, ec)) return std::make_unique<LoadedPoseModel>(cache);
    SynthGenerator gen(narrow_views(), 11);
    FrameSource src{80, [&](std::size_t i) { return gen.render(i); }};
    PoseModel trained = train_pose_model(tiny_config(), src);
    if (!cache.empty()) {  // written whole under a temporary name, then renamed into place
      const std::string tmp = cache + "." + std::to_string(::getpid());
      try {
        trained.save(tmp);
        fs::rename(tmp, cache, ec);
      } catch (const std::exception&) {  // no cache then: the next process trains too
        fs::remove(tmp, ec);
      }
    }
    return std::make_unique<LoadedPoseModel>(std::move(trained));
  }();
  return *m;
}

// Over six frames of `seed` on which both views find the hand: how many MCPs the two views'
// pipelines put more than 0.01 mm apart (*frames: those frames).
int mcps_moved(const PoseModelView& va, const PoseModelView& vb, std::uint64_t seed, int* frames) {
  PosePipeline a, b;
  REQUIRE(a.init(va, 320, 240));
  REQUIRE(b.init(vb, 320, 240));
  SynthGenerator gen(narrow_views(), seed);
  int moved = 0;
  *frames = 0;
  for (std::uint64_t i = 0; i < 6; ++i) {
    const Frame f = gen.render(i);
    const PoseResult ra = a.estimate(f.view()), rb = b.estimate(f.view());
    if (!ra.found || !rb.found) continue;
    ++*frames;
    for (int k = 0; k < 5; ++k)
      moved += (ra.joints[finger_joint(k, 0)] - rb.joints[finger_joint(k, 0)]).norm() > 0.01f;
  }
  return moved;
}

}  // namespace

TEST_CASE("pipeline: select_points is deterministic, bounded and filtered", "[pipeline]") {
  std::vector<HandPoint> pts(1000);
  for (int i = 0; i < 1000; ++i) {
    pts[i].p = Eigen::Vector3f(static_cast<float>(i), 0, 400);
    pts[i].n = Eigen::Vector3f(0, 0, -1);
    pts[i].pixel = i;
    pts[i].edge = i % 10 == 0;
  }
  std::vector<int> a(1000), b(1000);
  const int na = select_points(pts.data(), 1000, PointFilter::kAll, {}, 0.f, 64, a.data());
  const int nb = select_points(pts.data(), 1000, PointFilter::kAll, {}, 0.f, 64, b.data());
  REQUIRE(na == 64);
  REQUIRE(nb == na);
  CHECK(std::equal(a.begin(), a.begin() + na, b.begin()));
  for (int i = 1; i < na; ++i) CHECK(a[i] > a[i - 1]);
  CHECK(a[na - 1] - a[0] > 900);  // spread over the whole list
  const int ne = select_points(pts.data(), 1000, PointFilter::kEdge, {}, 0.f, 500, a.data());
  CHECK(ne == 100);
  for (int i = 0; i < ne; ++i) CHECK(pts[a[i]].edge);
  const int nr = select_points(pts.data(), 1000, PointFilter::kInterior,
                               Eigen::Vector3f(500, 0, 400), 20.f, 500, a.data());
  CHECK(nr == 36);  // 480..520 (41 points) minus the edge points 480, 490, ..., 520

  // With an eligible-point scratch (large enough, and too small: the second pass), the same
  // indices as without one, for every filter and budget.
  std::vector<int> scratch(1000, -7), c(1000);
  for (const int cap : {1000, 300, 40}) {
    for (const PointFilter f : {PointFilter::kAll, PointFilter::kEdge, PointFilter::kInterior}) {
      for (const int budget : {1, 64, 500}) {
        CAPTURE(cap, static_cast<int>(f), budget);
        const Eigen::Vector3f centre(600, 0, 400);
        const int n1 = select_points(pts.data(), 1000, f, centre, 250.f, budget, a.data());
        const int n2 = select_points(pts.data(), 1000, f, centre, 250.f, budget, c.data(), nullptr,
                                     nullptr, scratch.data(), cap);
        REQUIRE(n1 > 0);
        REQUIRE(n2 == n1);
        CHECK(std::equal(a.begin(), a.begin() + n1, c.begin()));
      }
    }
  }
}

TEST_CASE("pipeline: a tiny trained model beats the mean pose at the centroid", "[pipeline]") {
  const LoadedPoseModel& model = tiny_model();
  // The trivial baseline: the mean training pose relative to the segmented hand's centroid.
  SynthGenerator train_gen(narrow_views(), 11);
  PosePipeline pipe;
  REQUIRE(pipe.init(model.view(), 320, 240));
  Joints mean{};
  for (auto& j : mean) j.setZero();
  int n = 0;
  for (int i = 0; i < 80; ++i) {
    const Frame f = train_gen.render(static_cast<std::uint64_t>(i));
    const PoseResult r = pipe.estimate(f.view());
    if (!r.found) continue;
    for (int j = 0; j < kNumJoints; ++j) mean[j] += f.joints[j] - pipe.prep().segment().centroid;
    ++n;
  }
  REQUIRE(n > 40);
  for (auto& j : mean) j /= static_cast<float>(n);

  SynthGenerator test_gen(narrow_views(), 999);  // other seed: other hands, poses, views
  PoseMetrics ours, baseline;
  for (int i = 0; i < 30; ++i) {
    const Frame f = test_gen.render(static_cast<std::uint64_t>(i));
    const PoseResult r = pipe.estimate(f.view());
    if (!r.found) continue;
    Joints b;
    for (int j = 0; j < kNumJoints; ++j) b[j] = mean[j] + pipe.prep().segment().centroid;
    ours.add(r.joints, f.joints, 0);
    baseline.add(b, f.joints, 0);
  }
  REQUIRE(ours.frames() >= 20);
  INFO("ours " << ours.mean_error_mm() << " mm, baseline " << baseline.mean_error_mm() << " mm");
  CHECK(ours.mean_error_mm() < baseline.mean_error_mm());
}

TEST_CASE("pipeline: model file round trip and rejection of corrupt files", "[pipeline]") {
  const PoseModel& m = tiny_model().model();
  const std::vector<std::uint8_t> bytes = m.serialize();
  const PoseModel back = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
  CHECK(back.serialize() == bytes);
  // Truncations at many lengths and flipped bits are rejected with a message naming the file.
  for (std::size_t len : {std::size_t{0}, std::size_t{3}, std::size_t{19}, std::size_t{20},
                          bytes.size() / 2, bytes.size() - 1}) {
    try {
      PoseModel::deserialize(bytes.data(), len, "model.ptpm");
      FAIL("truncated model accepted at " << len);
    } catch (const Error& e) {
      CHECK(std::string(e.what()).find("model.ptpm") != std::string::npos);
    }
  }
  for (std::size_t at : {std::size_t{4}, std::size_t{25}, bytes.size() / 3, bytes.size() - 2}) {
    std::vector<std::uint8_t> bad = bytes;
    bad[at] ^= 0x10;
    CHECK_THROWS_AS(PoseModel::deserialize(bad.data(), bad.size(), "flip"), Error);
  }
}

TEST_CASE("pipeline: no hand, all-zero and tiny frames give found = false", "[pipeline]") {
  PosePipeline pipe;
  REQUIRE(pipe.init(tiny_model().view(), 320, 240));
  std::vector<float> zero(320 * 240, 0.f);
  DepthView v{zero.data(), Intrinsics::msra()};
  CHECK_FALSE(pipe.estimate(v).found);
  // A flat wall far away: no sizeable near blob is a hand... it is segmented but must not crash.
  std::vector<float> wall(320 * 240, 1500.f);
  v.depth = wall.data();
  const PoseResult r = pipe.estimate(v);
  for (const auto& j : r.joints) CHECK(j.allFinite());
  // A frame larger than the init size is refused.
  std::vector<float> big(640 * 480, 500.f);
  DepthView vb{big.data(), Intrinsics::nyu()};
  CHECK_FALSE(pipe.estimate(vb).found);
}

TEST_CASE("pipeline: rotate_frame_90 rotates the point cloud exactly", "[pipeline]") {
  SynthGenerator gen(narrow_views(), 5);
  const Frame f = gen.render(0);
  const Frame r = rotate_frame_90(f, 1);
  REQUIRE(r.width() == f.height());
  REQUIRE(r.height() == f.width());
  // Every valid pixel backprojects to the rotated point (x, y, z) -> (-y, x, z).
  int checked = 0;
  for (int v = 0; v < f.height(); v += 7)
    for (int u = 0; u < f.width(); u += 7) {
      const float z = f.depth[static_cast<std::size_t>(v) * f.width() + u];
      if (z <= 0) continue;
      const Eigen::Vector3f p = f.K.backproject(static_cast<float>(u), static_cast<float>(v), z);
      const int u2 = f.height() - 1 - v, v2 = u;
      REQUIRE(r.depth[static_cast<std::size_t>(v2) * r.width() + u2] == z);
      const Eigen::Vector3f q = r.K.backproject(static_cast<float>(u2), static_cast<float>(v2), z);
      CHECK((q - Eigen::Vector3f(-p.y(), p.x(), p.z())).norm() < 1e-3f);
      ++checked;
    }
  CHECK(checked > 20);
  CHECK((r.joints[kWrist] -
         Eigen::Vector3f(-f.joints[kWrist].y(), f.joints[kWrist].x(), f.joints[kWrist].z()))
            .norm() < 1e-4f);
  const Frame back = rotate_frame_90(r, 3);
  CHECK(back.depth == f.depth);
}

TEST_CASE("pipeline: the bundled default model loads and lands on held-out hands", "[pipeline]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  PosePipeline pipe;
  REQUIRE(pipe.init(model.view(), 320, 240));
  SynthGenerator gen(SynthConfig{}, 31337);  // a seed no bundled model was trained on
  PoseMetrics m;
  for (int i = 0; i < 20; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult r = pipe.estimate(f.view());
    m.add(r.joints, f.joints, 0);
  }
  INFO("mean joint error " << m.mean_error_mm() << " mm");
  // A regression guard for the bundled model (measured ~20 mm on 200 frames): a broken model,
  // loader or pipeline lands far off (the mean pose at the centroid is ~40 mm).
  CHECK(m.mean_error_mm() < 35.0);
}

TEST_CASE("pipeline: given the true palm, only the finger stages err", "[pipeline]") {
  const LoadedPoseModel model(std::string(PALMTREE_MODELS_DIR) + "/default.ptpm");
  PosePipeline pipe;
  REQUIRE(pipe.init(model.view(), 320, 240));
  SynthGenerator gen(SynthConfig{}, 4711);
  PoseMetrics full, given;
  double mcp_err = 0;
  int frames = 0;
  for (int i = 0; i < 12; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult a = pipe.estimate(f.view());
    const PoseResult b = pipe.estimate_given_palm(f.view(), f.joints);
    if (!a.found || !b.found) continue;
    ++frames;
    full.add(a.joints, f.joints, 0);
    given.add(b.joints, f.joints, 0);
    CHECK(b.joints[kWrist] == f.joints[kWrist]);
    for (int k = 0; k < 5; ++k)
      mcp_err += (b.joints[finger_joint(k, 0)] - f.joints[finger_joint(k, 0)]).norm() / 5;
  }
  REQUIRE(frames >= 10);
  mcp_err /= frames;
  INFO("given palm: MCPs " << mcp_err << " mm (template fit), mean " << given.mean_error_mm()
                           << " mm; full pipeline " << full.mean_error_mm() << " mm");
  CHECK(mcp_err < 4.0);  // the template fitted to the true joints: its residual only
  CHECK(given.mean_error_mm() < full.mean_error_mm());
  // A frame without a hand finds none, given palm or not.
  Frame empty = gen.render(0);
  std::fill(empty.depth.begin(), empty.depth.end(), 0.0f);
  CHECK_FALSE(pipe.estimate_given_palm(empty.view(), empty.joints).found);
}

// One test case for both refinements: each case retrains the tiny model in its own process.
TEST_CASE("pipeline: the palm and fingertip refinements train, round-trip and are optional",
          "[pipeline]") {
  const LoadedPoseModel& model = tiny_model();
  const PoseModel& m = model.model();
  for (const Forest& f : m.refine) {
    CHECK(f.num_trees() == 1);
    CHECK(f.num_joints == 1);
  }
  for (const Forest& f : m.tip_refine) {
    CHECK(f.num_trees() == 1);
    CHECK(f.num_joints == 1);
  }
  REQUIRE(model.view().has_refine());
  REQUIRE(model.view().has_tip_refine());
  // On its training frames the refinement moves the MCPs closer than the first fit.
  const std::string& info = m.info;
  const std::size_t errors = info.find("\"train_error_mm\":");
  REQUIRE(errors != std::string::npos);
  const auto number_after = [&info, errors](const std::string& key) {
    const std::size_t at = info.find("\"" + key + "\":", errors);
    REQUIRE(at != std::string::npos);
    return std::stod(info.substr(at + key.size() + 3));
  };
  CHECK(number_after("refine") < number_after("mcp"));
  // And the fingertip refinement moves the TIPs closer than the TIP stages, over the fingers.
  double tips = 0, refined_tips = 0;
  for (const char* finger : {"index", "middle", "ring", "little", "thumb"}) {
    tips += number_after(std::string(finger) + "_tip");
    refined_tips += number_after(std::string(finger) + "_tip_refine");
  }
  CHECK(refined_tips < tips);

  // The file keeps both refinements.
  const std::vector<std::uint8_t> bytes = m.serialize();
  const PoseModel back = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
  CHECK(back.refine[3].serialize() == m.refine[3].serialize());
  CHECK(back.tip_refine[2].serialize() == m.tip_refine[2].serialize());
  CHECK(back.refine_s.radius_mm == m.refine_s.radius_mm);

  // Without the fingertip refinement only the TIPs change, and some do.
  {
    PoseModel no_tips = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
    for (Forest& f : no_tips.tip_refine) f = Forest{};
    const LoadedPoseModel plain_tips(std::move(no_tips));
    REQUIRE_FALSE(plain_tips.view().has_tip_refine());
    REQUIRE(plain_tips.view().has_refine());
    // One chain of stages each: the second wrist hypothesis is tried or taken by the pose's
    // mean confidence, which the TIPs' confidences are part of.
    PoseModelView with_view = model.view(), without_view = plain_tips.view();
    with_view.wrist_retry.enabled = without_view.wrist_retry.enabled = false;
    PosePipeline a, b;
    REQUIRE(a.init(with_view, 320, 240));
    REQUIRE(b.init(without_view, 320, 240));
    SynthGenerator gen(narrow_views(), 998);
    int tips_moved = 0, others_moved = 0, frames = 0;
    for (int i = 0; i < 6; ++i) {
      const Frame f = gen.render(static_cast<std::uint64_t>(i));
      const PoseResult ra = a.estimate(f.view()), rb = b.estimate(f.view());
      if (!ra.found || !rb.found) continue;
      ++frames;
      for (int j = 0; j < kNumJoints; ++j) {
        const bool moved = (ra.joints[j] - rb.joints[j]).norm() > 0.01f;
        const bool tip = j > 0 && (j - 1) % 4 == 3;
        (tip ? tips_moved : others_moved) += moved;
      }
    }
    REQUIRE(frames >= 4);
    CHECK(tips_moved > 0);
    CHECK(others_moved == 0);
  }

  // Without it (a model trained with --no-refine, or before it existed) the pipeline runs the
  // other stages alone, and the wrist is the wrist stage's own.
  PoseModel plain = PoseModel::deserialize(bytes.data(), bytes.size(), "mem");
  for (Forest& f : plain.refine) f = Forest{};
  const LoadedPoseModel without(std::move(plain));
  REQUIRE_FALSE(without.view().has_refine());
  int frames = 0;
  const int moved = mcps_moved(model.view(), without.view(), 999, &frames);
  REQUIRE(frames >= 4);
  CHECK(moved > 0);

  // All six forests or none: a view missing one does not validate.
  PoseModelView partial = model.view();
  partial.refine[4] = StageForest{};
  CHECK_FALSE(partial.validate());
  PoseModelView wrong = model.view();
  wrong.refine[2] = wrong.mcp;  // 5 joints where the stage needs 1
  CHECK_FALSE(wrong.validate());
  // Likewise all five fingertip forests or none.
  PoseModelView partial_tips = model.view();
  partial_tips.tip_refine[1] = StageForest{};
  CHECK_FALSE(partial_tips.validate());
  PoseModelView wrong_tips = model.view();
  wrong_tips.tip_refine[0] = wrong_tips.mcp;
  CHECK_FALSE(wrong_tips.validate());
  PoseModelView no_tips = model.view();
  no_tips.tip_refine = {};
  CHECK(no_tips.validate());
}

TEST_CASE("pipeline: the palm refinement's passes compose, are bounded and move the palm",
          "[pipeline]") {
  const PoseModelView base = tiny_model().view();
  REQUIRE(base.has_refine());
  CHECK(base.refine_passes == 2);  // the default
  PoseModelView one = base, two = base;
  one.refine_passes = 1;
  FramePrep prep;
  REQUIRE(prep.init(320, 240, base));
  StageScratch sc;
  sc.reserve(5, base.max_points() * 2, base.max_points());
  SynthGenerator gen(narrow_views(), 997);
  int frames = 0, moved = 0;
  for (std::uint64_t i = 0; i < 8; ++i) {
    const Frame f = gen.render(i);
    if (!prep.run(f.view())) continue;
    ++frames;
    const FeatureContext ctx = prep.context(f.view());
    const HandPoint* pts = prep.points();
    const int n = prep.num_points();
    JointEstimate wrist;
    run_wrist_stage(base.wrist, ctx, pts, n, base.wrist_s, sc, &wrist);
    REQUIRE(wrist.valid);
    JointEstimate mcp[5];
    run_mcp_stage(base.mcp, ctx, pts, n, wrist.pos, base.mcp_s, sc, mcp);
    const PalmPose fitted = fit_palm(base, wrist.pos, mcp);
    const FeatureContext hctx = palm_context(base, ctx, fitted);
    // Two passes: a pass, then a pass from its palm in the context of its scale.
    JointEstimate w1 = wrist, w2 = wrist, w_two = wrist;
    JointEstimate m1[5], m_two[5];
    std::copy(mcp, mcp + 5, m1);
    std::copy(mcp, mcp + 5, m_two);
    const PalmPose p1 = refine_palm(one, hctx, pts, n, fitted, sc, w1, m1);
    w2 = w1;
    const PalmPose p2 = refine_palm(one, palm_context(one, hctx, p1), pts, n, p1, sc, w2, m1);
    const PalmPose pt = refine_palm(two, hctx, pts, n, fitted, sc, w_two, m_two);
    CHECK(pt.wrist == p2.wrist);
    for (int k = 0; k < 5; ++k) {
      CHECK(pt.mcp[k] == p2.mcp[k]);
      CHECK(m_two[k].confidence == m1[k].confidence);
    }
    CHECK(w_two.pos == w2.pos);
    moved += (p2.wrist - p1.wrist).norm() > 0.01f;
    for (int k = 0; k < 5; ++k) moved += (p2.mcp[k] - p1.mcp[k]).norm() > 0.01f;
  }
  REQUIRE(frames >= 5);
  CHECK(moved > 0);  // the second pass is not a fixed point of the first
  // Out of range counts are clamped to [1, kMaxRefinePasses].
  PoseModelView v = base;
  v.refine_passes = 0;
  CHECK(refine_passes(v) == 1);
  v.refine_passes = -3;
  CHECK(refine_passes(v) == 1);
  v.refine_passes = 99;
  CHECK(refine_passes(v) == PoseModelView::kMaxRefinePasses);
  v.refine_passes = 3;
  CHECK(refine_passes(v) == 3);
}

TEST_CASE("pipeline: the MCP stage's bandwidth factor scales its mean shift, within bounds",
          "[pipeline]") {
  PoseModelView v = tiny_model().view();
  CHECK(v.mcp_bandwidth_factor == 1.f);  // the default: the model's bandwidth
  const float file_bw = v.mcp_s.bandwidth_mm;
  CHECK(v.mcp_run_settings().bandwidth_mm == file_bw);
  v.mcp_bandwidth_factor = 1.5f;
  CHECK(v.mcp_run_settings().bandwidth_mm == file_bw * 1.5f);
  CHECK(v.mcp_run_settings().max_points == v.mcp_s.max_points);
  CHECK(v.mcp_run_settings().radius_mm == v.mcp_s.radius_mm);
  v.mcp_bandwidth_factor = 100.f;
  CHECK(v.mcp_run_settings().bandwidth_mm == file_bw * PoseModelView::kMaxMcpBandwidthFactor);
  v.mcp_bandwidth_factor = 0.f;
  CHECK(v.mcp_run_settings().bandwidth_mm == file_bw * PoseModelView::kMinMcpBandwidthFactor);
  v.mcp_bandwidth_factor = std::numeric_limits<float>::quiet_NaN();
  CHECK(v.mcp_run_settings().bandwidth_mm == file_bw);
  // The pipeline runs the MCP stage with it: factors 1 and 2 give other MCPs on some frame.
  PoseModelView a = tiny_model().view(), b = a;
  a.mcp_bandwidth_factor = 1.f;
  b.mcp_bandwidth_factor = 2.f;
  a.wrist_retry.enabled = b.wrist_retry.enabled = false;
  int frames = 0;
  const int moved = mcps_moved(a, b, 996, &frames);
  REQUIRE(frames >= 4);
  CHECK(moved > 0);
}

TEST_CASE("pipeline: version 1 and 2 pose model files (before the refinements) still load",
          "[pipeline]") {
  // A version 2 file is a version 3 one without the five tip_refine forest blobs (the last
  // forests, before the normal tree and info blobs); a version 1 file is a version 2 one
  // without refine_settings (12 bytes after the six stage settings) and without the six refine
  // forest blobs (the forests before those).
  // Any model will do (the file format does not need trained stages): no training here, so
  // this test costs little under the sanitizers and qemu.
  PoseModel m;
  m.info = "{\"note\": \"hand-made\"}";
  m.finger_angle = {0.1f, 0.f, -0.1f, -0.2f, 0.5f};
  for (auto& t : m.palm_template) t = Eigen::Vector3f(1.f, 2.f, 3.f);  // Eigen does not zero
  for (auto& f : m.fallback)
    for (auto& v : f) v = Eigen::Vector3f(0.f, 20.f, -5.f);
  const std::size_t tail = 4 + m.normal_tree.size() + 4 + m.info.size();
  const std::size_t empty_forest = 4;  // an empty forest blob: its u32 length
  auto older = [&](std::uint32_t version) {
    std::vector<std::uint8_t> b = m.serialize();
    const std::size_t forests_end = b.size() - tail;
    const std::size_t cut = (version <= 1 ? 11 : 5) * empty_forest;
    b.erase(b.begin() + static_cast<std::ptrdiff_t>(forests_end - cut),
            b.begin() + static_cast<std::ptrdiff_t>(forests_end));
    if (version <= 1) {
      const std::size_t settings = 20 + 3 + 12 + 7 * 4 + 4 + 1 + 4;  // header, enums, pca, seg.
      b.erase(b.begin() + static_cast<std::ptrdiff_t>(settings + 6 * 12),
              b.begin() + static_cast<std::ptrdiff_t>(settings + 7 * 12));
    }
    const std::uint64_t len = b.size();
    std::memcpy(b.data() + 4, &version, 4);
    std::memcpy(b.data() + 8, &len, 8);
    const std::uint32_t crc = crc32c(b.data() + 20, b.size() - 20);
    std::memcpy(b.data() + 16, &crc, 4);
    return b;
  };
  for (std::uint32_t version : {1u, 2u}) {
    const std::vector<std::uint8_t> b = older(version);
    const PoseModel old = PoseModel::deserialize(b.data(), b.size(), "old.ptpm");
    CHECK(old.serialize() == m.serialize());  // read back, it is the same model
    CHECK(old.refine[0].num_trees() == 0);
    CHECK(old.tip_refine[0].num_trees() == 0);
  }
  // Version 4 is not one this build knows.
  std::vector<std::uint8_t> v4 = m.serialize();
  v4[4] = 4;
  CHECK_THROWS_WITH(PoseModel::deserialize(v4.data(), v4.size(), "v4.ptpm"),
                    Catch::Contains("v4.ptpm") && Catch::Contains("version 4"));
}

// The hand point list holds a fifth of the largest frame's pixels: a mask with more pixels
// with a normal is sampled on an even stride of them, in raster order, over the whole hand;
// the texels hold the normals (unit) and the depth on the mask, zeros off it.
TEST_CASE("pipeline: FramePrep samples a hand larger than its point list evenly", "[pipeline]") {
  constexpr int W = 64, H = 48;
  const PoseModelView v;  // PCA normals; the mask is given, so no forest runs
  FramePrep prep;
  REQUIRE(prep.init(W, H, v));
  CHECK(prep.max_hand_points() == W * H / 5);
  const Intrinsics K{60.f, 60.f, 32.f, 24.f, W, H};
  std::vector<float> depth(W * H);
  std::vector<std::uint8_t> mask(W * H, 0);
  int on = 0;
  for (int y = 0; y < H; ++y)
    for (int x = 0; x < W; ++x) {
      depth[y * W + x] = 400.f + 0.5f * x + 0.25f * y;  // a tilted plane
      if (x >= 4 && x < W - 4 && y >= 2 && y < H - 2) {
        mask[y * W + x] = 1;
        ++on;
      }
    }
  REQUIRE(on > 2 * prep.max_hand_points());
  REQUIRE(prep.run(DepthView{depth.data(), K}, mask.data()));
  const int n = prep.num_points();
  CHECK(n <= prep.max_hand_points());
  CHECK(n >= prep.max_hand_points() / 2);
  const HandPoint* p = prep.points();
  for (int k = 1; k < n; ++k) REQUIRE(p[k].pixel > p[k - 1].pixel);
  CHECK(p[0].pixel / W <= 3);          // from the hand's top rows
  CHECK(p[n - 1].pixel / W >= H - 4);  // to its bottom rows
  const float* T = prep.texels();
  for (int i = 0; i < W * H; ++i) {
    const float* t = T + 4 * i;
    if (!mask[i]) {
      REQUIRE((t[0] == 0.f && t[1] == 0.f && t[2] == 0.f && t[3] == 0.f));
      continue;
    }
    CHECK(t[3] == depth[i]);
    const float nn = t[0] * t[0] + t[1] * t[1] + t[2] * t[2];
    REQUIRE(std::fabs(nn - 1.f) < 1e-4f);
  }
  // A hand within the list: every pixel with a normal is a point.
  std::fill(mask.begin(), mask.end(), 0);
  int small = 0;
  for (int y = 10; y < 30; ++y)
    for (int x = 10; x < 30; ++x, ++small) mask[y * W + x] = 1;
  REQUIRE(small < prep.max_hand_points());
  REQUIRE(prep.run(DepthView{depth.data(), K}, mask.data()));
  CHECK(prep.num_points() == small);
}

// With the image context (FramePrep's points, in raster order), select_points searches a ball
// only over the rows it can reach and computes an unfiltered whole-list choice directly: the
// same indices as the full passes, for every filter, centre and radius; also on a crop.
TEST_CASE("pipeline: select_points with the image rows equals the full passes", "[pipeline]") {
  const PoseModelView v;
  SynthGenerator gen(SynthConfig{}, 4242);
  int compared = 0, restricted = 0;
  for (std::uint64_t f = 0; f < 6; ++f) {
    const Frame frame = gen.render(f);
    FramePrep prep;
    REQUIRE(prep.init(frame.width(), frame.height(), v));
    if (!prep.run(frame.view())) continue;
    const FeatureContext ctx = prep.context(frame.view());
    const HandPoint* pts = prep.points();
    const int n = prep.num_points();
    REQUIRE(n > 100);
    std::vector<int> a(512), b(512);
    for (int c = 0; c < n; c += 53)
      for (const float radius : {0.f, 8.f, 22.f, 45.f, 120.f})
        for (const PointFilter pf : {PointFilter::kAll, PointFilter::kEdge, PointFilter::kInterior})
          for (const int budget : {1, 64, 512}) {
            // Centres on the hand, and off it (in front, beside).
            for (const Eigen::Vector3f& centre :
                 {pts[c].p, Eigen::Vector3f(pts[c].p + Eigen::Vector3f(0, 30, -40)),
                  Eigen::Vector3f(0, 0, 10)}) {
              const int na = select_points(pts, n, pf, centre, radius, budget, a.data());
              const int nb = select_points(pts, n, pf, centre, radius, budget, b.data(), &ctx);
              REQUIRE(na == nb);
              REQUIRE(std::equal(a.begin(), a.begin() + na, b.begin()));
              ++compared;
              restricted += radius > 0.f && na > 0 && na < n;
            }
          }
  }
  CHECK(compared > 1000);
  CHECK(restricted > 100);
}

// FramePrep computes the PCA normals over the hand's rows only and clears the rows the last
// frame wrote: over a sequence of hands in other rows and frames of other sizes, every texel
// is still zero off the mask and probe_texel's value on it (as a fresh FramePrep gives).
TEST_CASE("pipeline: FramePrep texels stay zero off the mask from frame to frame", "[pipeline]") {
  const PoseModelView v;
  FramePrep prep;
  REQUIRE(prep.init(64, 48, v));
  struct Shot {
    int w, h, x0, y0, x1, y1;
  };
  const Shot shots[] = {{64, 48, 4, 2, 60, 46},  {64, 48, 10, 30, 40, 44}, {64, 48, 5, 3, 30, 12},
                        {40, 30, 2, 2, 38, 28},  {64, 48, 20, 20, 24, 24}, {33, 47, 1, 1, 32, 46},
                        {64, 48, 30, 40, 63, 47}};
  for (const Shot& s : shots) {
    INFO("frame " << s.w << "x" << s.h << " hand " << s.x0 << "," << s.y0);
    const Intrinsics K{60.f, 60.f, s.w / 2.f, s.h / 2.f, s.w, s.h};
    std::vector<float> depth(static_cast<std::size_t>(s.w) * s.h);
    std::vector<std::uint8_t> mask(depth.size(), 0);
    for (int y = 0; y < s.h; ++y)
      for (int x = 0; x < s.w; ++x) {
        depth[y * s.w + x] = 420.f + 0.3f * x - 0.2f * y + 4.f * std::sin(0.3f * x * y);
        mask[y * s.w + x] = x >= s.x0 && x < s.x1 && y >= s.y0 && y < s.y1;
      }
    // A given mask may hold pixels without a valid depth, outside the hand's rows: their
    // texels still follow probe_texel (depth +inf is "measured" to the depth feature).
    if (s.y0 > 1) {
      depth[0] = std::numeric_limits<float>::infinity();
      mask[0] = 1;
    }
    const DepthView dv{depth.data(), K};
    REQUIRE(prep.run(dv, mask.data()));
    FramePrep fresh;
    REQUIRE(fresh.init(64, 48, v));
    REQUIRE(fresh.run(dv, mask.data()));
    REQUIRE(prep.num_points() == fresh.num_points());
    CHECK(std::memcmp(prep.texels(), fresh.texels(), 4 * depth.size() * sizeof(float)) == 0);
    for (std::size_t i = 0; i < depth.size(); ++i) {
      const float* t = prep.texels() + 4 * i;
      if (!mask[i]) {
        REQUIRE((t[0] == 0.f && t[1] == 0.f && t[2] == 0.f && t[3] == 0.f));
      } else {
        REQUIRE(t[3] == (depth[i] > 0.f ? depth[i] : 0.f));  // probe_texel's depth rule
      }
    }
  }
  // Segmented hands (FramePrep's own mask: only the hand's box is cleared and written, the
  // last frame's box zeroed first) in other rows and columns from frame to frame.
  int segmented = 0;
  for (const Shot& s : shots) {
    INFO("segmented frame " << s.w << "x" << s.h << " hand " << s.x0 << "," << s.y0);
    const Intrinsics K{60.f, 60.f, s.w / 2.f, s.h / 2.f, s.w, s.h};
    std::vector<float> depth(static_cast<std::size_t>(s.w) * s.h, 0.f);
    for (int y = s.y0; y < s.y1; ++y)
      for (int x = s.x0; x < s.x1; ++x)
        depth[y * s.w + x] = 420.f + 0.3f * x - 0.2f * y + 4.f * std::sin(0.3f * x * y);
    const DepthView dv{depth.data(), K};
    FramePrep fresh;
    REQUIRE(fresh.init(64, 48, v));
    const bool found = fresh.run(dv, nullptr);
    REQUIRE(prep.run(dv, nullptr) == found);
    if (!found) continue;
    ++segmented;
    REQUIRE(prep.num_points() == fresh.num_points());
    CHECK(std::memcmp(prep.texels(), fresh.texels(), 4 * depth.size() * sizeof(float)) == 0);
    for (std::size_t i = 0; i < depth.size(); ++i)
      if (!prep.mask()[i]) REQUIRE(prep.texels()[4 * i + 3] == 0.f);
  }
  CHECK(segmented >= 4);
}
