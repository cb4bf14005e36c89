#include <palmtree/crc32c.h>
#include <palmtree/train/normal_tree_train.h>
#include <palmtree/train/von_mises.h>

#include <algorithm>
#include <array>
#include <atomic>
#include <cmath>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <numbers>
#include <thread>

#include "splitmix.h"

namespace palmtree::train {

// ---- Model I/O ------------------------------------------------------------------------------

namespace {

void put_u32(std::vector<std::uint8_t>& b, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}
void put_f32(std::vector<std::uint8_t>& b, float f) {
  std::uint32_t v;
  std::memcpy(&v, &f, 4);
  put_u32(b, v);
}
std::uint32_t get_u32(const std::uint8_t* p) {
  return static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
         (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
}
float get_f32(const std::uint8_t* p) {
  const std::uint32_t v = get_u32(p);
  float f;
  std::memcpy(&f, &v, 4);
  return f;
}

std::string check_message(const std::string& name, const NormalTreeCheck& c) {
  return name + ": " + c.message + " (index " + std::to_string(c.index) + ")";
}

std::uint32_t depth_of(const std::vector<NormalTreeNode>& nodes, std::size_t first,
                       std::uint32_t i) {
  const NormalTreeNode& n = nodes[first + i];
  if (n.is_leaf()) return 0;
  return 1 + std::max(depth_of(nodes, first, i + 1), depth_of(nodes, first, n.child));
}

}  // namespace

std::uint32_t NormalTreeModel::actual_depth() const {
  std::uint32_t d = 0;
  std::size_t first = 0;
  for (std::uint32_t s : tree_sizes) {
    if (s > 0 && first + s <= nodes.size()) d = std::max(d, depth_of(nodes, first, 0));
    first += s;
  }
  return d;
}

std::vector<std::uint8_t> serialize_normal_tree(const NormalTreeModel& m) {
  std::vector<std::uint8_t> b;
  b.reserve(ntree::kHeaderBytes + 8 * m.tree_sizes.size() + 12 * m.nodes.size() +
            4 * m.leaves.size());
  for (char ch : ntree::kMagic) b.push_back(static_cast<std::uint8_t>(ch));
  put_u32(b, ntree::kFormatVersion);
  put_u32(b, 0);  // total length, patched below
  put_u32(b, 0);  // CRC-32C, patched below
  put_u32(b, 0);  // flags
  put_f32(b, m.radius_mm);
  put_f32(b, m.background_mm);
  put_u32(b, m.max_depth);
  put_u32(b, m.theta_levels);
  put_u32(b, static_cast<std::uint32_t>(m.tree_sizes.size()));
  put_u32(b, static_cast<std::uint32_t>(m.nodes.size()));
  put_u32(b, static_cast<std::uint32_t>(m.leaf_count()));
  std::uint32_t first = 0;
  for (std::uint32_t s : m.tree_sizes) {
    put_u32(b, first);
    put_u32(b, s);
    first += s;
  }
  for (const NormalTreeNode& n : m.nodes) {
    put_f32(b, n.threshold);
    for (int k = 0; k < 4; ++k) b.push_back(static_cast<std::uint8_t>(n.off[k]));
    put_u32(b, n.child);
  }
  for (float f : m.leaves) put_f32(b, f);
  const std::uint32_t total = static_cast<std::uint32_t>(b.size());
  for (int i = 0; i < 4; ++i) b[8 + i] = static_cast<std::uint8_t>(total >> (8 * i));
  const std::uint32_t crc = crc32c(b.data() + 16, b.size() - 16);
  for (int i = 0; i < 4; ++i) b[12 + i] = static_cast<std::uint8_t>(crc >> (8 * i));
  if (m.leaves.size() % 3 != 0) throw Error("normal tree model: leaves not a multiple of 3 floats");
  const NormalTreeCheck c = verify_normal_tree(b.data(), b.size());
  if (!c.ok()) throw Error(check_message("normal tree model", c));
  return b;
}

NormalTreeModel parse_normal_tree(const void* data, std::size_t size, const std::string& name) {
  NormalTreeInfo in;
  const NormalTreeCheck c = verify_normal_tree(data, size, &in);
  if (!c.ok()) throw Error(check_message(name, c));
  const auto* b = static_cast<const std::uint8_t*>(data);
  NormalTreeModel m;
  m.radius_mm = in.radius_mm;
  m.background_mm = in.background_mm;
  m.max_depth = in.max_depth;
  m.theta_levels = in.theta_levels;
  const std::uint8_t* p = b + ntree::kHeaderBytes;
  for (std::uint32_t t = 0; t < in.tree_count; ++t, p += 8) m.tree_sizes.push_back(get_u32(p + 4));
  m.nodes.resize(in.node_count);
  for (std::uint32_t i = 0; i < in.node_count; ++i, p += 12) {
    NormalTreeNode& n = m.nodes[i];
    n.threshold = get_f32(p);
    for (int k = 0; k < 4; ++k) n.off[k] = static_cast<std::int8_t>(p[4 + k]);
    n.child = get_u32(p + 8);
  }
  m.leaves.resize(3 * static_cast<std::size_t>(in.leaf_count));
  for (float& f : m.leaves) {
    f = get_f32(p);
    p += 4;
  }
  return m;
}

std::vector<std::uint8_t> read_file_bytes(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open");
  std::vector<std::uint8_t> b((std::istreambuf_iterator<char>(in)),
                              std::istreambuf_iterator<char>());
  if (in.bad()) throw Error(path + ": read error");
  return b;
}

void save_normal_tree(const std::string& path, const NormalTreeModel& m) {
  const std::vector<std::uint8_t> b = serialize_normal_tree(m);
  std::ofstream out(path, std::ios::binary | std::ios::trunc);
  if (!out) throw Error(path + ": cannot create");
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
  out.close();
  if (!out) throw Error(path + ": write error");
}

NormalTreeModel load_normal_tree(const std::string& path) {
  const std::vector<std::uint8_t> b = read_file_bytes(path);
  return parse_normal_tree(b.data(), b.size(), path);
}

NormalTreeHandle::NormalTreeHandle(const std::string& path) {
  const std::vector<std::uint8_t> b = read_file_bytes(path);
  adopt(b.data(), b.size(), path);
}

NormalTreeHandle::NormalTreeHandle(const NormalTreeModel& m) {
  const std::vector<std::uint8_t> b = serialize_normal_tree(m);
  adopt(b.data(), b.size(), "normal tree model");
}

NormalTreeHandle::NormalTreeHandle(const void* data, std::size_t size, const std::string& name) {
  adopt(data, size, name);
}

void NormalTreeHandle::adopt(const void* data, std::size_t size, const std::string& name) {
  words_.assign((size + 3) / 4, 0u);
  if (size) std::memcpy(words_.data(), data, size);
  size_ = size;
  const NormalTreeCheck c = tree_.load(words_.data(), size);
  if (!c.ok()) throw Error(check_message(name, c));
}

// ---- Angles and the split criterion -----------------------------------------------------------

namespace ntrain {

void normal_to_angles(const float n[3], double* theta, double* phi) {
  const double x = n[0], y = n[1], z = n[2];
  const double len = std::sqrt(x * x + y * y + z * z);
  const double c = len > 0 ? std::clamp(-z / len, -1.0, 1.0) : 1.0;
  *theta = std::acos(c);
  *phi = std::atan2(y, x);
}

void angles_to_normal(double theta, double phi, float n[3]) {
  const double st = std::sin(theta);
  const double x = st * std::cos(phi), y = st * std::sin(phi), z = -std::cos(theta);
  const double len = std::sqrt(x * x + y * y + z * z);
  n[0] = static_cast<float>(x / len);
  n[1] = static_cast<float>(y / len);
  n[2] = static_cast<float>(z / len);
}

}  // namespace ntrain

namespace {

const vm::EntropyTable& entropy_table() {
  static const vm::EntropyTable t;
  return t;
}

// Order-preserving float -> uint32 key.
inline std::uint32_t sort_key(float f) {
  std::uint32_t b;
  std::memcpy(&b, &f, 4);
  return (b & 0x80000000u) ? ~b : (b | 0x80000000u);
}

// A threshold t with a < t <= b (a < b): values < t go left.
inline float split_threshold(float a, float b) {
  const float t = static_cast<float>((static_cast<double>(a) + static_cast<double>(b)) * 0.5);
  return (a < t && t <= b) ? t : b;
}

struct SweepResult {
  bool ok = false;
  float threshold = 0;
  double cost = 0;  // sum over sides of n_i H(S_i)
};

// keys: sorted (sort_key(value) << 32 | sample position); c, s: cos/sin of the target angle
// by sample position. Minimises nL H(L) + nR H(R) over thresholds between distinct values.
SweepResult sweep(const std::vector<std::uint64_t>& keys, const std::vector<float>& vals,
                  const double* c, const double* s, double C, double S, int min_leaf) {
  const vm::EntropyTable& H = entropy_table();
  const std::size_t m = keys.size();
  SweepResult best;
  double cl = 0, sl = 0;
  std::size_t lo = static_cast<std::size_t>(std::max(min_leaf, 1));
  for (std::size_t i = 0; i + 1 < m; ++i) {
    const std::uint32_t k = static_cast<std::uint32_t>(keys[i]);
    cl += c[k];
    sl += s[k];
    const std::size_t nl = i + 1;
    if (nl < lo || m - nl < lo) continue;
    const std::uint32_t key_a = static_cast<std::uint32_t>(keys[i] >> 32);
    const std::uint32_t key_b = static_cast<std::uint32_t>(keys[i + 1] >> 32);
    if (key_a == key_b) continue;
    const double dl = static_cast<double>(nl), dr = static_cast<double>(m - nl);
    const double cost = dl * H(cl, sl, dl) + dr * H(C - cl, S - sl, dr);
    if (!best.ok || cost < best.cost) {
      best.ok = true;
      best.cost = cost;
      best.threshold = split_threshold(vals[static_cast<std::uint32_t>(keys[i])],
                                       vals[static_cast<std::uint32_t>(keys[i + 1])]);
    }
  }
  return best;
}

}  // namespace

namespace ntrain {

bool best_threshold(const std::vector<float>& values, const std::vector<double>& angles,
                    int min_leaf, float* threshold, double* gain) {
  const std::size_t m = values.size();
  if (m != angles.size() || m < 2) return false;
  std::vector<double> c(m), s(m);
  double C = 0, S = 0;
  for (std::size_t i = 0; i < m; ++i) {
    c[i] = std::cos(angles[i]);
    s[i] = std::sin(angles[i]);
    C += c[i];
    S += s[i];
  }
  std::vector<std::uint64_t> keys(m);
  for (std::size_t i = 0; i < m; ++i)
    keys[i] = (static_cast<std::uint64_t>(sort_key(values[i])) << 32) | i;
  std::sort(keys.begin(), keys.end());
  const SweepResult r = sweep(keys, values, c.data(), s.data(), C, S, min_leaf);
  if (!r.ok) return false;
  const double dm = static_cast<double>(m);
  const double g = entropy_table()(C, S, dm) - r.cost / dm;
  if (!(g > 1e-12)) return false;
  *threshold = r.threshold;
  *gain = g;
  return true;
}

}  // namespace ntrain

// ---- Training set -----------------------------------------------------------------------------

namespace {

struct TreeRng {
  std::uint64_t s;
  explicit TreeRng(std::uint64_t seed) : s(seed) {}
  std::uint64_t next() { return detail::splitmix64(s); }
  // Uniform in [0, n).
  std::uint64_t below(std::uint64_t n) { return next() % n; }
  double uniform() { return static_cast<double>(next() >> 11) * 0x1.0p-53; }
};

std::uint64_t tree_seed_mix(std::uint64_t a, std::uint64_t b) {
  TreeRng r(a ^ (b * 0xD6E8FEB86659FD93ull));
  r.next();
  return r.next();
}

inline bool depth_ok(float z) { return z > 0.0f && z < 1e30f; }

}  // namespace

std::vector<std::uint8_t> training_hand_mask(const Frame& f) {
  const std::size_t n = static_cast<std::size_t>(f.width()) * f.height();
  if (f.depth.size() != n) throw Error(f.source + ": depth size does not match the intrinsics");
  const bool lab = f.labels.size() == n;
  const bool nor = f.normals.size() == 3 * n;
  if (!lab && !nor) throw Error(f.source + ": frame has neither part labels nor normals");
  std::vector<std::uint8_t> m(n, 0);
  for (std::size_t i = 0; i < n; ++i) {
    bool h = lab ? (part::is_hand(f.labels[i]) || f.labels[i] == part::kForearm)
                 : (f.normals[3 * i] != 0.0f || f.normals[3 * i + 1] != 0.0f ||
                    f.normals[3 * i + 2] != 0.0f);
    m[i] = (h && depth_ok(f.depth[i])) ? 1 : 0;
  }
  return m;
}

int NormalTreeTrainSet::add_frame(const Frame& f, int samples, std::uint64_t seed) {
  const int W = f.width(), H = f.height();
  const std::size_t n = static_cast<std::size_t>(W) * H;
  if (f.normals.size() != 3 * n) throw Error(f.source + ": frame has no exact normals");
  const std::vector<std::uint8_t> mask = training_hand_mask(f);
  int u0 = W, u1 = -1, v0 = H, v1 = -1;
  for (int v = 0; v < H; ++v)
    for (int u = 0; u < W; ++u)
      if (mask[static_cast<std::size_t>(v) * W + u]) {
        u0 = std::min(u0, u);
        u1 = std::max(u1, u);
        v0 = std::min(v0, v);
        v1 = std::max(v1, v);
      }
  if (u1 < 0) return 0;
  if (u1 - u0 + 1 > 32767 || v1 - v0 + 1 > 32767) throw Error(f.source + ": frame too large");
  // Candidates: interior mask pixels (all 4-neighbours on the mask), on the hand proper when
  // the frame has labels, with a non-zero exact normal.
  const bool lab = f.labels.size() == n;
  std::vector<std::uint32_t> cand;
  for (int v = v0; v <= v1; ++v)
    for (int u = u0; u <= u1; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * W + u;
      if (!mask[i] || u == 0 || v == 0 || u == W - 1 || v == H - 1) continue;
      // Not a silhouette pixel by the runtime's rule: off-mask neighbours must be single holes.
      auto contour = [&](std::size_t q, int qu, int qv) {
        if (mask[q]) return false;
        if (qu <= 0 || qv <= 0 || qu >= W - 1 || qv >= H - 1) return true;
        return !(mask[q - 1] && mask[q + 1] && mask[q - W] && mask[q + W]);
      };
      if (contour(i - 1, u - 1, v) || contour(i + 1, u + 1, v) || contour(i - W, u, v - 1) ||
          contour(i + W, u, v + 1))
        continue;
      if (lab && !part::is_hand(f.labels[i])) continue;
      const float* nn = &f.normals[3 * i];
      if (nn[0] == 0.0f && nn[1] == 0.0f && nn[2] == 0.0f) continue;
      if (!std::isfinite(nn[0]) || !std::isfinite(nn[1]) || !std::isfinite(nn[2])) continue;
      cand.push_back(static_cast<std::uint32_t>(i));
    }
  if (cand.empty()) return 0;
  TreeRng rng(tree_seed_mix(seed, 0x5A3D1E));
  const std::size_t k =
      std::min<std::size_t>(cand.size(), static_cast<std::size_t>(std::max(samples, 0)));
  for (std::size_t j = 0; j < k; ++j) std::swap(cand[j], cand[j + rng.below(cand.size() - j)]);
  cand.resize(k);
  std::sort(cand.begin(), cand.end());  // memory order, for locality

  Crop c;
  c.fx = f.K.fx;
  c.fy = f.K.fy;
  c.width = u1 - u0 + 1;
  c.height = v1 - v0 + 1;
  c.depth.resize(static_cast<std::size_t>(c.width) * c.height);
  c.mask.resize(c.depth.size());
  for (int v = v0; v <= v1; ++v)
    for (int u = u0; u <= u1; ++u) {
      const std::size_t i = static_cast<std::size_t>(v) * W + u;
      const std::size_t j = static_cast<std::size_t>(v - v0) * c.width + (u - u0);
      c.depth[j] = f.depth[i];
      c.mask[j] = mask[i];
    }
  const auto fi = static_cast<std::uint32_t>(crops_.size());
  for (std::uint32_t i : cand) {
    const float* nn = &f.normals[3 * i];
    const float len = std::sqrt(nn[0] * nn[0] + nn[1] * nn[1] + nn[2] * nn[2]);
    Sample s;
    s.frame = fi;
    s.u = static_cast<std::int16_t>(static_cast<int>(i % W) - u0);
    s.v = static_cast<std::int16_t>(static_cast<int>(i / W) - v0);
    s.nx = nn[0] / len;
    s.ny = nn[1] / len;
    s.nz = nn[2] / len;
    samples_.push_back(s);
  }
  crops_.push_back(std::move(c));
  return static_cast<int>(k);
}

// ---- The learner ------------------------------------------------------------------------------

namespace {

struct TmpNode {
  bool leaf = true;
  std::int8_t off[4] = {0, 0, 0, 0};
  float threshold = 0;
  std::uint32_t left = 0, right = 0;  // TmpNode indices
  float n[3] = {0, 0, -1};
};

struct Work {
  std::uint32_t begin, end, depth;
  std::uint64_t id;
  std::uint32_t slot;
};

struct Decision {
  bool split = false;
  std::int8_t off[4] = {0, 0, 0, 0};
  float threshold = 0;
  std::uint32_t n_left = 0;
  float n[3] = {0, 0, -1};
};

class Learner {
 public:
  Learner(const NormalTreeTrainSet& set, const NormalTreeTrainOptions& o,
          const NormalTreeProgress& p)
      : set_(set), o_(o), progress_(p) {
    step_mm_ = o.radius_mm / static_cast<float>(ntree::kOffsetSteps);
    images_.reserve(set.crops().size());
    for (const auto& c : set.crops())
      images_.push_back(
          NormalTreeImage{c.depth.data(), c.mask.data(), c.width, c.height, o.background_mm});
    for (const auto& s : set.sample_list()) {
      const auto& c = set.crops()[s.frame];
      NormalTreePixel px;
      if (!normal_tree_pixel(images_[s.frame], c.fx, c.fy, step_mm_, s.u, s.v, &px)) continue;
      const float n[3] = {s.nx, s.ny, s.nz};
      double th, ph;
      ntrain::normal_to_angles(n, &th, &ph);
      px_.push_back(px);
      frame_.push_back(s.frame);
      ct_.push_back(std::cos(th));
      st_.push_back(std::sin(th));
      cp_.push_back(std::cos(ph));
      sp_.push_back(std::sin(ph));
    }
    if (px_.empty()) throw Error("train-normals: no usable training samples");
    total_ =
        static_cast<std::uint64_t>(o.trees) * static_cast<std::uint64_t>(o.max_depth) * px_.size();
  }

