// Option parsing shared by the CLI's subcommands (command.h).
#include <palmtree/train/datasets.h>

#include <array>
#include <cmath>
#include <cstdio>
#include <sstream>
#include <stdexcept>

#include "command.h"

namespace palmtree::cli {

namespace {

// The comma-separated values of --intrinsics: fx,fy,cx,cy (finite, focal lengths > 0), then
// `with_size` ? width,height : nothing; `size_optional` also accepts the 4 values alone.
struct ParsedIntrinsics {
  std::array<float, 4> camera{};
  bool has_size = false;
  long wh[2] = {0, 0};
};

ParsedIntrinsics parse_values(const std::string& s, bool allow_size, bool require_size) {
  std::vector<std::string> parts;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) parts.push_back(item);
  if (!s.empty() && s.back() == ',') parts.push_back("");
  const char* want = require_size ? "fx,fy,cx,cy,width,height, e.g. 241.42,241.42,160,120,320,240"
                     : allow_size ? "fx,fy,cx,cy (the frame's size) or fx,fy,cx,cy,width,height"
                                  : "fx,fy,cx,cy, e.g. 475.066,475.066,315.945,245.287";
  auto bad = [&](const std::string& why) {
    return train::Error("--intrinsics '" + s + "': " + why + " (want " + want + ")");
  };
  const bool n4 = parts.size() == 4 && !require_size, n6 = parts.size() == 6 && allow_size;
  if (!n4 && !n6)
    throw bad(require_size ? "need 6 comma-separated values"
              : allow_size ? "need 4 or 6 comma-separated values"
                           : "need 4 comma-separated values");
  ParsedIntrinsics r;
  float* v = r.camera.data();
  long* wh = r.wh;
  try {
    for (int i = 0; i < 4; ++i) {
      std::size_t used = 0;
      v[i] = std::stof(parts[i], &used);
      if (used != parts[i].size() || !std::isfinite(v[i]))
        throw bad("'" + parts[i] + "' is not a finite number");
    }
    for (int i = 0; n6 && i < 2; ++i) {
      std::size_t used = 0;
      wh[i] = std::stol(parts[4 + i], &used);
      if (used != parts[4 + i].size()) throw bad("'" + parts[4 + i] + "' is not an integer");
    }
  } catch (const std::logic_error&) {
    throw bad("not a number");
  }
  if (!(v[0] > 0.0f) || !(v[1] > 0.0f)) throw bad("fx and fy must be > 0");
  if (n6 &&
      (wh[0] < 8 || wh[1] < 8 || wh[0] > train::kMaxImageSide || wh[1] > train::kMaxImageSide))
    throw bad("width and height must be 8.." + std::to_string(train::kMaxImageSide));
  r.has_size = n6;
  return r;
}

}  // namespace

Intrinsics parse_intrinsics(const std::string& s) {
  const ParsedIntrinsics p = parse_values(s, true, true);
  return train::camera_intrinsics(p.camera, static_cast<int>(p.wh[0]), static_cast<int>(p.wh[1]));
}

std::array<float, 4> parse_camera(const std::string& s) {
  return parse_values(s, false, false).camera;
}

void apply_intrinsics(const std::string& s, train::LoadOptions& lo) {
  if (s.empty()) return;
  const ParsedIntrinsics p = parse_values(s, true, false);
  if (p.has_size)
    lo.K = train::camera_intrinsics(p.camera, static_cast<int>(p.wh[0]), static_cast<int>(p.wh[1]));
  else
    lo.camera = p.camera;
}

void warn_assumed_camera(const char* command, const train::LoadedFrame& lf) {
  if (!lf.camera_assumed) return;
  const Intrinsics& K = lf.frame.K;
  std::fprintf(stderr,
               "palmtree %s: warning: %s: no --intrinsics; assuming the MSRA camera scaled to the "
               "%dx%d frame (f %.2f, c (%.1f, %.1f))\n",
               command, lf.frame.source.c_str(), K.width, K.height, static_cast<double>(K.fx),
               static_cast<double>(K.cx), static_cast<double>(K.cy));
}

void apply_depth_unit(float unit_mm, train::LoadOptions& lo) {
  if (unit_mm == 0.f) return;
  if (!(unit_mm > 0.f)) throw train::Error("--unit must be > 0 mm");
  lo.unit_mm = unit_mm;
}

}  // namespace palmtree::cli
