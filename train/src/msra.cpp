// MSRA-15 reader and writer (DESIGN.md "File formats", docs/datasets.md).
#include <palmtree/train/datasets.h>
#include <palmtree/train/hand_model.h>

#include <algorithm>
#include <cinttypes>
#include <filesystem>
#include <limits>

#include "ds_util.h"

namespace palmtree::train {
namespace fs = std::filesystem;

namespace {

constexpr long long kMaxJointFileBytes = 512ll << 20;  // ~600k frames of 63 numbers

struct MsraHeader {
  int width, height, left, top, right, bottom;
  std::size_t box() const {
    return static_cast<std::size_t>(right - left) * static_cast<std::size_t>(bottom - top);
  }
};

std::string box_str(const MsraHeader& h) {
  // Appended piece by piece: GCC 12's -Wrestrict misfires on "[" + std::string&& here.
  std::string s("[");
  s += std::to_string(h.left);
  s += ",";
  s += std::to_string(h.right);
  s += ") x [";
  s += std::to_string(h.top);
  s += ",";
  s += std::to_string(h.bottom);
  s += ")";
  return s;
}

// Reads and validates the header of an open depth file against its size and K.
MsraHeader read_header(std::FILE* f, const std::string& path, const Intrinsics& K) {
  const long long size = ds::file_size(f, path);
  if (size < 24)
    throw Error(path + ": truncated header (" + std::to_string(size) + " bytes, need 24)");
  unsigned char b[24];
  ds::read_exact(f, b, 24, path);
  MsraHeader h{ds::le_i32(b),      ds::le_i32(b + 4),  ds::le_i32(b + 8),
               ds::le_i32(b + 12), ds::le_i32(b + 16), ds::le_i32(b + 20)};
  if (h.width <= 0 || h.height <= 0 || h.width > kMaxImageSide || h.height > kMaxImageSide)
    throw Error(path + ": bad image size in header (" + std::to_string(h.width) + "x" +
                std::to_string(h.height) + ", limit " + std::to_string(kMaxImageSide) + ")");
  if (h.right < h.left || h.bottom < h.top)
    throw Error(path + ": inverted bounding box " + box_str(h));
  if (h.left < 0 || h.top < 0 || h.right > h.width || h.bottom > h.height)
    throw Error(path + ": bounding box " + box_str(h) + " outside the " + std::to_string(h.width) +
                "x" + std::to_string(h.height) + " image");
  const long long want = 24 + 4 * static_cast<long long>(h.box());
  if (size < want)
    throw Error(path + ": truncated (" + std::to_string(size) + " bytes, the box " + box_str(h) +
                " needs " + std::to_string(want) + ")");
  if (size > want)
    throw Error(path + ": " + std::to_string(size - want) +
                " unexpected trailing bytes after the " + box_str(h) + " box");
  if (h.width != K.width || h.height != K.height)
    throw Error(path + ": image is " + std::to_string(h.width) + "x" + std::to_string(h.height) +
                " but the intrinsics are for " + std::to_string(K.width) + "x" +
                std::to_string(K.height));
  return h;
}

std::string fmt_joint_line(const Joints& j) {
  std::string s;
  char buf[80];  // one value: %.6f of any float fits in 48 characters
  for (int k = 0; k < kNumJoints; ++k) {
    // File convention: y up, z negative.
    const float v[3] = {j[k].x(), -j[k].y(), -j[k].z()};
    for (int c = 0; c < 3; ++c) {
      std::snprintf(buf, sizeof buf, "%s%.6f", (k || c) ? " " : "", static_cast<double>(v[c]));
      s += buf;
    }
  }
  s += '\n';
  return s;
}

}  // namespace

namespace ds {
void read_msra_extras(Frame& fr, const std::string& dir, std::size_t number) {
  const std::size_t n = static_cast<std::size_t>(fr.K.width) * fr.K.height;
  const std::string np = msra_frame_path(dir, number, "normals");
  std::error_code ec;
  if (fs::exists(np, ec)) {
    auto f = ds::open_read(np);
    const long long size = ds::file_size(f.get(), np);
    if (size != static_cast<long long>(n * 12))
      throw Error(np + ": " + std::to_string(size) + " bytes, expected " + std::to_string(n * 12) +
                  " (float32 " + std::to_string(fr.K.height) + "x" + std::to_string(fr.K.width) +
                  "x3)");
    fr.normals.resize(n * 3);
    ds::read_le_f32s(f.get(), fr.normals.data(), n * 3, np);
    const std::size_t i = ds::first_bad_f32(fr.normals.data(), n * 3, false);
    if (i < n * 3) {
      fr.normals.clear();
      throw Error(np + ": non-finite normal at pixel (" + std::to_string((i / 3) % fr.K.width) +
                  "," + std::to_string((i / 3) / fr.K.width) + ")");
    }
  }
  const std::string lp = msra_frame_path(dir, number, "labels");
  if (fs::exists(lp, ec)) {
    auto f = ds::open_read(lp);
    const long long size = ds::file_size(f.get(), lp);
    if (size != static_cast<long long>(n))
      throw Error(lp + ": " + std::to_string(size) + " bytes, expected " + std::to_string(n) +
                  " (uint8 " + std::to_string(fr.K.height) + "x" + std::to_string(fr.K.width) +
                  ")");
    fr.labels.resize(n);
    ds::read_exact(f.get(), fr.labels.data(), n, lp);
  }
}

std::optional<Intrinsics> read_msra_intrinsics(const std::string& dir) {
  const std::string p = dir + "/intrinsics.txt";
  std::error_code ec;
  if (!fs::exists(p, ec)) return std::nullopt;
  const auto lines = ds::read_lines(p, 4096);
  std::vector<float> v, all;
  std::string what;
  for (std::size_t i = 0; i < lines.size(); ++i) {
    if (!ds::parse_floats(lines[i].c_str(), v, &what))
      throw Error(p + ": line " + std::to_string(i + 1) + ": " + what);
    all.insert(all.end(), v.begin(), v.end());
  }
  if (all.size() != 6)
    throw Error(p + ": expected 6 values (fx fy cx cy width height), got " +
                std::to_string(all.size()));
  Intrinsics K{all[0], all[1], all[2], all[3], static_cast<int>(all[4]), static_cast<int>(all[5])};
  if (static_cast<float>(K.width) != all[4] || static_cast<float>(K.height) != all[5])
    throw Error(p + ": width and height must be integers");
  ds::check_intrinsics(K, p);
  return K;
}

}  // namespace ds

std::string msra_frame_path(const std::string& dir, std::size_t number, const char* kind) {
  char buf[48];
  std::snprintf(buf, sizeof buf, "/%06zu_%s.bin", number, kind);
  return dir + buf;
}

Frame read_msra_depth(const std::string& path, const Intrinsics& K) {
  ds::check_intrinsics(K, path);
  auto f = ds::open_read(path);
  const MsraHeader h = read_header(f.get(), path, K);
  const std::size_t bw = static_cast<std::size_t>(h.right - h.left);
  Frame fr;
  fr.resize(K);
  fr.source = path;
  // The box's rows straight into the frame, each then checked.
  for (int v = h.top; v < h.bottom; ++v) {
    float* row = fr.depth.data() + static_cast<std::size_t>(v) * K.width + h.left;
    ds::read_le_f32s(f.get(), row, bw, path);
    const std::size_t k = ds::first_bad_f32(row, bw, true);
    if (k < bw) {
      const float d = row[k];
      throw Error(path + ": " + (std::isfinite(d) ? "negative" : "non-finite") +
                  " depth at pixel (" + std::to_string(h.left + static_cast<int>(k)) + "," +
                  std::to_string(v) + ")");
    }
  }
  return fr;
}

std::vector<Joints> read_msra_joints(const std::string& path, JointFileIssues* issues) {
  const auto lines = ds::read_lines(path, kMaxJointFileBytes);
  std::size_t first = 0;
  while (first < lines.size() && ds::is_blank(lines[first])) ++first;
  if (first == lines.size()) throw Error(path + ": empty file (expected the frame count)");
  std::vector<float> v;
  std::string what;
  if (!ds::parse_floats(lines[first].c_str(), v, &what) || v.size() != 1 || v[0] < 0 ||
      v[0] > 1e9f || v[0] != static_cast<float>(static_cast<long long>(v[0])))
    throw Error(path + ": line " + std::to_string(first + 1) +
                ": expected the frame count (one non-negative integer)");
  const std::size_t count = static_cast<std::size_t>(v[0]);
  // Count the remaining non-blank lines before allocating anything sized by `count`.
  std::vector<std::size_t> rows;
  for (std::size_t i = first + 1; i < lines.size(); ++i)
    if (!ds::is_blank(lines[i])) rows.push_back(i);
  if (rows.size() < count && !issues)
    throw Error(path + ": the count says " + std::to_string(count) + " frames but only " +
                std::to_string(rows.size()) + " joint lines follow");
  if (rows.size() > count && !issues)
    throw Error(path + ": the count says " + std::to_string(count) + " frames but " +
                std::to_string(rows.size()) + " joint lines follow");
  if (issues) {
    *issues = JointFileIssues{};
    issues->missing = count > rows.size() ? count - rows.size() : 0;
    issues->extra = rows.size() > count ? rows.size() - count : 0;
  }
  std::vector<Joints> out(std::min(count, rows.size()));
  for (std::size_t f = 0; f < out.size(); ++f) {
    const std::size_t ln = rows[f];
    bool ok = ds::parse_floats(lines[ln].c_str(), v, &what);
    if (ok && v.size() != 3 * kNumJoints) {
      what = "expected " + std::to_string(3 * kNumJoints) + " values (21 joints x 3), got " +
             std::to_string(v.size());
      ok = false;
    }
    if (!ok) {
      if (!issues)
        throw Error(path + ": line " + std::to_string(ln + 1) + " (frame " + std::to_string(f) +
                    "): " + what);
      issues->bad.push_back(f);
      if (issues->first_error.empty())
        issues->first_error = path + ": line " + std::to_string(ln + 1) + ": " + what;
      out[f] = Joints{};
      continue;
    }
    for (int k = 0; k < kNumJoints; ++k)
      out[f][k] = Eigen::Vector3f(v[3 * k], -v[3 * k + 1], -v[3 * k + 2]);
  }
  return out;
}

// ---- MsraWriter -------------------------------------------------------------------------------

MsraWriter::MsraWriter(std::string dir) : dir_(std::move(dir)) {
  std::error_code ec;
  fs::create_directories(dir_, ec);
  if (!fs::is_directory(dir_, ec)) throw Error(dir_ + ": cannot create directory");
}

MsraWriter::~MsraWriter() {
  try {
    finish();
  } catch (...) {
    // A destructor must not throw; call finish() explicitly to see errors.
  }
}

void MsraWriter::add(const Frame& fr) {
  const std::size_t number = joints_.size();
  const std::string dp = msra_frame_path(dir_, number, "depth");
  const std::string what = dp + " (frame " + std::to_string(number) +
                           (fr.source.empty() ? "" : ", from " + fr.source) + ")";
  if (finished_) throw Error(what + ": MsraWriter::add after finish()");
  if (!fr.has_joints) throw Error(what + ": frame has no joints (MSRA needs joint.txt lines)");
  ds::check_intrinsics(fr.K, what);
  if (K_ && !(*K_ == fr.K)) throw Error(what + ": intrinsics differ from the folder's first frame");
  const int W = fr.K.width, H = fr.K.height;
  const std::size_t n = static_cast<std::size_t>(W) * H;
  if (fr.depth.size() != n)
    throw Error(what + ": depth has " + std::to_string(fr.depth.size()) + " values, expected " +
                std::to_string(n));
  for (int k = 0; k < kNumJoints; ++k) {
    if (!fr.joints[k].allFinite())
      throw Error(what + ": joint " + std::to_string(k) + " is not finite");
    if (fr.joints[k].cwiseAbs().maxCoeff() > 1.0e6f)
      throw Error(what + ": joint " + std::to_string(k) +
                  " is more than 1 km from the camera (uninitialised joints?)");
  }
  int l = W, t = H, r = 0, b = 0;
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u) {
      const float d = fr.depth[static_cast<std::size_t>(v) * W + u];
      if (!std::isfinite(d) || d < 0.0f)
        throw Error(what + ": bad depth at pixel (" + std::to_string(u) + "," + std::to_string(v) +
                    ")");
      if (d != 0.0f) {
        l = std::min(l, u);
        r = std::max(r, u + 1);
        t = std::min(t, v);
        b = std::max(b, v + 1);
      }
    }
  if (r == 0) l = t = r = b = 0;  // all zero: an empty box
  const std::size_t bw = static_cast<std::size_t>(r - l);
  std::vector<unsigned char> buf(24 + 4 * bw * static_cast<std::size_t>(b - t));
  const int hdr[6] = {W, H, l, t, r, b};
  for (int i = 0; i < 6; ++i)
    ds::put_le_u32(buf.data() + 4 * i, static_cast<std::uint32_t>(hdr[i]));
  for (int v = t; v < b; ++v)
    for (int u = l; u < r; ++u)
      ds::put_le_f32(buf.data() + 24 + 4 * ((v - t) * bw + (u - l)),
                     fr.depth[static_cast<std::size_t>(v) * W + u]);