  NormalTreeModel run() {
    NormalTreeModel m;
    m.radius_mm = o_.radius_mm;
    m.background_mm = o_.background_mm;
    m.max_depth = static_cast<std::uint32_t>(o_.max_depth);
    m.theta_levels = static_cast<std::uint32_t>(o_.theta_levels);
    for (int t = 0; t < o_.trees; ++t) grow(static_cast<std::uint64_t>(t), &m);
    return m;
  }

 private:
  float feature(std::uint32_t i, const std::int8_t* off) const {
    return normal_tree_feature(images_[frame_[i]], px_[i], off);
  }

  void tick(std::uint64_t n) const {
    if (progress_ && n) progress_(n, total_);
  }

  void draw_offsets(TreeRng& rng, std::int8_t off[4]) const {
    auto disc = [&](std::int8_t* p) {
      for (;;) {
        const int x = static_cast<int>(rng.below(255)) - 127;
        const int y = static_cast<int>(rng.below(255)) - 127;
        if (x * x + y * y <= ntree::kOffsetSteps * ntree::kOffsetSteps) {
          p[0] = static_cast<std::int8_t>(x);
          p[1] = static_cast<std::int8_t>(y);
          return;
        }
      }
    };
    if (rng.uniform() < o_.centre_fraction) {
      off[0] = off[1] = 0;
    } else {
      disc(off);
    }
    do disc(off + 2);
    while (off[2] == off[0] && off[3] == off[1]);
  }

