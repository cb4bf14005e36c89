// palmtree synth: render synthetic hand depth frames into an MSRA-layout folder
// (docs/renderer.md).
#include <palmtree/platform/progress.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <atomic>
#include <cstdio>
#include <exception>
#include <fstream>
#include <memory>
#include <nlohmann/json.hpp>
#include <sstream>
#include <thread>
#include <utility>
#include <vector>

#include "command.h"

#include "family_options.h"

namespace palmtree::cli {
namespace {

struct SynthArgs {
  std::string out;
  std::uint64_t frames = 0;
  std::uint64_t seed = 1;
  std::pair<float, float> yaw{-70.0f, 70.0f}, pitch{-15.0f, 85.0f}, roll{-30.0f, 30.0f},
      dist{200.0f, 600.0f},
      sigma{train::SynthConfig{}.sigma_scale_min, train::SynthConfig{}.sigma_scale_max};
  std::string intrinsics;
  bool no_noise = false;
  int threads = 1;
  FamilyOptions fam;  // --family and the options that override it, --clutter
};

void check_range(const char* name, const std::pair<float, float>& r) {
  if (!(r.first <= r.second))
    throw train::Error(std::string(name) + " " + std::to_string(r.first) + " " +
                       std::to_string(r.second) + ": the first value must be <= the second");
}

int run_synth(const SynthArgs& a) {
  if (a.frames == 0) throw train::Error("--frames must be >= 1");
  if (a.threads < 1 || a.threads > 256) throw train::Error("--threads must be 1..256");
  check_range("--yaw", a.yaw);
  check_range("--pitch", a.pitch);
  check_range("--roll", a.roll);
  check_range("--dist", a.dist);
  if (!(a.dist.first > 0.0f)) throw train::Error("--dist must be > 0 mm");
  check_range("--sigma-scale", a.sigma);
  if (!(a.sigma.first >= 0.0f) || !(a.sigma.second <= 100.0f))
    throw train::Error("--sigma-scale must lie within 0..100");
  if (a.pitch.first < -90.0f || a.pitch.second > 90.0f)
    throw train::Error("--pitch must lie within -90..90 degrees");

  train::SynthConfig cfg;
  a.fam.apply(cfg);
  if (cfg.camera_family)
    throw train::Error(
        "--camera-family: its frames have per-frame cameras, an MSRA folder holds one; use "
        "train::SynthConfig::camera_family in memory (eval sets), or --intrinsics per folder");
  if (!a.intrinsics.empty()) cfg.K = parse_intrinsics(a.intrinsics);
  cfg.yaw_min = a.yaw.first;
  cfg.yaw_max = a.yaw.second;
  cfg.pitch_min = a.pitch.first;
  cfg.pitch_max = a.pitch.second;
  cfg.roll_min = a.roll.first;
  cfg.roll_max = a.roll.second;
  cfg.dist_min = a.dist.first;
  cfg.dist_max = a.dist.second;
  cfg.sigma_scale_min = a.sigma.first;
  cfg.sigma_scale_max = a.sigma.second;
  cfg.noise = !a.no_noise;
  const train::SynthGenerator gen(cfg, a.seed);
  train::MsraWriter writer(a.out);

  nlohmann::json meta;
  meta["generator"] = "palmtree synth";
  meta["seed"] = a.seed;
  meta["frames"] = a.frames;
  meta["intrinsics"] = {cfg.K.fx, cfg.K.fy, cfg.K.cx, cfg.K.cy, cfg.K.width, cfg.K.height};
  meta["yaw"] = {cfg.yaw_min, cfg.yaw_max};
  meta["pitch"] = {cfg.pitch_min, cfg.pitch_max};
  meta["roll"] = {cfg.roll_min, cfg.roll_max};
  meta["dist"] = {cfg.dist_min, cfg.dist_max};
  meta["sigma_scale"] = {cfg.sigma_scale_min, cfg.sigma_scale_max};
  meta["noise"] = cfg.noise;
  meta["clutter"] = cfg.clutter;
  meta["poses"] = a.fam.poses.empty() ? std::string("mixed") : a.fam.poses;
  meta["family"] = a.fam.family;
  meta["surface"] = std::string(train::surface_name(cfg.surface));
  meta["ellipsoid_fraction"] = cfg.ellipsoid_fraction;
  meta["hand_length"] = {cfg.hand_length_min, cfg.hand_length_max};
  meta["proportions"] = cfg.randomise_proportions;
  meta["forearm"] = {cfg.forearm_min, cfg.forearm_max};
  meta["sensor_family"] = cfg.sensor_family;
  meta["sensor"] =
      cfg.sensor_kind >= 0
          ? std::string(train::sensor_kind_name(static_cast<train::SensorKind>(cfg.sensor_kind)))
          : std::string(cfg.sensor_family ? "drawn" : "none");
  nlohmann::json per_frame = nlohmann::json::array();

  platform::Progress progress("synth", a.frames);
  // Frames are rendered in batches by the workers and written in index order, so the output
  // is the same for any thread count.
  const std::uint64_t batch = static_cast<std::uint64_t>(a.threads) * 8;
  std::vector<train::Frame> frames;
  std::vector<train::SynthSample> samples;
  for (std::uint64_t start = 0; start < a.frames; start += batch) {
    const std::uint64_t n = std::min(batch, a.frames - start);
    frames.assign(n, train::Frame{});
    samples.assign(n, train::SynthSample{});
    std::atomic<std::uint64_t> next{0};
    std::exception_ptr failure;
    std::atomic<bool> failed{false};
    auto work = [&] {
      try {
        for (std::uint64_t i; !failed && (i = next.fetch_add(1)) < n;) {
          samples[i] = gen.sample(start + i);
          frames[i] = gen.render(samples[i]);
          frames[i].source =
              "synth seed " + std::to_string(a.seed) + " frame " + std::to_string(start + i);
          progress.tick();
        }
      } catch (...) {
        if (!failed.exchange(true)) failure = std::current_exception();
      }
    };
    std::vector<std::thread> pool;
    const int workers = static_cast<int>(std::min<std::uint64_t>(a.threads, n));
    for (int t = 1; t < workers; ++t) pool.emplace_back(work);
    work();
    for (auto& t : pool) t.join();
    if (failure) std::rethrow_exception(failure);
    for (std::uint64_t i = 0; i < n; ++i) {
      writer.add(frames[i]);
      const train::SynthSample& s = samples[i];
      per_frame.push_back(
          {{"frame", start + i},
           {"gesture", s.gesture < 0 ? std::string("random")
                                     : std::string(train::gesture_name(
                                           static_cast<train::Gesture>(s.gesture)))},
           {"yaw", s.view.yaw},
           {"pitch", s.view.pitch},
           {"roll", s.view.roll},
           {"position", {s.view.position.x(), s.view.position.y(), s.view.position.z()}},
           {"hand_length", s.shape.hand_length()},
           {"surface", std::string(train::surface_name(s.surface))},
           {"forearm_length", s.shape.forearm_length},
           {"sleeve_start", s.shape.sleeve_start},
           {"band_width", s.shape.band_width},
           {"sensor", s.sensor_fam ? std::string(train::sensor_kind_name(s.sensor_fam->kind))
                                   : std::string(cfg.noise ? "default" : "exact")}});
    }
  }
  writer.finish();
  progress.finish();
  meta["per_frame"] = std::move(per_frame);
  const std::string meta_path = a.out + "/synth.json";
  std::ofstream os(meta_path);
  os << meta.dump(1) << "\n";
  if (!os) throw train::Error(meta_path + ": write failed");
  std::printf("wrote %llu frames (%dx%d, seed %llu, poses %s%s%s) to %s\n",
              static_cast<unsigned long long>(a.frames), cfg.K.width, cfg.K.height,
              static_cast<unsigned long long>(a.seed),
              (a.fam.poses.empty() ? "mixed" : a.fam.poses.c_str()),
              cfg.noise ? ", noise" : ", exact", cfg.clutter ? ", clutter" : "", a.out.c_str());
  return 0;
}

const Registrar reg_synth(
    "synth",
    "Render synthetic right-hand depth frames (joints, exact normals, part labels) into an "
    "MSRA-layout folder",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<SynthArgs>();
      sub.add_option("--out", a->out,
                     "Output folder (joint.txt, NNNNNN_depth.bin, _normals.bin, _labels.bin, "
                     "synth.json)")
          ->required();
      sub.add_option("--frames", a->frames, "Number of frames")->required();
      sub.add_option("--seed", a->seed, "Sequence seed (frame i depends on seed and i only)")
          ->capture_default_str();
      sub.add_option("--yaw", a->yaw, "Yaw range, degrees (A B; default -70 70)");
      sub.add_option("--pitch", a->pitch,
                     "Pitch range, degrees (A B; default -15 85); 0 = palm to the camera, "
                     "fingers up; > 0 tips the fingers toward the camera");
      sub.add_option("--roll", a->roll, "In-plane roll range, degrees (A B; default -30 30)");
      sub.add_option("--dist", a->dist, "Palm-centre distance range, mm (A B; default 200 600)");
      sub.add_option("--sigma-scale", a->sigma,
                     "Depth noise scale range (A B; default 0.05 0.3: sd = scale x (0.4 + 1.2 "
                     "(z / 400 mm)^2) mm, calibrated on real frames, see palmtree noise)");
      sub.add_option(
          "--intrinsics", a->intrinsics,
          "Camera fx,fy,cx,cy,width,height (default MSRA 241.42,241.42,160,120,320,240)");
      sub.add_flag("--no-noise", a->no_noise, "Exact depth: no sensor noise, dropouts or speckles");
      a->fam.add(sub);
      sub.add_option("--threads", a->threads, "Rendering threads (output is identical for any)")
          ->capture_default_str();
      return [a] { return run_synth(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
