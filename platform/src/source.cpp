// Source specs, the source factory and the frame helpers (see source.h).
#include <palmtree/platform/replay_source.h>
#include <palmtree/platform/source.h>
#include <palmtree/platform/v4l2_source.h>

#include <array>
#include <charconv>
#include <cmath>
#include <cstdlib>
#include <map>
#include <mutex>

namespace palmtree::platform {

const char* to_string(SourceCode c) {
  switch (c) {
    case SourceCode::kOk:
      return "ok";
    case SourceCode::kTimeout:
      return "timeout";
    case SourceCode::kEnd:
      return "end";
    case SourceCode::kDisconnected:
      return "disconnected";
    case SourceCode::kError:
      return "error";
  }
  return "?";
}

const char* to_string(SourceKind k) {
  switch (k) {
    case SourceKind::kV4l2:
      return "v4l2";
    case SourceKind::kReplay:
      return "replay";
    case SourceKind::kSynth:
      return "synth";
    case SourceKind::kLibcamera:
      return "libcamera";
  }
  return "?";
}

SourceStatus DepthSource::reopen() {
  stop();
  close();
  SourceStatus s = open();
  if (!s.ok()) return s;
  return start();
}

bool to_millimetres(std::span<const std::uint16_t> raw, float unit_mm, std::span<float> out) {
  if (out.size() < raw.size()) return false;
  const std::size_t n = raw.size();
  for (std::size_t i = 0; i < n; ++i) out[i] = static_cast<float>(raw[i]) * unit_mm;
  return true;
}

// ---- Specs --------------------------------------------------------------------------------------

bool SourceSpec::has(const std::string& key) const {
  for (const auto& [k, v] : params)
    if (k == key) return true;
  return false;
}

std::string SourceSpec::get(const std::string& key, const std::string& fallback) const {
  for (const auto& [k, v] : params)
    if (k == key) return v;
  return fallback;
}

namespace {

[[noreturn]] void spec_error(const std::string& text, const std::string& why) {
  throw SourceError("source spec '" + text + "': " + why);
}

std::string known_keys_list(const std::vector<const char*>& keys) {
  std::string s;
  for (const char* k : keys) {
    if (!s.empty()) s += ", ";
    s += k;
  }
  return s;
}

}  // namespace

double SourceSpec::get_double(const std::string& key, double fallback, double lo, double hi) const {
  if (!has(key)) return fallback;
  const std::string v = get(key);
  double x = 0.0;
  const char* b = v.data();
  const char* e = v.data() + v.size();
  auto [p, ec] = std::from_chars(b, e, x);
  if (ec != std::errc() || p != e || !std::isfinite(x))
    spec_error(text, key + "=" + v + " is not a number");
  if (x < lo || x > hi)
    spec_error(text, key + "=" + v + " is out of range [" + std::to_string(lo) + ", " +
                         std::to_string(hi) + "]");
  return x;
}

int SourceSpec::get_int(const std::string& key, int fallback, int lo, int hi) const {
  if (!has(key)) return fallback;
  const std::string v = get(key);
  int x = 0;
  const char* b = v.data();
  const char* e = v.data() + v.size();
  auto [p, ec] = std::from_chars(b, e, x);
  if (ec != std::errc() || p != e) spec_error(text, key + "=" + v + " is not an integer");
  if (x < lo || x > hi)
    spec_error(text, key + "=" + v + " is out of range [" + std::to_string(lo) + ", " +
                         std::to_string(hi) + "]");
  return x;
}

bool SourceSpec::get_intrinsics(Intrinsics& K) const {
  const int n = int(has("fx")) + int(has("fy")) + int(has("cx")) + int(has("cy"));
  if (n == 0) return false;
  if (n != 4) spec_error(text, "give all of fx, fy, cx, cy or none of them");
  K.fx = static_cast<float>(get_double("fx", 0, 1e-3, 1e6));
  K.fy = static_cast<float>(get_double("fy", 0, 1e-3, 1e6));
  K.cx = static_cast<float>(get_double("cx", 0, -1e6, 1e6));
  K.cy = static_cast<float>(get_double("cy", 0, -1e6, 1e6));
  return true;
}

SourceSpec parse_source_spec(const std::string& text) {
  SourceSpec spec;
  spec.text = text;
  if (text.empty())
    spec_error(text, "empty (expected v4l2:DEVICE, replay:PATH, synth or libcamera:ID)");
  const std::size_t q = text.find('?');
  const std::string head = text.substr(0, q);
  const std::string query = q == std::string::npos ? std::string() : text.substr(q + 1);
  const std::size_t colon = head.find(':');
  const std::string kind = head.substr(0, colon);
  const bool has_target = colon != std::string::npos;
  spec.target = has_target ? head.substr(colon + 1) : std::string();

  if (kind == "v4l2") {
    spec.kind = SourceKind::kV4l2;
  } else if (kind == "replay") {
    spec.kind = SourceKind::kReplay;
  } else if (kind == "synth") {
    spec.kind = SourceKind::kSynth;
  } else if (kind == "libcamera") {
    spec.kind = SourceKind::kLibcamera;
  } else {
    spec_error(text, "unknown source kind '" + kind + "' (known: v4l2, replay, synth, libcamera)");
  }

  if (q != std::string::npos) {
    if (query.empty()) spec_error(text, "empty parameter list after '?'");
    std::size_t pos = 0;
    while (pos <= query.size()) {
      std::size_t amp = query.find('&', pos);
      if (amp == std::string::npos) amp = query.size();
      const std::string item = query.substr(pos, amp - pos);
      const std::size_t eq = item.find('=');
      if (item.empty()) spec_error(text, "empty parameter (stray '&')");
      if (eq == std::string::npos) spec_error(text, "parameter '" + item + "' has no '=value'");
      const std::string key = item.substr(0, eq);
      const std::string value = item.substr(eq + 1);
      if (key.empty()) spec_error(text, "parameter '" + item + "' has no name");
      if (value.empty()) spec_error(text, "parameter '" + key + "' has an empty value");
      if (spec.has(key)) spec_error(text, "parameter '" + key + "' given twice");
      spec.params.emplace_back(key, value);
      pos = amp + 1;
    }
  }

  // Per-kind validation for the kinds built here; synth and libcamera parameters belong to
  // their implementations.
  std::vector<const char*> keys;
  switch (spec.kind) {
    case SourceKind::kV4l2: {
      keys = {"unit", "width", "height", "fps", "format", "buffers", "fx", "fy", "cx", "cy"};
      if (spec.target.empty()) spec_error(text, "v4l2 needs a device path, e.g. v4l2:/dev/video0");
      if (spec.target[0] != '/')
        spec_error(text, "v4l2 device '" + spec.target + "' is not an absolute path (/dev/videoN)");
      break;
    }
    case SourceKind::kReplay:
      keys = {"speed", "loop", "unit", "fps", "fx", "fy", "cx", "cy"};
      if (spec.target.empty())
        spec_error(text, "replay needs a path: a .ptrec file, an MSRA folder or a PNG folder");
      break;
    case SourceKind::kSynth:
    case SourceKind::kLibcamera:
      break;
  }
  if (!keys.empty()) {
    for (const auto& [k, v] : spec.params) {
      bool known = false;
      for (const char* kk : keys) known = known || k == kk;
      if (!known)
        spec_error(text, std::string("unknown parameter '") + k + "' for " + to_string(spec.kind) +
                             " (known: " + known_keys_list(keys) + ")");
    }
  }
  Intrinsics K;
  if (spec.kind == SourceKind::kV4l2) {
    (void)spec.get_double("unit", 1.0, 1e-6, 1000.0);
    (void)spec.get_int("width", 0, 1, 16384);
    (void)spec.get_int("height", 0, 1, 16384);
    (void)spec.get_double("fps", 0.0, 0.01, 10000.0);
    (void)spec.get_int("buffers", 4, 2, 32);
    const std::string f = spec.get("format", "auto");
    if (f != "auto" && f != "z16" && f != "y16" && f != "grey")
      spec_error(text, "format=" + f + " (known: auto, z16, y16, grey)");
    (void)spec.get_intrinsics(K);
  } else if (spec.kind == SourceKind::kReplay) {
    const std::string s = spec.get("speed", "recorded");
    if (s != "recorded" && s != "fast" && s != "loop")
      spec_error(text, "speed=" + s + " (known: recorded, fast, loop)");
    const std::string l = spec.get("loop", "0");
    if (l != "0" && l != "1") spec_error(text, "loop=" + l + " (expected 0 or 1)");
    (void)spec.get_double("unit", 1.0, 1e-6, 1000.0);
    (void)spec.get_double("fps", 30.0, 0.01, 10000.0);
    (void)spec.get_intrinsics(K);
  }
  return spec;
}

// ---- Factory ------------------------------------------------------------------------------------

namespace {

std::mutex& factory_mutex() {
  static std::mutex m;
  return m;
}
std::map<SourceKind, SourceFactory>& factories() {
  static std::map<SourceKind, SourceFactory> f;
  return f;
}

}  // namespace

void register_source_factory(SourceKind kind, SourceFactory factory) {
  std::lock_guard<std::mutex> lock(factory_mutex());
  factories()[kind] = std::move(factory);
}

std::unique_ptr<DepthSource> make_source(const SourceSpec& spec) {
  {
    std::lock_guard<std::mutex> lock(factory_mutex());
    auto it = factories().find(spec.kind);
    if (it != factories().end() && it->second) return it->second(spec);
  }
  switch (spec.kind) {
    case SourceKind::kV4l2:
      return std::make_unique<V4l2Source>(v4l2_options_from_spec(spec));
    case SourceKind::kReplay:
      return std::make_unique<ReplaySource>(replay_options_from_spec(spec));
    case SourceKind::kSynth:
      throw SourceError("source spec '" + spec.text +
                        "': the synthetic live source (synth) is not built in this binary");
    case SourceKind::kLibcamera:
      throw SourceError("source spec '" + spec.text +
                        "': libcamera support is not built in this binary (use v4l2:/dev/videoN "
                        "for a UVC depth camera)");
  }
  throw SourceError("source spec '" + spec.text + "': unknown kind");
}

std::unique_ptr<DepthSource> make_source(const std::string& spec) {
  return make_source(parse_source_spec(spec));
}

}  // namespace palmtree::platform