  void leaf_value(const std::uint32_t* idx, std::size_t n, float out[3]) const {
    double c1 = 0, s1 = 0, c2 = 0, s2 = 0;
    for (std::size_t k = 0; k < n; ++k) {
      c1 += ct_[idx[k]];
      s1 += st_[idx[k]];
      c2 += cp_[idx[k]];
      s2 += sp_[idx[k]];
    }
    const double theta = (c1 == 0 && s1 == 0) ? 0.0 : std::atan2(s1, c1);
    const double phi = (c2 == 0 && s2 == 0) ? 0.0 : std::atan2(s2, c2);
    ntrain::angles_to_normal(theta, phi, out);
  }

  // Best split of one node over features [f0, F) stepping by `stride`.
  struct Cand {
    bool ok = false;
    double cost = 0;
    int feature = -1;
    float threshold = 0;
  };
  Cand search(const std::vector<std::uint32_t>& sub,
              const std::vector<std::array<std::int8_t, 4>>& feats, bool theta, int f0,
              int stride) const {
    const std::size_t m = sub.size();
    std::vector<double> c(m), s(m);
    double C = 0, S = 0;
    for (std::size_t k = 0; k < m; ++k) {
      c[k] = theta ? ct_[sub[k]] : cp_[sub[k]];
      s[k] = theta ? st_[sub[k]] : sp_[sub[k]];
      C += c[k];
      S += s[k];
    }
    std::vector<float> vals(m);
    std::vector<std::uint64_t> keys(m);
    Cand best;
    for (int f = f0; f < static_cast<int>(feats.size()); f += stride) {
      for (std::size_t k = 0; k < m; ++k) {
        vals[k] = feature(sub[k], feats[static_cast<std::size_t>(f)].data());
        keys[k] = (static_cast<std::uint64_t>(sort_key(vals[k])) << 32) | k;
      }
      std::sort(keys.begin(), keys.end());
      const SweepResult r = sweep(keys, vals, c.data(), s.data(), C, S, o_.min_samples_leaf);
      if (r.ok && (!best.ok || r.cost < best.cost)) {
        best.ok = true;
        best.cost = r.cost;
        best.feature = f;
        best.threshold = r.threshold;
      }
    }
    return best;
  }

