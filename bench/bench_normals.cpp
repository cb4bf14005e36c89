// bench_normals: per-pixel surface normals of noisy synthetic hand frames, palmtree against
// PCL IntegralImageNormalEstimation and OpenCV rgbd::RgbdNormals (FALS), side by side: median
// ms per frame over several runs, angular error and coverage on the hand pixels.
//
//   bench_normals [--dataset DIR] [--frames N] [--runs R] [--radius MM] [--seed S]
//                 [--tree-model M]   (default models/normal_tree.ptn; skipped if missing)
//                 [--noise on|off] [--quantum MM] [--sigma-scale X] [--ray-noise K]
//                 [--only palmtree|pca]
//
// --noise off renders exact depth (no noise, no missing pixels); --quantum overrides the depth
// quantisation step and --sigma-scale multiplies each frame's noise sd (analysis only: the
// standard figures use the renderer's own sensor model). --ray-noise sets
// PcaNormalParams::ray_noise_ratio (0 = plain PCA). --only skips the other methods.
//
// Columns: "ms/frame" = median over runs of the wall-clock mean per frame, "cpu ms" the same in
// process CPU time (all threads); "interior" = hand pixels not on the silhouette, "sil" =
// silhouette pixels (which get the in-plane silhouette normal, as the paper says), "band" =
// interior pixels within 2 px of the silhouette.
//
// Without --dataset, N frames (default 40) are rendered with train::SynthGenerator (320 x 240,
// sensor noise on). Every method gets the same input: the frame's depth restricted to the
// estimator mask (valid depth with a hand or forearm label). Only the normal computation is
// timed (conversions into a peer's own point format are not). Errors are measured on the hand
// pixels (exact normal, valid depth, hand label); peers' normals are turned toward the camera
// before measuring (their sign convention is not what is compared); palmtree's are not. Coverage =
// hand pixels with a finite non-zero normal.
#include <palmtree/normals.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/normal_tree_train.h>
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <ctime>
#include <functional>
#include <memory>
#include <string>
#include <vector>

#ifdef PALMTREE_BENCH_HAVE_PCL
#include <pcl/features/integral_image_normal.h>
#include <pcl/point_cloud.h>
#include <pcl/point_types.h>
#endif
#ifdef PALMTREE_BENCH_HAVE_OPENCV
#include <opencv2/core.hpp>
#include <opencv2/rgbd.hpp>
#endif

using namespace palmtree;

