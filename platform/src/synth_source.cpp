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
                                      "unit",    "fx",    "fy",    "cx",     "cy"};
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
}

std::string SynthSource::description() const {
  std::string d = "synth seed " + std::to_string(opts_.seed) + " " + std::to_string(opts_.width) +
                  "x" + std::to_string(opts_.height);
  char buf[64];
  std::snprintf(buf, sizeof buf, " @%g fps%s", opts_.fps, opts_.realtime ? "" : " (fast)");
  d += buf;
  if (opts_.clutter) d += ", clutter";
  if (!opts_.noise) d += ", no noise";
  return d;
}

train::SynthSample SynthSource::keyframe(std::uint64_t k) const {
  train::SynthSample s = k == 0 ? first_ : gen_->sample(k);
  s.shape = first_.shape;
  s.clutter = first_.clutter;
  s.sensor = first_.sensor;
  return s;
}

train::SynthSample SynthSource::sample(std::uint64_t i) const {
  if (!gen_) throw SourceError("synth: sample() before open()");
  const std::uint64_t k = i / per_key_;
  const float u = static_cast<float>(i % per_key_) / static_cast<float>(per_key_);
  const float t = u * u * (3.0f - 2.0f * u);  // smoothstep: zero velocity at the keyframes
  return train::SynthGenerator::blend(keyframe(k), keyframe(k + 1), t, mix(opts_.seed, i));
}

train::Frame SynthSource::render(std::uint64_t i) const {
  train::Frame f = gen_->render(sample(i));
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
  try {
    f = render(i);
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