  const std::string np = msra_frame_path(dir_, number, "normals");
  const std::string lp = msra_frame_path(dir_, number, "labels");
  if (!fr.normals.empty() && fr.normals.size() != 3 * n)
    throw Error(what + ": normals have " + std::to_string(fr.normals.size()) +
                " values, expected " + std::to_string(3 * n));
  if (!fr.labels.empty() && fr.labels.size() != n)
    throw Error(what + ": labels have " + std::to_string(fr.labels.size()) + " values, expected " +
                std::to_string(n));
  ds::write_file(dp, buf.data(), buf.size());
  std::error_code ec;
  if (!fr.normals.empty()) {
    std::vector<unsigned char> nb(12 * n);
    for (std::size_t i = 0; i < 3 * n; ++i) ds::put_le_f32(nb.data() + 4 * i, fr.normals[i]);
    ds::write_file(np, nb.data(), nb.size());
  } else {
    fs::remove(np, ec);  // no stale extras from an earlier run
  }
  if (!fr.labels.empty())
    ds::write_file(lp, fr.labels.data(), n);
  else
    fs::remove(lp, ec);
  K_ = fr.K;
  joints_.push_back(fr.joints);
}

void MsraWriter::finish() {
  if (finished_) return;
  std::string s = std::to_string(joints_.size()) + "\n";
  for (const Joints& j : joints_) s += fmt_joint_line(j);
  ds::write_file(dir_ + "/joint.txt", s.data(), s.size());
  const std::string ip = dir_ + "/intrinsics.txt";
  std::error_code ec;
  if (K_ && !(*K_ == Intrinsics::msra())) {
    char buf[160];
    const int len =
        std::snprintf(buf, sizeof buf, "%.9g %.9g %.9g %.9g %d %d\n", static_cast<double>(K_->fx),
                      static_cast<double>(K_->fy), static_cast<double>(K_->cx),
                      static_cast<double>(K_->cy), K_->width, K_->height);
    ds::write_file(ip, buf, static_cast<std::size_t>(len));
  } else {
    fs::remove(ip, ec);
  }
  finished_ = true;
}

