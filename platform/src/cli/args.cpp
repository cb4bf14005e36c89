// Option parsing shared by the CLI's subcommands (command.h).
#include <palmtree/train/datasets.h>

#include <cmath>
#include <sstream>
#include <stdexcept>

#include "command.h"

namespace palmtree::cli {

Intrinsics parse_intrinsics(const std::string& s) {
  Intrinsics K;
  std::vector<std::string> parts;
  std::stringstream ss(s);
  std::string item;
  while (std::getline(ss, item, ',')) parts.push_back(item);
  auto bad = [&](const std::string& why) {
    return train::Error("--intrinsics '" + s + "': " + why +
                        " (want fx,fy,cx,cy,width,height, e.g. 241.42,241.42,160,120,320,240)");
  };
  if (parts.size() != 6) throw bad("need 6 comma-separated values");
  float v[4];
  long wh[2];
  try {
    for (int i = 0; i < 4; ++i) {
      std::size_t used = 0;
      v[i] = std::stof(parts[i], &used);
      if (used != parts[i].size() || !std::isfinite(v[i]))
        throw bad("'" + parts[i] + "' is not a finite number");
    }
    for (int i = 0; i < 2; ++i) {
      std::size_t used = 0;
      wh[i] = std::stol(parts[4 + i], &used);
      if (used != parts[4 + i].size()) throw bad("'" + parts[4 + i] + "' is not an integer");
    }
  } catch (const std::logic_error&) {
    throw bad("not a number");
  }
  if (!(v[0] > 0.0f) || !(v[1] > 0.0f)) throw bad("fx and fy must be > 0");
  if (wh[0] < 8 || wh[1] < 8 || wh[0] > train::kMaxImageSide || wh[1] > train::kMaxImageSide)
    throw bad("width and height must be 8.." + std::to_string(train::kMaxImageSide));
  K.fx = v[0];
  K.fy = v[1];
  K.cx = v[2];
  K.cy = v[3];
  K.width = static_cast<int>(wh[0]);
  K.height = static_cast<int>(wh[1]);
  return K;
}

void apply_depth_unit(float unit_mm, train::LoadOptions& lo) {
  if (unit_mm == 0.f) return;
  if (!(unit_mm > 0.f)) throw train::Error("--unit must be > 0 mm");
  lo.unit_mm = unit_mm;
}

}  // namespace palmtree::cli