  Decision decide(std::vector<std::uint32_t>& order, const Work& w, std::uint64_t tree,
                  int inner_threads) const {
    Decision d;
    const std::size_t n = w.end - w.begin;
    std::uint32_t* idx = order.data() + w.begin;
    const bool can_split = w.depth < static_cast<std::uint32_t>(o_.max_depth) &&
                           n >= 2 * static_cast<std::size_t>(o_.min_samples_leaf) && n >= 2;
    if (can_split) {
      const std::size_t m =
          std::min<std::size_t>(n, static_cast<std::size_t>(o_.max_split_samples));
      std::vector<std::uint32_t> sub(m);
      for (std::size_t k = 0; k < m; ++k) sub[k] = idx[(k * n) / m];
      TreeRng rng(tree_seed_mix(tree_seed_mix(o_.seed, tree + 1), w.id));
      std::vector<std::array<std::int8_t, 4>> feats(static_cast<std::size_t>(o_.features));
      for (auto& f : feats) draw_offsets(rng, f.data());
      const bool theta = w.depth < static_cast<std::uint32_t>(o_.theta_levels);
      Cand best;
      if (inner_threads <= 1) {
        best = search(sub, feats, theta, 0, 1);
      } else {
        std::vector<Cand> part(static_cast<std::size_t>(inner_threads));
        std::vector<std::thread> th;
        for (int t = 0; t < inner_threads; ++t)
          th.emplace_back([&, t] {
            part[static_cast<std::size_t>(t)] = search(sub, feats, theta, t, inner_threads);
          });
        for (auto& t : th) t.join();
        for (const Cand& c : part)
          if (c.ok &&
              (!best.ok || c.cost < best.cost || (c.cost == best.cost && c.feature < best.feature)))
            best = c;
      }
      if (best.ok) {
        double C = 0, S = 0;
        for (std::uint32_t k : sub) {
          C += theta ? ct_[k] : cp_[k];
          S += theta ? st_[k] : sp_[k];
        }
        const double dm = static_cast<double>(m);
        const double gain = entropy_table()(C, S, dm) - best.cost / dm;
        if (gain > 1e-9) {
          const auto& off = feats[static_cast<std::size_t>(best.feature)];
          // Stable partition of the whole node.
          std::vector<std::uint32_t> right;
          right.reserve(n);
          std::size_t nl = 0;
          for (std::size_t k = 0; k < n; ++k) {
            const std::uint32_t i = idx[k];
            if (feature(i, off.data()) < best.threshold)
              idx[nl++] = i;
            else
              right.push_back(i);
          }
          std::copy(right.begin(), right.end(), idx + nl);
          if (nl > 0 && nl < n) {
            d.split = true;
            std::copy(off.begin(), off.end(), d.off);
            d.threshold = best.threshold;
            d.n_left = static_cast<std::uint32_t>(nl);
            tick(n);
            return d;
          }
        }
      }
    }
    leaf_value(idx, n, d.n);
    tick(n * (static_cast<std::uint64_t>(o_.max_depth) - w.depth));
    return d;
  }