// ---- MsraFolder -------------------------------------------------------------------------------

MsraFolder::MsraFolder(std::string dir, ReadOptions opts) : dir_(std::move(dir)), opts_(opts) {
  while (dir_.size() > 1 && dir_.back() == '/') dir_.pop_back();
  std::error_code ec;
  if (!fs::is_directory(dir_, ec)) throw Error(dir_ + ": not a directory");
  if (auto K = ds::read_msra_intrinsics(dir_)) opts_.K = *K;
  ds::check_intrinsics(opts_.K, dir_);
  JointFileIssues issues;
  joints_ = read_msra_joints(dir_ + "/joint.txt", opts_.skip_bad ? &issues : nullptr);
  const std::vector<std::size_t>& bad = issues.bad;
  skipped_open_ = issues.missing;
  std::vector<Joints> kept;
  kept.reserve(joints_.size());
  std::size_t bi = 0;
  for (std::size_t i = 0; i < joints_.size(); ++i) {
    if (bi < bad.size() && bad[bi] == i) {
      while (bi < bad.size() && bad[bi] == i) ++bi;
      ++skipped_open_;
      continue;
    }
    const std::string p = msra_frame_path(dir_, i, "depth");
    try {
      auto f = ds::open_read(p);
      read_header(f.get(), p, opts_.K);
    } catch (const Error&) {
      if (!opts_.skip_bad) throw;
      ++skipped_open_;
      continue;
    }
    kept.push_back(joints_[i]);
    numbers_.push_back(i);
  }
  joints_ = std::move(kept);
}