namespace {

struct Input {
  train::Frame frame;
  std::vector<std::uint8_t> mask;   // estimator mask (valid depth, hand or forearm label)
  std::vector<float> masked_depth;  // depth restricted to the mask (0 elsewhere)
  std::vector<std::uint8_t> eval;   // hand pixels the error is measured on
  std::vector<std::uint8_t> sil;    // silhouette pixels of the mask
  std::vector<std::uint8_t> band;   // non-silhouette pixels within 2 px (Chebyshev) of one
};

// One method under test. prepare() converts the input into the method's own format (untimed),
// compute() is what is timed, fetch() writes normals in palmtree's layout (3 floats per pixel,
// zero = no normal).
struct Method {
  std::string name;
  std::function<void(const Input&)> prepare;
  std::function<void()> compute;
  std::function<void(const Input&, std::vector<float>&)> fetch;
  // Peers: turn each normal toward the camera before scoring (their sign is not what is
  // compared). palmtree's normals are scored as they are (silhouette normals lie in the image
  // plane and may face away from the optical axis).
  bool orient_peer = false;
};

// ---- palmtree -----------------------------------------------------------------------------
// One entry per palmtree method.
void add_palmtree_methods(std::vector<Method>& out, int w, int h, float radius_mm, float ray_noise,
                          float jump_mm, const std::string& tree_model, bool with_tree) {
  auto pca = std::make_shared<PcaNormals>();
  PcaNormalParams p;
  p.radius_mm = radius_mm;
  if (ray_noise >= 0.f) p.ray_noise_ratio = ray_noise;
  if (jump_mm >= 0.f) p.max_depth_jump_mm = jump_mm;
  if (!pca->init(w, h, p)) {
    std::fprintf(stderr, "bench_normals: bad radius %.1f\n", static_cast<double>(radius_mm));
    std::exit(1);
  }
  auto buf = std::make_shared<std::vector<float>>();
  auto in = std::make_shared<const Input*>(nullptr);
  char name[64];
  std::snprintf(name, sizeof name, "palmtree PCA (r %g mm)", static_cast<double>(radius_mm));
  out.push_back({name,
                 [buf, in](const Input& i) {
                   *in = &i;
                   buf->resize(3 * i.frame.depth.size());
                 },
                 [pca, buf, in] {
                   const Input& i = **in;
                   pca->compute(i.frame.view(), i.mask.data(), buf->data(), nullptr);
                 },
                 [buf](const Input&, std::vector<float>& n) { n = *buf; }});

  if (!with_tree) return;
  // The normal tree (docs/normal_tree.md), when its model is there.
  std::shared_ptr<train::NormalTreeHandle> tree;
  try {
    tree = std::make_shared<train::NormalTreeHandle>(tree_model);
  } catch (const std::exception& e) {
    std::printf("palmtree tree skipped: %s\n", e.what());
    return;
  }
  if (!tree->tree().init(w, h)) return;
  auto tbuf = std::make_shared<std::vector<float>>();
  auto tin = std::make_shared<const Input*>(nullptr);
  std::snprintf(name, sizeof name, "palmtree tree (%u tree%s, %u nodes)",
                tree->tree().info().tree_count, tree->tree().info().tree_count > 1 ? "s" : "",
                tree->tree().info().node_count);
  out.push_back({name,
                 [tbuf, tin](const Input& i) {
                   *tin = &i;
                   tbuf->resize(3 * i.frame.depth.size());
                 },
                 [tree, tbuf, tin] {
                   const Input& i = **tin;
                   tree->tree().compute(i.frame.view(), i.mask.data(), tbuf->data(), nullptr);
                 },
                 [tbuf](const Input&, std::vector<float>& n) { n = *tbuf; }});
}

// Default normal tree model: $PALMTREE_MODELS_DIR or the source tree's models/.
std::string default_tree_model() {
  if (const char* env = std::getenv("PALMTREE_MODELS_DIR"))
    return std::string(env) + "/normal_tree.ptn";
  std::string here = __FILE__;  // .../bench/bench_normals.cpp
  const std::size_t slash = here.find_last_of('/');
  here = slash == std::string::npos ? std::string(".") : here.substr(0, slash);
  return here + "/../models/normal_tree.ptn";
}

// ---- PCL ----------------------------------------------------------------------------------
#ifdef PALMTREE_BENCH_HAVE_PCL
void add_pcl_method(std::vector<Method>& out, int method, const char* label) {
  using Cloud = pcl::PointCloud<pcl::PointXYZ>;
  auto cloud = std::make_shared<Cloud>();
  auto normals = std::make_shared<pcl::PointCloud<pcl::Normal>>();
  auto ne = std::make_shared<pcl::IntegralImageNormalEstimation<pcl::PointXYZ, pcl::Normal>>();
  ne->setNormalEstimationMethod(
      static_cast<
          pcl::IntegralImageNormalEstimation<pcl::PointXYZ, pcl::Normal>::NormalEstimationMethod>(
          method));
  ne->setMaxDepthChangeFactor(0.02f);  // PCL's tutorial values (cloud in metres)
  ne->setNormalSmoothingSize(10.0f);
  out.push_back({std::string("PCL IntegralImage ") + label,
                 [cloud, ne](const Input& i) {
                   const Intrinsics& K = i.frame.K;
                   cloud->width = static_cast<std::uint32_t>(K.width);
                   cloud->height = static_cast<std::uint32_t>(K.height);
                   cloud->is_dense = false;
                   cloud->points.resize(static_cast<std::size_t>(K.width) * K.height);
                   const float nan = std::numeric_limits<float>::quiet_NaN();
                   for (int v = 0; v < K.height; ++v)
                     for (int u = 0; u < K.width; ++u) {
                       const std::size_t k = static_cast<std::size_t>(v) * K.width + u;
                       const float z = i.masked_depth[k];
                       pcl::PointXYZ& p = cloud->points[k];
                       if (z > 0.f) {
                         const Eigen::Vector3f q = K.backproject(u, v, z) * 0.001f;
                         p.x = q.x();
                         p.y = q.y();
                         p.z = q.z();
                       } else {
                         p.x = p.y = p.z = nan;
                       }
                     }
                   ne->setInputCloud(cloud);
                 },
                 [ne, normals] { ne->compute(*normals); },
                 [normals](const Input& i, std::vector<float>& n) {
                   n.assign(3 * i.frame.depth.size(), 0.f);
                   for (std::size_t k = 0; k < i.frame.depth.size() && k < normals->size(); ++k) {
                     const pcl::Normal& q = (*normals)[k];
                     if (!std::isfinite(q.normal_x) || !std::isfinite(q.normal_y) ||
                         !std::isfinite(q.normal_z))
                       continue;
                     n[3 * k] = q.normal_x;
                     n[3 * k + 1] = q.normal_y;
                     n[3 * k + 2] = q.normal_z;
                   }
                 },
                 true});
}
#endif

// ---- OpenCV -------------------------------------------------------------------------------
#ifdef PALMTREE_BENCH_HAVE_OPENCV
void add_opencv_method(std::vector<Method>& out, int w, int h, const Intrinsics& K, int window) {
  cv::Mat Kcv = (cv::Mat_<float>(3, 3) << K.fx, 0, K.cx, 0, K.fy, K.cy, 0, 0, 1);
  auto est = std::make_shared<cv::rgbd::RgbdNormals>(
      h, w, CV_32F, Kcv, window, cv::rgbd::RgbdNormals::RGBD_NORMALS_METHOD_FALS);
  est->initialize();
  auto points = std::make_shared<cv::Mat>();
  auto normals = std::make_shared<cv::Mat>();
  out.push_back({"OpenCV rgbd FALS (window " + std::to_string(window) + ")",
                 [points, Kcv](const Input& i) {
                   cv::Mat depth(i.frame.height(), i.frame.width(), CV_32F);
                   for (int v = 0; v < depth.rows; ++v)
                     for (int u = 0; u < depth.cols; ++u)
                       depth.at<float>(v, u) =
                           i.masked_depth[static_cast<std::size_t>(v) * depth.cols + u] * 0.001f;
                   cv::rgbd::depthTo3d(depth, Kcv, *points);
                 },
                 [est, points, normals] { (*est)(*points, *normals); },
                 [normals](const Input& i, std::vector<float>& n) {
                   n.assign(3 * i.frame.depth.size(), 0.f);
                   for (int v = 0; v < normals->rows; ++v)
                     for (int u = 0; u < normals->cols; ++u) {
                       const cv::Vec3f q = normals->at<cv::Vec3f>(v, u);
                       if (!std::isfinite(q[0]) || !std::isfinite(q[1]) || !std::isfinite(q[2]))
                         continue;
                       const std::size_t k = static_cast<std::size_t>(v) * normals->cols + u;
                       n[3 * k] = q[0];
                       n[3 * k + 1] = q[1];
                       n[3 * k + 2] = q[2];
                     }
                 },
                 true});
}
#endif

Input make_input(train::Frame f) {
  Input in;
  in.frame = std::move(f);
  const std::size_t n = in.frame.depth.size();
  in.mask.resize(n);
  mask_from_valid_depth(in.frame.view(), in.mask.data());
  const bool labelled = in.frame.labels.size() == n;
  if (labelled)
    for (std::size_t i = 0; i < n; ++i)
      if (!(part::is_hand(in.frame.labels[i]) || in.frame.labels[i] == part::kForearm))
        in.mask[i] = 0;
  in.masked_depth.assign(n, 0.f);
  in.eval.assign(n, 0);
  in.sil.assign(n, 0);
  in.band.assign(n, 0);
  const bool has_normals = in.frame.normals.size() == 3 * n;
  for (int v = 0; v < in.frame.height(); ++v)
    for (int u = 0; u < in.frame.width(); ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * in.frame.width() + u;
      if (!in.mask[i]) continue;
      in.masked_depth[i] = in.frame.depth[i];
      in.sil[i] = is_silhouette(in.mask.data(), in.frame.width(), in.frame.height(), u, v);
      if (!has_normals) continue;
      const float* g = &in.frame.normals[3 * i];
      if (g[0] == 0.f && g[1] == 0.f && g[2] == 0.f) continue;
      if (labelled && !part::is_hand(in.frame.labels[i])) continue;
      in.eval[i] = 1;
    }
  const int W = in.frame.width(), H = in.frame.height();
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * W + u;
      if (!in.mask[i] || in.sil[i]) continue;
      for (int dv = -2; dv <= 2 && !in.band[i]; ++dv)
        for (int du = -2; du <= 2; ++du) {
          const int x = u + du, y = v + dv;
          if (x < 0 || y < 0 || x >= W || y >= H) continue;
          if (in.sil[static_cast<std::size_t>(y) * W + x]) {
            in.band[i] = 1;
            break;
          }
        }
    }
  return in;
}