  void grow(std::uint64_t tree, NormalTreeModel* model) {
    std::vector<std::uint32_t> order(px_.size());
    for (std::size_t i = 0; i < order.size(); ++i) order[i] = static_cast<std::uint32_t>(i);
    std::vector<TmpNode> tmp(1);
    std::vector<Work> frontier{Work{0, static_cast<std::uint32_t>(order.size()), 0, 1, 0}};
    const int threads = std::max(1, o_.threads);
    while (!frontier.empty()) {
      std::vector<Decision> dec(frontier.size());
      if (static_cast<int>(frontier.size()) < 2 * threads) {
        for (std::size_t k = 0; k < frontier.size(); ++k)
          dec[k] = decide(order, frontier[k], tree, threads);
      } else {
        std::atomic<std::size_t> next{0};
        auto worker = [&] {
          for (;;) {
            const std::size_t k = next.fetch_add(1);
            if (k >= frontier.size()) return;
            dec[k] = decide(order, frontier[k], tree, 1);
          }
        };
        std::vector<std::thread> th;
        for (int t = 1; t < threads; ++t) th.emplace_back(worker);
        worker();
        for (auto& t : th) t.join();
      }
      std::vector<Work> next;
      for (std::size_t k = 0; k < frontier.size(); ++k) {
        const Work& w = frontier[k];
        const Decision& d = dec[k];
        TmpNode& node = tmp[w.slot];
        if (!d.split) {
          node.leaf = true;
          std::copy(d.n, d.n + 3, node.n);
          continue;
        }
        const auto l = static_cast<std::uint32_t>(tmp.size());
        node.leaf = false;
        std::copy(d.off, d.off + 4, node.off);
        node.threshold = d.threshold;
        node.left = l;
        node.right = l + 1;
        next.push_back(Work{w.begin, w.begin + d.n_left, w.depth + 1, 2 * w.id, l});
        next.push_back(Work{w.begin + d.n_left, w.end, w.depth + 1, 2 * w.id + 1, l + 1});
        tmp.resize(tmp.size() + 2);  // invalidates `node`; not used below
      }
      frontier = std::move(next);
    }
    // Flatten to pre-order.
    const std::size_t first = model->nodes.size();
    flatten(tmp, 0, first, model);
    model->tree_sizes.push_back(static_cast<std::uint32_t>(model->nodes.size() - first));
  }

