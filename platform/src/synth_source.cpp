// The synthetic live source (see synth_source.h).
#include <palmtree/platform/synth_source.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <thread>

namespace palmtree::platform {

namespace {

[[noreturn]] void spec_error(const SourceSpec& spec, const std::string& why) {
  throw SourceError("source spec '" + spec.text + "': " + why);
}

bool get_bool(const SourceSpec& spec, const char* key, bool fallback) {
  if (!spec.has(key)) return fallback;
  const std::string v = spec.get(key);
  if (v == "1" || v == "true" || v == "yes") return true;
  if (v == "0" || v == "false" || v == "no") return false;
  spec_error(spec, std::string(key) + "=" + v + " (expected 0 or 1)");
}

// SplitMix64 finaliser: decorrelates (seed, frame) into a noise seed.
std::uint64_t mix(std::uint64_t seed, std::uint64_t i) {
  std::uint64_t z = seed * 0x9E3779B97F4A7C15ull + i + 0x632BE59BD9B4E019ull;
  z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
  z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
  return z ^ (z >> 31);
}

}  // namespace

SynthOptions synth_options_from_spec(const SourceSpec& spec) {
  static const char* const kKeys[] = {"fps",     "seed",  "w",     "h",      "width", "height",
                                      "clutter", "noise", "speed", "period", "poses", "frames",
                                      "unit",    "fx",    "fy",    "cx",     "cy",    "motion",
                                      "hand",    "hands", "leave"};
  for (const auto& [k, v] : spec.params) {
    bool known = false;
    for (const char* kk : kKeys) known = known || k == kk;
    if (!known) {
      std::string list;
      for (const char* kk : kKeys) list += (list.empty() ? "" : ", ") + std::string(kk);
      spec_error(spec, "unknown parameter '" + k + "' for synth (known: " + list + ")");
    }
  }
  if (!spec.target.empty())
    spec_error(spec, "synth takes no target (write synth?seed=2, not synth:" + spec.target + ")");
  if ((spec.has("w") && spec.has("width")) || (spec.has("h") && spec.has("height")))
    spec_error(spec, "give w/h or width/height, not both");
  SynthOptions o;
  o.seed = static_cast<std::uint64_t>(spec.get_int("seed", 1, 0, 2147483647));
  o.width = spec.get_int(spec.has("width") ? "width" : "w", 320, 16, 4096);
  o.height = spec.get_int(spec.has("height") ? "height" : "h", 240, 16, 4096);
  o.fps = spec.get_double("fps", 30.0, 0.1, 1000.0);
  o.period_s = spec.get_double("period", 1.0, 0.01, 3600.0);
  o.clutter = get_bool(spec, "clutter", false);
  o.noise = get_bool(spec, "noise", true);
  o.frames = static_cast<std::uint64_t>(spec.get_int("frames", 0, 0, 2147483647));
  o.unit_mm = static_cast<float>(spec.get_double("unit", 1.0, 0.01, 100.0));
  const std::string speed = spec.get("speed", "realtime");
  if (speed == "realtime")
    o.realtime = true;
  else if (speed == "fast")
    o.realtime = false;
  else
    spec_error(spec, "speed=" + speed + " (known: realtime, fast)");
  const std::string poses = spec.get("poses", "mixed");
  if (poses == "mixed")
    o.poses = train::SynthConfig::Poses::kMixed;
  else if (poses == "gestures")
    o.poses = train::SynthConfig::Poses::kGestures;
  else if (poses == "random")
    o.poses = train::SynthConfig::Poses::kRandom;
  else
    spec_error(spec, "poses=" + poses + " (known: mixed, gestures, random)");
  o.has_intrinsics = spec.get_intrinsics(o.K);
  const std::string motion = spec.get("motion", "moving");
  if (motion == "static")
    o.still = true;
  else if (motion == "fingers")
    o.fingers_only = true;
  else if (motion != "moving")
    spec_error(spec, "motion=" + motion + " (known: moving, static, fingers)");
  const std::string hand = spec.get("hand", "right");
  if (hand == "left")
    o.left = true;
  else if (hand != "right")
    spec_error(spec, "hand=" + hand + " (known: right, left)");
  o.hands = spec.get_int("hands", 1, 1, 2);
  o.leave = get_bool(spec, "leave", false);
  if (o.left && o.hands == 2)
    spec_error(spec, "hand=left with hands=2 (two hands are a right and a left one)");
  return o;
}

SynthSource::SynthSource(SynthOptions opts) : opts_(std::move(opts)) {}
SynthSource::~SynthSource() { close(); }

SourceStatus SynthSource::open() {
  close();
  Intrinsics K = default_intrinsics(opts_.width, opts_.height);
  if (opts_.has_intrinsics) {
    K.fx = opts_.K.fx;
    K.fy = opts_.K.fy;
    K.cx = opts_.K.cx;
    K.cy = opts_.K.cy;
  }
  train::SynthConfig cfg;
  cfg.K = K;
  cfg.noise = opts_.noise;
  cfg.clutter = false;  // one static background for the sequence, made below
  cfg.poses = opts_.poses;
  try {
    gen_ = std::make_unique<train::SynthGenerator>(cfg, opts_.seed);
    first_ = gen_->sample(0);
    if (opts_.hands == 2) {
      gen2_ = std::make_unique<train::SynthGenerator>(cfg, mix(opts_.seed, 0x5eed2ull) >> 33);
      first2_ = gen2_->sample(0);
    }
    if (opts_.clutter) {
      // The background is made around a reference hand at the farthest distance with the
      // forearm pointing away (the deepest the hand ever reaches), so the moving hand never
      // goes through it.
      train::SynthConfig ref = cfg;
      ref.clutter = true;
      ref.dist_min = ref.dist_max = cfg.dist_max;
      ref.pitch_min = ref.pitch_max = cfg.pitch_max;
      first_.clutter = train::SynthGenerator(ref, opts_.seed).sample(0).clutter;
    }
  } catch (const std::exception& e) {
    gen_.reset();
    return SourceStatus::make(SourceCode::kError, "synth: " + std::string(e.what()));
  }
  per_key_ = std::max<std::uint64_t>(
      1, static_cast<std::uint64_t>(std::llround(opts_.period_s * opts_.fps)));
  info_ = SourceInfo{};
  info_.width = opts_.width;
  info_.height = opts_.height;
  info_.unit_mm = opts_.unit_mm;
  info_.fps = opts_.fps;
  info_.has_intrinsics = true;
  info_.K = K;
  info_.format = "synth";
  open_ = true;
  return SourceStatus::Ok();
}

SourceStatus SynthSource::start() {
  if (!open_) return SourceStatus::make(SourceCode::kError, "synth: start() before open()");
  started_ = true;
  next_index_ = 0;
  t0_ = Clock::now();
  return SourceStatus::Ok();
}

void SynthSource::stop() { started_ = false; }

void SynthSource::close() {
  stop();
  open_ = false;
  gen_.reset();
  gen2_.reset();
}

std::string SynthSource::description() const {
  std::string d = "synth seed " + std::to_string(opts_.seed) + " " + std::to_string(opts_.width) +
                  "x" + std::to_string(opts_.height);
  char buf[64];
  std::snprintf(buf, sizeof buf, " @%g fps%s", opts_.fps, opts_.realtime ? "" : " (fast)");
  d += buf;
  if (opts_.clutter) d += ", clutter";
  if (!opts_.noise) d += ", no noise";
  if (opts_.still) d += ", static";
  if (opts_.fingers_only) d += ", fingers moving";
  if (opts_.left) d += ", left hand";
  if (opts_.hands == 2) d += ", two hands";
  if (opts_.leave) d += ", leaves the view";
  return d;
}

train::SynthSample SynthSource::keyframe(std::uint64_t k, int hand) const {
  const train::SynthSample& first = hand == 0 ? first_ : first2_;
  train::SynthSample s = k == 0 ? first : (hand == 0 ? gen_ : gen2_)->sample(k);
  s.shape = first.shape;
  s.clutter = hand == 0 ? first_.clutter : train::Scene{};
  s.sensor = first.sensor;
  return s;
}

train::SynthSample SynthSource::sample_hand(std::uint64_t i, int hand) const {
  if (!gen_ || (hand == 1 && !gen2_)) throw SourceError("synth: sample() before open()");
  const std::uint64_t noise = mix(opts_.seed + static_cast<std::uint64_t>(hand) * 0x9E37ull, i);
  if (opts_.still)
    return train::SynthGenerator::blend(keyframe(0, hand), keyframe(0, hand), 0.f, noise);
  const std::uint64_t k = i / per_key_;
  const float u = static_cast<float>(i % per_key_) / static_cast<float>(per_key_);
  const float t = u * u * (3.0f - 2.0f * u);  // smoothstep: zero velocity at the keyframes
  train::SynthSample s =
      train::SynthGenerator::blend(keyframe(k, hand), keyframe(k + 1, hand), t, noise);
  if (opts_.fingers_only) s.view = keyframe(0, hand).view;  // the palm held, the fingers move
  return s;
}

train::SynthSample SynthSource::sample(std::uint64_t i) const { return sample_hand(i, 0); }

bool SynthSource::present(std::uint64_t i) const {
  if (!opts_.leave) return true;
  const auto away = static_cast<std::uint64_t>(std::llround(2.0 * opts_.fps));
  const auto back = static_cast<std::uint64_t>(std::llround(3.0 * opts_.fps));
  return i < away || i >= back;
}

namespace {

// The frame flipped left to right: depth, labels, normals (x negated) and joints, the joints
// through the exact pixel mapping u -> w - 1 - u at the same depth.
void mirror_frame(train::Frame& f) {
  const int w = f.K.width, h = f.K.height;
  for (int v = 0; v < h; ++v) {
    const std::size_t row = static_cast<std::size_t>(v) * w;
    std::reverse(f.depth.begin() + static_cast<std::ptrdiff_t>(row),
                 f.depth.begin() + static_cast<std::ptrdiff_t>(row + w));
    if (f.labels.size() == f.depth.size())
      std::reverse(f.labels.begin() + static_cast<std::ptrdiff_t>(row),
                   f.labels.begin() + static_cast<std::ptrdiff_t>(row + w));
    if (f.normals.size() == 3 * f.depth.size()) {
      float* n = f.normals.data() + 3 * row;
      for (int u = 0; u < w / 2; ++u)
        for (int c = 0; c < 3; ++c) std::swap(n[3 * u + c], n[3 * (w - 1 - u) + c]);
      for (int u = 0; u < w; ++u) n[3 * u] = -n[3 * u];
    }
  }
  const float shift = static_cast<float>(w - 1) - 2.f * f.K.cx;
  for (auto& p : f.joints) p.x() = -p.x() + shift * p.z() / f.K.fx;
}

}  // namespace

train::Frame SynthSource::render(std::uint64_t i, SynthTruth* truth) const {
  const bool in_view = present(i);
  train::SynthSample a = sample_hand(i, 0);
  // Away: the hand far outside the view (only the background is rendered).
  if (!in_view) a.view.position.x() += 20.f * a.view.position.z();
  if (opts_.hands == 2) a.view.position.x() -= 0.25f * a.view.position.z();
  train::Frame f = gen_->render(a);
  if (opts_.left) mirror_frame(f);
  SynthTruth t;
  if (in_view) {
    t.hands = 1;
    t.joints[0] = f.joints;
    t.left[0] = opts_.left;
  }
  if (opts_.hands == 2) {
    train::SynthSample b = sample_hand(i, 1);
    if (!in_view) b.view.position.x() += 20.f * b.view.position.z();
    b.view.position.x() -= 0.25f * b.view.position.z();
    train::Frame g = gen2_->render(b);
    mirror_frame(g);
    const std::size_t n = f.depth.size();
    for (std::size_t p = 0; p < n; ++p) {
      const float dg = g.depth[p];
      if (!(dg > 0.f) || (f.depth[p] > 0.f && f.depth[p] <= dg)) continue;
      f.depth[p] = dg;
      if (p < f.labels.size() && p < g.labels.size()) f.labels[p] = g.labels[p];
      if (f.normals.size() == 3 * n && g.normals.size() == 3 * n)
        for (int c = 0; c < 3; ++c) f.normals[3 * p + c] = g.normals[3 * p + c];
    }
    if (in_view) {
      t.hands = 2;
      t.joints[1] = g.joints;
      t.left[1] = true;
    }
  }
  if (!in_view) f.joints = train::zero_joints();
  if (truth != nullptr) *truth = t;
  f.source = "synth seed " + std::to_string(opts_.seed) + " frame " + std::to_string(i);
  return f;
}

SourceStatus SynthSource::next(RawDepthFrame& frame, int timeout_ms) {
  if (!started_ || !gen_)
    return SourceStatus::make(SourceCode::kError, "synth: next() before start()");
  if (opts_.frames != 0 && next_index_ >= opts_.frames)
    return SourceStatus::make(SourceCode::kEnd, "synth: end of the sequence (" +
                                                    std::to_string(opts_.frames) + " frames)");
  std::uint64_t i = next_index_;
  if (opts_.realtime) {
    const auto now = Clock::now();
    const double elapsed = std::chrono::duration<double>(now - t0_).count();
    const auto due = static_cast<std::uint64_t>(std::floor(elapsed * opts_.fps));
    if (due > i) {
      // Behind: hand out the newest due frame, like a camera that overwrote the older ones.
      std::uint64_t newest = due;
      if (opts_.frames != 0) newest = std::min<std::uint64_t>(newest, opts_.frames - 1);
      stats_.drops += newest - i;
      i = newest;
    } else if (due < i) {
      const auto due_at =
          t0_ + std::chrono::duration_cast<Clock::duration>(
                    std::chrono::duration<double>(static_cast<double>(i) / opts_.fps));
      if (timeout_ms >= 0 && due_at > now + std::chrono::milliseconds(timeout_ms)) {
        std::this_thread::sleep_for(std::chrono::milliseconds(timeout_ms));
        ++stats_.timeouts;
        return SourceStatus::make(SourceCode::kTimeout,
                                  "synth: no frame within " + std::to_string(timeout_ms) + " ms");
      }
      std::this_thread::sleep_until(due_at);
    }
  }
  train::Frame f;
  SynthTruth truth;
  try {
    f = render(i, &truth);
  } catch (const std::exception& e) {
    ++stats_.errors;
    return SourceStatus::make(SourceCode::kError,
                              "synth: frame " + std::to_string(i) + ": " + e.what());
  }
  frame.shape(opts_.width, opts_.height);
  frame.unit_mm = opts_.unit_mm;
  frame.timestamp_us =
      static_cast<std::int64_t>(std::llround(static_cast<double>(i) * 1e6 / opts_.fps));
  frame.sequence = static_cast<std::uint32_t>(i);
  const float inv = 1.0f / opts_.unit_mm;
  const std::size_t n = frame.pixels();
  std::uint16_t* out = frame.storage.data();
  for (std::size_t p = 0; p < n; ++p) {
    const float d = f.depth[p];
    if (!(d > 0.0f)) {
      out[p] = 0;
      continue;
    }
    const float s = std::round(d * inv);
    out[p] = s >= 65535.0f ? std::uint16_t{65535} : static_cast<std::uint16_t>(std::max(1.0f, s));
  }
  last_joints_ = f.joints;
  last_truth_ = truth;
  last_index_ = i;
  next_index_ = i + 1;
  ++stats_.frames;
  return SourceStatus::Ok();
}

void register_synth_source() {
  register_source_factory(SourceKind::kSynth, [](const SourceSpec& spec) {
    return std::unique_ptr<DepthSource>(new SynthSource(synth_options_from_spec(spec)));
  });
}

}  // namespace palmtree::platform