struct Score {
  std::vector<double> errors, errors_inner, errors_sil, errors_band;
  std::size_t pixels = 0, covered = 0;
};

void score(const Input& in, const std::vector<float>& n, bool orient, Score& s) {
  const Intrinsics& K = in.frame.K;
  for (int v = 0; v < K.height; ++v)
    for (int u = 0; u < K.width; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * K.width + u;
      if (!in.eval[i]) continue;
      ++s.pixels;
      const float* e = &n[3 * i];
      const double le = std::sqrt(double(e[0]) * e[0] + double(e[1]) * e[1] + double(e[2]) * e[2]);
      if (!(le > 1e-6)) continue;
      ++s.covered;
      const float* g = &in.frame.normals[3 * i];
      double dot = (double(e[0]) * g[0] + double(e[1]) * g[1] + double(e[2]) * g[2]) / le;
      const Eigen::Vector3f p = K.backproject(u, v, in.frame.depth[i]);
      if (orient && e[0] * p.x() + e[1] * p.y() + e[2] * p.z() > 0.f) dot = -dot;
      const double a = std::acos(std::clamp(dot, -1.0, 1.0)) * 180.0 / M_PI;
      s.errors.push_back(a);
      (in.sil[i] ? s.errors_sil : s.errors_inner).push_back(a);
      if (in.band[i]) s.errors_band.push_back(a);
    }
}

