// One frame from any supported file, with format auto-detection (used by --input FRAME).
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>

#include <filesystem>
#include <nlohmann/json.hpp>

#include "ds_util.h"

namespace palmtree::train {
namespace fs = std::filesystem;

namespace {

bool ends_with(const std::string& s, const std::string& suf) {
  return s.size() >= suf.size() && s.compare(s.size() - suf.size(), suf.size(), suf) == 0;
}

std::string lower(std::string s) {
  for (char& c : s)
    if (c >= 'A' && c <= 'Z') c = static_cast<char>(c - 'A' + 'a');
  return s;
}

// Digits of a string, if it is all digits (and not absurdly long).
std::optional<std::size_t> parse_number(const std::string& s) {
  if (s.empty() || s.size() > 12) return std::nullopt;
  std::size_t n = 0;
  for (char c : s) {
    if (c < '0' || c > '9') return std::nullopt;
    n = 10 * n + static_cast<std::size_t>(c - '0');
  }
  return n;
}

Intrinsics default_png_K(int w, int h) {
  const float f = 241.42f * static_cast<float>(w) / 320.0f;
  return Intrinsics{f, f, 0.5f * static_cast<float>(w), 0.5f * static_cast<float>(h), w, h};
}

LoadedFrame load_msra(const std::string& path, const LoadOptions& opts) {
  const fs::path p(path);
  const std::string dir = p.has_parent_path() ? p.parent_path().string() : std::string(".");
  Intrinsics K = Intrinsics::msra();
  if (opts.K)
    K = *opts.K;
  else if (auto k = ds::read_msra_intrinsics(dir))
    K = *k;
  LoadedFrame out;
  out.format = Format::kMsra;
  out.frame = read_msra_depth(path, K);
  const std::string name = p.filename().string();
  std::optional<std::size_t> number;
  if (ends_with(name, "_depth.bin")) number = parse_number(name.substr(0, name.size() - 10));
  if (!number) return out;
  ds::read_msra_extras(out.frame, dir, *number);
  const std::string jp = dir + "/joint.txt";
  std::error_code ec;
  if (opts.joints && fs::exists(jp, ec)) {
    JointFileIssues issues;
    const auto joints = read_msra_joints(jp, &issues);
    if (*number >= joints.size())
      throw Error(jp + ": has " + std::to_string(joints.size()) + " frames, none for " + name);
    for (std::size_t b : issues.bad)
      if (b == *number)
        throw Error(jp + ": the line of frame " + std::to_string(*number) + " is bad (" +
                    issues.first_error + ")");
    out.frame.has_joints = true;
    out.frame.joints = joints[*number];
  }
  return out;
}

// Frame number N of an NYU file name depth_<k>_<N>.png.
std::optional<std::size_t> nyu_number(const std::string& name) {
  if (name.rfind("depth_", 0) != 0 || !ends_with(lower(name), ".png")) return std::nullopt;
  const std::string stem = name.substr(0, name.size() - 4);
  const std::size_t us = stem.rfind('_');
  if (us == std::string::npos || us < 6) return std::nullopt;
  return parse_number(stem.substr(us + 1));
}

std::optional<Keypoints> nyu_labels_for(const std::string& path, const Intrinsics& K,
                                        const std::string& labels_path) {
  const fs::path p(path);
  const auto number = nyu_number(p.filename().string());
  std::string lp = labels_path;
  if (lp.empty()) {
    if (!number) return std::nullopt;
    const std::string digits = p.filename().string().substr(
        p.filename().string().rfind('_') + 1,
        p.filename().string().size() - 4 - (p.filename().string().rfind('_') + 1));
    for (const char* split : {"test", "train"}) {
      const fs::path cand =
          p.parent_path() / ("gt_" + std::string(split) + "_frame" + digits + "_uvd_14joints.txt");
      std::error_code ec;
      if (fs::exists(cand, ec)) {
        lp = cand.string();
        break;
      }
    }
    if (lp.empty()) return std::nullopt;
    const auto labels = read_nyu_labels(lp, false, nullptr, K);
    if (labels.size() != 1)
      throw Error(lp + ": expected one line of labels for " + path + ", found " +
                  std::to_string(labels.size()));
    return nyu_keypoints(labels[0]);
  }
  const auto labels = read_nyu_labels(lp, false, nullptr, K);
  if (labels.size() == 1) return nyu_keypoints(labels[0]);
  // One line per frame: NYU frame numbers start at 1.
  if (!number || *number == 0 || *number > labels.size())
    throw Error(lp + ": " + std::to_string(labels.size()) + " label lines; cannot tell which is " +
                p.filename().string() + "'s");
  return nyu_keypoints(labels[*number - 1]);
}

std::optional<Keypoints> icvl_labels_for(const std::string& path, const Intrinsics& K,
                                         const std::string& labels_path) {
  if (labels_path.empty()) return std::nullopt;
  const auto labels = read_icvl_labels(labels_path, false, nullptr, K);
  const std::string gp = fs::path(path).generic_string();
  for (const auto& l : labels)
    if (gp == l.name || ends_with(gp, "/" + l.name)) return icvl_keypoints(l);
  if (labels.size() == 1) return icvl_keypoints(labels[0]);
  throw Error(labels_path + ": no label line for " + path);
}

}  // namespace

Format parse_format(const std::string& s) {
  const std::string l = lower(s);
  if (l == "auto") return Format::kAuto;
  if (l == "msra") return Format::kMsra;
  if (l == "icvl") return Format::kIcvl;
  if (l == "nyu") return Format::kNyu;
  if (l == "png") return Format::kPng;
  throw Error("unknown frame format '" + s + "' (expected auto, msra, icvl, nyu or png)");
}

const char* format_name(Format f) {
  switch (f) {
    case Format::kAuto:
      return "auto";
    case Format::kMsra:
      return "msra";
    case Format::kIcvl:
      return "icvl";
    case Format::kNyu:
      return "nyu";
    case Format::kPng:
      return "png";
  }
  return "?";
}

Intrinsics camera_intrinsics(const std::array<float, 4>& c, int width, int height) {
  return Intrinsics{c[0], c[1], c[2], c[3], width, height};
}

LoadedFrame load_frame_labelled(const std::string& path, Format fmt, const LoadOptions& in) {
  if (in.K) ds::check_intrinsics(*in.K, path);
  LoadOptions opts = in;
  std::error_code ec;
  if (!fs::exists(path, ec)) throw Error(path + ": no such file");
  if (fmt == Format::kAuto && ends_with(lower(path), ".bin")) fmt = Format::kMsra;
  if (fmt == Format::kMsra) {
    if (!opts.labels_path.empty())
      throw Error(path + ": --labels is for ICVL and NYU frames (MSRA joints come from joint.txt)");
    if (opts.camera && !opts.K) {
      // The image size from the depth file's header (read_msra_depth validates the rest).
      auto f = ds::open_read(path);
      if (ds::file_size(f.get(), path) < 8) throw Error(path + ": truncated header");
      unsigned char b[8];
      ds::read_exact(f.get(), b, 8, path);
      opts.K = camera_intrinsics(*opts.camera, ds::le_i32(b), ds::le_i32(b + 4));
      ds::check_intrinsics(*opts.K, path);
    }
    return load_msra(path, opts);
  }
  const PngImage img = read_png(path);
  if (opts.camera && !opts.K) {
    opts.K = camera_intrinsics(*opts.camera, img.width, img.height);
    ds::check_intrinsics(*opts.K, path);
  }
  if (fmt == Format::kAuto) {
    if (img.bit_depth == 8 && img.channels >= 3)
      fmt = Format::kNyu;
    else if (img.bit_depth == 16 && img.channels == 1)
      fmt = (img.width == 320 && img.height == 240 && !opts.K && !opts.unit_mm) ? Format::kIcvl
                                                                                : Format::kPng;
    else
      throw Error(path + ": cannot tell the format of a " + std::to_string(img.bit_depth) +
                  "-bit PNG with " + std::to_string(img.channels) +
                  " channel(s) (expected 8-bit RGB NYU or 16-bit grey depth)");
  }
  LoadedFrame out;
  out.format = fmt;
  if (fmt == Format::kNyu) {
    const Intrinsics K = opts.K.value_or(Intrinsics::nyu());
    out.frame = ds::frame_from_nyu_rgb(img, path, K);
    out.keypoints = nyu_labels_for(path, K, opts.labels_path);
  } else if (fmt == Format::kIcvl) {
    const Intrinsics K = opts.K.value_or(Intrinsics::icvl());
    out.frame = ds::frame_from_gray16(img, path, K, opts.unit_mm.value_or(1.0f), "an ICVL frame");
    out.keypoints = icvl_labels_for(path, K, opts.labels_path);
  } else {
    if (!opts.labels_path.empty())
      throw Error(path + ": labels are read for ICVL and NYU frames only");
    out.camera_assumed = !opts.K;
    const Intrinsics K = opts.K.value_or(default_png_K(img.width, img.height));
    out.frame = ds::frame_from_gray16(img, path, K, opts.unit_mm.value_or(1.0f), "a depth PNG");
  }
  return out;
}

Joints read_joints_file(const std::string& path) {
  const auto lines = ds::read_lines(path, 16 << 20);
  std::string text;
  for (const auto& l : lines) text += l + "\n";
  const std::size_t b = text.find_first_not_of(" \t\r\n");
  if (b == std::string::npos) throw Error(path + ": empty joints file");
  Joints j{};
  if (text[b] == '{') {
    nlohmann::json doc;
    try {
      doc = nlohmann::json::parse(text);
    } catch (const std::exception& e) {
      throw Error(path + ": invalid JSON (" + e.what() + ")");
    }
    if (!doc.is_object() || !doc.contains("joints") || !doc["joints"].is_array())
      throw Error(path + ": expected a JSON object with a \"joints\" array");
    const auto& a = doc["joints"];
    if (a.size() != kNumJoints)
      throw Error(path + ": \"joints\" has " + std::to_string(a.size()) + " entries, expected 21");
    for (int k = 0; k < kNumJoints; ++k) {
      const auto& p = a[static_cast<std::size_t>(k)];
      if (!p.is_array() || p.size() != 3)
        throw Error(path + ": joints[" + std::to_string(k) + "] is not [x, y, z]");
      for (int c = 0; c < 3; ++c) {
        const auto& x = p[static_cast<std::size_t>(c)];
        if (!x.is_number() || !std::isfinite(x.get<double>()))
          throw Error(path + ": joints[" + std::to_string(k) + "][" + std::to_string(c) +
                      "] is not a finite number");
        j[k][c] = x.get<float>();
      }
    }
    return j;
  }
  for (char& c : text)
    if (c == ',') c = ' ';
  std::vector<float> v;
  std::string what;
  if (!ds::parse_floats(text.c_str(), v, &what)) throw Error(path + ": " + what);
  if (v.size() != 3 * kNumJoints)
    throw Error(path + ": expected 63 numbers (21 joints x y z), got " + std::to_string(v.size()));
  for (int k = 0; k < kNumJoints; ++k) j[k] = Eigen::Vector3f(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
  return j;
}

Frame load_frame(const std::string& path, Format fmt, const LoadOptions& opts) {
  return load_frame_labelled(path, fmt, opts).frame;
}

}  // namespace palmtree::train