MsraFolder::MsraFolder(const MsraFolder& o)
    : dir_(o.dir_),
      opts_(o.opts_),
      joints_(o.joints_),
      numbers_(o.numbers_),
      skipped_open_(o.skipped_open_),
      skipped_load_(o.skipped_load_.load()) {}

MsraFolder& MsraFolder::operator=(const MsraFolder& o) {
  if (this != &o) {
    dir_ = o.dir_;
    opts_ = o.opts_;
    joints_ = o.joints_;
    numbers_ = o.numbers_;
    skipped_open_ = o.skipped_open_;
    skipped_load_ = o.skipped_load_.load();
  }
  return *this;
}

std::size_t MsraFolder::size() const { return joints_.size(); }

std::size_t MsraFolder::frame_number(std::size_t i) const {
  if (i >= numbers_.size())
    throw Error(dir_ + ": frame " + std::to_string(i) + " out of range (" +
                std::to_string(numbers_.size()) + " frames)");
  return numbers_[i];
}

Frame MsraFolder::load(std::size_t i) const {
  const std::size_t number = frame_number(i);
  Frame fr = read_msra_depth(msra_frame_path(dir_, number, "depth"), opts_.K);
  fr.has_joints = true;
  fr.joints = joints_[i];
  ds::read_msra_extras(fr, dir_, number);
  {
    // The folder's name (P<k>/<gesture>/ in the MSRA release).
    std::filesystem::path d(dir_);
    if (d.filename().empty()) d = d.parent_path();
    fr.gesture = gesture_index(d.filename().string());
  }
  return fr;
}

bool MsraFolder::try_load(std::size_t i, Frame& out) const {
  if (!opts_.skip_bad) {
    out = load(i);
    return true;
  }
  try {
    out = load(i);
    return true;
  } catch (const Error&) {
    ++skipped_load_;
    return false;
  }
}

}  // namespace palmtree::train