// CPU time of the whole process (all threads, so multi-threaded peers are charged in full);
// steadier than wall time on a shared machine.
double process_cpu_ms() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

double median(std::vector<double> v) {
  if (v.empty()) return NAN;
  std::nth_element(v.begin(), v.begin() + v.size() / 2, v.end());
  return v[v.size() / 2];
}
double mean(const std::vector<double>& v) {
  double s = 0;
  for (double x : v) s += x;
  return v.empty() ? NAN : s / v.size();
}

}  // namespace

int main(int argc, char** argv) {
  std::string dataset;
  int frames = 40, runs = 5;
  float radius = PcaNormalParams{}.radius_mm;
  unsigned long long seed = 1;
  std::string tree_model = default_tree_model();
  bool noise = true;
  float quantum = -1.f, sigma_scale = -1.f, ray_noise = -1.f, jump = -1.f;
  std::string only;
  for (int i = 1; i < argc; ++i) {
    const std::string a = argv[i];
    auto next = [&]() -> const char* {
      if (i + 1 >= argc) {
        std::fprintf(stderr, "bench_normals: %s needs a value\n", a.c_str());
        std::exit(2);
      }
      return argv[++i];
    };
    if (a == "--dataset")
      dataset = next();
    else if (a == "--frames")
      frames = std::atoi(next());
    else if (a == "--runs")
      runs = std::atoi(next());
    else if (a == "--radius")
      radius = static_cast<float>(std::atof(next()));
    else if (a == "--seed")
      seed = std::strtoull(next(), nullptr, 10);
    else if (a == "--tree-model")
      tree_model = next();
    else if (a == "--noise")
      noise = std::string(next()) != "off";
    else if (a == "--quantum")
      quantum = static_cast<float>(std::atof(next()));
    else if (a == "--sigma-scale")
      sigma_scale = static_cast<float>(std::atof(next()));
    else if (a == "--ray-noise")
      ray_noise = static_cast<float>(std::atof(next()));
    else if (a == "--jump")
      jump = static_cast<float>(std::atof(next()));
    else if (a == "--only")
      only = next();
    else {
      std::fprintf(stderr,
                   "usage: bench_normals [--dataset DIR] [--frames N] [--runs R] [--radius MM] "
                   "[--seed S] [--tree-model M] [--noise on|off] [--quantum MM] "
                   "[--sigma-scale X] [--ray-noise K] [--jump MM] [--only palmtree|pca]\n");
      return 2;
    }
  }
  if (frames < 1 || runs < 1) return 2;

  std::vector<Input> inputs;
  std::string source;
  try {
    if (!dataset.empty()) {
      const train::Dataset ds(dataset);
      const std::size_t n = std::min<std::size_t>(frames, ds.size());
      for (std::size_t k = 0; k < n; ++k) inputs.push_back(make_input(ds.load(k)));
      source = dataset;
    } else {
      train::SynthConfig cfg;  // 320 x 240, sensor noise on
      cfg.noise = noise;
      const train::SynthGenerator gen(cfg, seed);
      for (int k = 0; k < frames; ++k) {
        train::SynthSample smp = gen.sample(static_cast<std::uint64_t>(k));
        if (quantum > 0.f) smp.sensor.quantum = quantum;
        if (sigma_scale >= 0.f) smp.sensor.sigma_scale *= sigma_scale;
        train::Frame fr = gen.render(smp);
        inputs.push_back(make_input(std::move(fr)));
      }
      source = std::string("synthetic ") + (noise ? "noisy" : "noise-free") + " hands, seed " +
               std::to_string(seed);
      if (quantum > 0.f) source += ", quantum " + std::to_string(quantum) + " mm";
      if (sigma_scale >= 0.f) source += ", noise x" + std::to_string(sigma_scale);
    }
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_normals: %s\n", e.what());
    return 1;
  }
  if (inputs.empty()) return 1;
  int w = 0, h = 0;
  std::size_t eval_pixels = 0, mask_pixels = 0;
  for (const Input& in : inputs) {
    w = std::max(w, in.frame.width());
    h = std::max(h, in.frame.height());
    for (std::size_t i = 0; i < in.mask.size(); ++i) {
      eval_pixels += in.eval[i];
      mask_pixels += in.mask[i];
    }
  }
  if (eval_pixels == 0) {
    std::fprintf(stderr, "bench_normals: no hand pixels with exact normals\n");
    return 1;
  }

  std::vector<Method> methods;
  add_palmtree_methods(methods, w, h, radius, ray_noise, jump, tree_model, only != "pca");
  const bool peers = only.empty();
  (void)peers;
#ifdef PALMTREE_BENCH_HAVE_PCL
  if (peers) {
    using IINE = pcl::IntegralImageNormalEstimation<pcl::PointXYZ, pcl::Normal>;
    add_pcl_method(methods, IINE::COVARIANCE_MATRIX, "COVARIANCE_MATRIX");
    add_pcl_method(methods, IINE::AVERAGE_3D_GRADIENT, "AVERAGE_3D_GRADIENT");
  }
#endif
#ifdef PALMTREE_BENCH_HAVE_OPENCV
  const bool same_camera = std::all_of(inputs.begin(), inputs.end(), [&](const Input& in) {
    return in.frame.K == inputs[0].frame.K;
  });
  if (same_camera && peers) {
    add_opencv_method(methods, w, h, inputs[0].frame.K, 7);
    add_opencv_method(methods, w, h, inputs[0].frame.K, 3);
  }
#endif

  std::printf(
      "bench_normals: %zu frames %dx%d (%s), %d runs, %zu mask pixels, %zu hand pixels "
      "scored\n",
      inputs.size(), w, h, source.c_str(), runs, mask_pixels, eval_pixels);
  std::size_t sil_pixels = 0;
  for (const Input& in : inputs)
    for (std::size_t i = 0; i < in.eval.size(); ++i) sil_pixels += in.eval[i] && in.sil[i];
  std::printf("scored pixels on the silhouette: %.1f %%\n",
              100.0 * static_cast<double>(sil_pixels) / eval_pixels);
  std::printf("%-40s %8s %8s %8s %7s %9s %7s %7s %8s\n", "method", "ms/frame", "cpu ms", "mean deg",
              "median", "interior", "sil", "band", "coverage");
  std::vector<float> normals;
  struct Row {
    std::string name;
    double ms, mean_deg, coverage;
  };
  std::vector<Row> rows;
  for (Method& m : methods) {
    Score s;
    std::vector<double> run_ms, run_cpu;
    for (int r = 0; r < runs; ++r) {
      double total = 0, cpu = 0;
      for (const Input& in : inputs) {
        m.prepare(in);
        const double c0 = process_cpu_ms();
        const auto t0 = std::chrono::steady_clock::now();
        m.compute();
        total += std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                     .count();
        cpu += process_cpu_ms() - c0;
        if (r == 0) {
          m.fetch(in, normals);
          score(in, normals, m.orient_peer, s);
        }
      }
      run_ms.push_back(total / inputs.size());
      run_cpu.push_back(cpu / inputs.size());
    }
    std::printf("%-40s %8.3f %8.3f %8.2f %7.2f %9.2f %7.2f %7.2f %6.1f %%\n", m.name.c_str(),
                median(run_ms), median(run_cpu), mean(s.errors), median(s.errors),
                mean(s.errors_inner), mean(s.errors_sil), mean(s.errors_band),
                100.0 * static_cast<double>(s.covered) / s.pixels);
    rows.push_back(
        {m.name, median(run_ms), mean(s.errors), static_cast<double>(s.covered) / s.pixels});
  }
  // The normals issue's targets, from the rows above (rows 0 and 1 are palmtree PCA and tree).
  auto verdict = [](bool ok) { return ok ? "met" : "NOT met"; };
  const Row& pca = rows[0];
  std::printf("targets:\n  PCA mean error <= 10 deg: %.2f deg, %s\n", pca.mean_deg,
              verdict(pca.mean_deg <= 10.0));
  std::printf("  PCA coverage >= 95 %%: %.1f %%, %s\n", 100.0 * pca.coverage,
              verdict(pca.coverage >= 0.95));
  std::size_t first_peer = 1;
  if (rows.size() > 1 && rows[1].name.rfind("palmtree tree", 0) == 0) {
    const Row& tree = rows[1];
    first_peer = 2;
    std::printf("  tree within 4 deg of PCA: %+.2f deg, %s\n", tree.mean_deg - pca.mean_deg,
                verdict(tree.mean_deg - pca.mean_deg <= 4.0));
    std::printf("  tree >= 3x faster than PCA: %.2fx, %s\n", pca.ms / tree.ms,
                verdict(pca.ms >= 3.0 * tree.ms));
  }
  for (std::size_t i = first_peer; i < rows.size(); ++i)
    std::printf("  PCA faster than %s: %.2fx, %s\n", rows[i].name.c_str(), rows[i].ms / pca.ms,
                verdict(pca.ms < rows[i].ms));
#ifndef PALMTREE_BENCH_HAVE_PCL
  std::printf("peer PCL skipped: not installed\n");
#endif
#ifndef PALMTREE_BENCH_HAVE_OPENCV
  std::printf("peer OpenCV skipped: not installed\n");
#else
  if (!same_camera) std::printf("peer OpenCV skipped: frames with different cameras\n");
#endif
  return 0;
}