  static void flatten(const std::vector<TmpNode>& tmp, std::uint32_t i, std::size_t first,
                      NormalTreeModel* m) {
    const TmpNode& t = tmp[i];
    const std::size_t pos = m->nodes.size();
    m->nodes.push_back(NormalTreeNode{});
    if (t.leaf) {
      NormalTreeNode& n = m->nodes[pos];
      n.threshold = 0.0f;
      n.child = ntree::kLeafFlag | static_cast<std::uint32_t>(m->leaf_count());
      m->leaves.insert(m->leaves.end(), t.n, t.n + 3);
      return;
    }
    flatten(tmp, t.left, first, m);
    const std::size_t right = m->nodes.size();
    flatten(tmp, t.right, first, m);
    NormalTreeNode& n = m->nodes[pos];
    n.threshold = t.threshold;
    std::copy(t.off, t.off + 4, n.off);
    n.child = static_cast<std::uint32_t>(right - first);
  }

  const NormalTreeTrainSet& set_;
  const NormalTreeTrainOptions& o_;
  const NormalTreeProgress& progress_;
  float step_mm_ = 0;
  std::vector<NormalTreeImage> images_;
  std::vector<NormalTreePixel> px_;
  std::vector<std::uint32_t> frame_;
  std::vector<double> ct_, st_, cp_, sp_;
  std::uint64_t total_ = 0;
};

}  // namespace

NormalTreeModel train_normal_tree(const NormalTreeTrainSet& set, const NormalTreeTrainOptions& o,
                                  const NormalTreeProgress& progress) {
  if (o.trees < 1 || o.trees > static_cast<int>(ntree::kMaxTrees))
    throw Error("train-normals: --trees must be in [1, 64]");
  if (o.max_depth < 1 || o.max_depth > static_cast<int>(ntree::kMaxDepth))
    throw Error("train-normals: --depth must be in [1, 32]");
  if (o.theta_levels < 0 || o.theta_levels > o.max_depth)
    throw Error("train-normals: theta levels must be in [0, depth]");
  if (o.features < 1) throw Error("train-normals: features per node must be >= 1");
  if (o.min_samples_leaf < 1) throw Error("train-normals: min samples per leaf must be >= 1");
  if (o.max_split_samples < 2) throw Error("train-normals: max split samples must be >= 2");
  if (!(o.radius_mm > 0.0f && o.radius_mm <= ntree::kMaxRadiusMm))
    throw Error("train-normals: radius must be in (0, 100] mm");
  if (!(o.background_mm > 0.0f && o.background_mm <= ntree::kMaxBackgroundMm))
    throw Error("train-normals: background must be in (0, 100000] mm");
  if (!(o.centre_fraction >= 0.0f && o.centre_fraction <= 1.0f))
    throw Error("train-normals: centre fraction must be in [0, 1]");
  if (set.samples() == 0) throw Error("train-normals: the training set has no samples");
  Learner l(set, o, progress);
  NormalTreeModel m = l.run();
  if (m.nodes.size() > ntree::kMaxNodes)
    throw Error("train-normals: tree too large for the format");
  return m;
}

// ---- Evaluation -------------------------------------------------------------------------------

void NormalErrorStats::add(const Frame& f, const float* pred, const std::uint8_t* edge) {
  const std::size_t n = static_cast<std::size_t>(f.width()) * f.height();
  if (f.normals.size() != 3 * n) throw Error(f.source + ": frame has no exact normals");
  const bool lab = f.labels.size() == n;
  for (std::size_t i = 0; i < n; ++i) {
    if (!(f.depth[i] > 0.0f) || (lab && !part::is_hand(f.labels[i]))) continue;
    const float* g = &f.normals[3 * i];
    const double gl = std::sqrt(double{g[0]} * g[0] + double{g[1]} * g[1] + double{g[2]} * g[2]);
    if (!(gl > 0)) continue;
    const float* p = pred + 3 * i;
    const double pl = std::sqrt(double{p[0]} * p[0] + double{p[1]} * p[1] + double{p[2]} * p[2]);
    if (!(pl > 0)) {
      ++missing_;
      continue;
    }
    const double dot =
        (double{g[0]} * p[0] + double{g[1]} * p[1] + double{g[2]} * p[2]) / (gl * pl);
    const float deg =
        static_cast<float>(std::acos(std::clamp(dot, -1.0, 1.0)) * 180.0 / std::numbers::pi);
    all_.push_back(deg);
    if (!edge || !edge[i]) interior_.push_back(deg);
  }
}

namespace {
double mean_of(const std::vector<float>& v) {
  if (v.empty()) return std::numeric_limits<double>::quiet_NaN();
  double s = 0;
  for (float x : v) s += x;
  return s / static_cast<double>(v.size());
}
}  // namespace

double NormalErrorStats::mean_deg() const { return mean_of(all_); }
double NormalErrorStats::interior_mean_deg() const { return mean_of(interior_); }
double NormalErrorStats::median_deg() const {
  if (all_.empty()) return std::numeric_limits<double>::quiet_NaN();
  std::vector<float> v = all_;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

}  // namespace palmtree::train
