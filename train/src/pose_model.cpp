#include <palmtree/crc32c.h>
#include <palmtree/train/pose_model.h>

#include <cmath>
#include <cstring>
#include <fstream>

namespace palmtree::train {

namespace {

constexpr char kMagic[4] = {'P', 'T', 'P', 'M'};
// Version 2 (14 Dec 2026) adds the palm refinement: refine_settings after finger_settings and
// six refine forests after the finger forests. Version 3 (17 Dec 2026) adds the fingertip
// refinement: five tip_refine forests after those. Version 1 files load with no refinement,
// version 2 files with no fingertip refinement. Version 4 (23 Dec 2026) adds, after the
// tip_refine forests, u8 extras (bit 0: scale normalisation, bit 1: the hand classifier, at
// least one set), then the hand-scale forest (bit 0) and the hand classifier forest (bit 1); a
// model with neither is still written as version 3 (the same bytes as before). Bit 2 (23 Dec
// 2026, session 19): the gestures, after those: gesture_settings, the 17 x 15 template joints
// (vec3 each) and the gesture forest.
constexpr std::uint32_t kVersion = 4;
constexpr std::size_t kHeader = 20;  // magic, version, u64 length, u32 crc
constexpr std::uint32_t kMaxBlob = 1u << 30;

class Writer {
 public:
  std::vector<std::uint8_t> out;
  void raw(const void* p, std::size_t n) {
    // resize + memcpy rather than insert: GCC 12 warns falsely (stringop-overflow) on insert.
    const std::size_t at = out.size();
    out.resize(at + n);
    if (n) std::memcpy(out.data() + at, p, n);
  }
  void u8(std::uint8_t v) { raw(&v, 1); }
  void u32(std::uint32_t v) { raw(&v, 4); }
  void f32(float v) { raw(&v, 4); }
  void vec3(const Eigen::Vector3f& v) {
    for (int i = 0; i < 3; ++i) f32(v[i]);
  }
  void blob(const std::vector<std::uint8_t>& b) {
    u32(static_cast<std::uint32_t>(b.size()));
    raw(b.data(), b.size());
  }
  void settings(const StageSettings& s) {
    u32(static_cast<std::uint32_t>(s.max_points));
    f32(s.bandwidth_mm);
    f32(s.radius_mm);
  }
};

class Reader {
 public:
  Reader(const std::uint8_t* d, std::size_t n, const std::string& name)
      : d_(d), n_(n), name_(name) {}
  [[noreturn]] void fail(const std::string& field, const std::string& what) const {
    throw Error(name_ + ": field " + field + ": " + what);
  }
  void raw(void* p, std::size_t n, const char* field) {
    if (n > n_ - pos_)
      fail(field, "truncated (needs " + std::to_string(n) + " bytes at offset " +
                      std::to_string(pos_) + ")");
    std::memcpy(p, d_ + pos_, n);
    pos_ += n;
  }
  std::uint8_t u8(const char* f) {
    std::uint8_t v;
    raw(&v, 1, f);
    return v;
  }
  std::uint32_t u32(const char* f) {
    std::uint32_t v;
    raw(&v, 4, f);
    return v;
  }
  float f32(const char* f, float lo, float hi) {
    float v;
    raw(&v, 4, f);
    if (!std::isfinite(v) || v < lo || v > hi)
      fail(f, "value " + std::to_string(v) + " outside [" + std::to_string(lo) + ", " +
                  std::to_string(hi) + "]");
    return v;
  }
  Eigen::Vector3f vec3(const char* f, float bound) {
    Eigen::Vector3f v;
    for (int i = 0; i < 3; ++i) v[i] = f32(f, -bound, bound);
    return v;
  }
  std::vector<std::uint8_t> blob(const char* f) {
    const std::uint32_t n = u32(f);
    if (n > kMaxBlob || n > n_ - pos_) fail(f, "length " + std::to_string(n) + " exceeds the file");
    std::vector<std::uint8_t> b(d_ + pos_, d_ + pos_ + n);
    pos_ += n;
    return b;
  }
  StageSettings settings(const char* f) {
    StageSettings s;
    const std::uint32_t mp = u32(f);
    if (mp < 1 || mp > (1u << 16)) fail(f, "max_points out of range");
    s.max_points = static_cast<int>(mp);
    s.bandwidth_mm = f32(f, 0.01f, 1000.f);
    s.radius_mm = f32(f, 0.f, 1000.f);
    return s;
  }
  template <typename E>
  E enum8(const char* f, int max) {
    const std::uint8_t v = u8(f);
    if (v > max) fail(f, "unknown value " + std::to_string(v));
    return static_cast<E>(v);
  }
  bool done() const { return pos_ == n_; }
  std::size_t pos() const { return pos_; }

 private:
  const std::uint8_t* d_;
  std::size_t n_;
  std::size_t pos_ = 0;
  std::string name_;
};

void write_forest(Writer& w, const Forest& f) {
  w.blob(f.num_trees() ? f.serialize() : std::vector<std::uint8_t>{});
}

Forest read_forest(Reader& r, const std::string& name, const char* field) {
  const std::vector<std::uint8_t> b = r.blob(field);
  if (b.empty()) return Forest{};
  try {
    return Forest::deserialize(b.data(), b.size());
  } catch (const Error& e) {
    throw Error(name + ": field " + field + ": " + e.what());
  }
}

}  // namespace

std::size_t PoseModel::total_nodes() const {
  std::size_t n = wrist.nodes.size() + mcp.nodes.size();
  for (int k = 0; k < 5; ++k)
    n += pip[k].nodes.size() + dip[k].nodes.size() + tip[k].nodes.size() + finger[k].nodes.size();
  for (const Forest& f : refine) n += f.nodes.size();
  for (const Forest& f : tip_refine) n += f.nodes.size();
  n += scale.nodes.size() + hand_class.nodes.size() + gesture.nodes.size();
  return n;
}

std::vector<std::uint8_t> PoseModel::serialize() const {
  Writer w;
  w.raw(kMagic, 4);
  const std::uint8_t extras =
      static_cast<std::uint8_t>((scale_norm ? 1u : 0u) | (hand_class.num_trees() ? 2u : 0u) |
                                (gesture.num_trees() ? 4u : 0u) | (wrist_cut_mm > 0.f ? 8u : 0u));
  w.u32(extras ? 4u : 3u);
  w.raw("\0\0\0\0\0\0\0\0", 8);  // length, patched below
  w.u32(0);                      // crc, patched below
  w.u8(static_cast<std::uint8_t>(feature));
  w.u8(static_cast<std::uint8_t>(normal_method));
  w.u8(static_cast<std::uint8_t>(finger_mode));
  w.f32(pca.radius_mm);
  w.f32(pca.max_depth_jump_mm);
  w.u32(static_cast<std::uint32_t>(pca.min_neighbours));
  const SegmentParams& s = segment;
  for (float v :
       {s.min_depth, s.max_depth, s.max_jump, s.band, s.min_area, s.hand_length, s.end_slice})
    w.f32(v);
  w.u32(static_cast<std::uint32_t>(s.min_pixels));
  w.u8(s.trim_forearm ? 1 : 0);
  w.u32(static_cast<std::uint32_t>(s.border_margin));
  for (const StageSettings* st : {&wrist_s, &mcp_s, &pip_s, &dip_s, &tip_s, &finger_s, &refine_s})
    w.settings(*st);
  for (const auto& t : palm_template) w.vec3(t);
  for (float a : finger_angle) w.f32(a);
  for (const auto& f : fallback)
    for (const auto& v : f) w.vec3(v);
  w.f32(pip_lateral_limit);
  write_forest(w, wrist);
  write_forest(w, mcp);
  for (int k = 0; k < 5; ++k) {
    write_forest(w, pip[k]);
    write_forest(w, dip[k]);
    write_forest(w, tip[k]);
    write_forest(w, finger[k]);
  }
  for (const Forest& f : refine) write_forest(w, f);
  for (const Forest& f : tip_refine) write_forest(w, f);
  if (extras) {
    w.u8(extras);
    if (scale_norm) write_forest(w, scale);
    if (hand_class.num_trees()) write_forest(w, hand_class);
    if (gesture.num_trees()) {
      w.settings(gesture_s);
      for (const auto& g : gesture_template)
        for (const auto& t : g) w.vec3(t);
      write_forest(w, gesture);
    }
    if (wrist_cut_mm > 0.f) w.f32(wrist_cut_mm);
  }
  w.blob(normal_tree);
  w.blob(std::vector<std::uint8_t>(info.begin(), info.end()));
  const std::uint64_t len = w.out.size();
  std::memcpy(w.out.data() + 8, &len, 8);
  const std::uint32_t crc = crc32c(w.out.data() + kHeader, w.out.size() - kHeader);
  std::memcpy(w.out.data() + 16, &crc, 4);
  return w.out;
}

PoseModel PoseModel::deserialize(const std::uint8_t* data, std::size_t size,
                                 const std::string& name) {
  if (data == nullptr || size < kHeader) throw Error(name + ": truncated pose model header");
  if (std::memcmp(data, kMagic, 4) != 0) throw Error(name + ": not a palmtree pose model (magic)");
  std::uint32_t version;
  std::uint64_t len;
  std::uint32_t crc;
  std::memcpy(&version, data + 4, 4);
  std::memcpy(&len, data + 8, 8);
  std::memcpy(&crc, data + 16, 4);
  if (version < 1 || version > kVersion)
    throw Error(name + ": unsupported pose model version " + std::to_string(version));
  if (len != size)
    throw Error(name + ": length field says " + std::to_string(len) + " bytes, file has " +
                std::to_string(size) + " (truncated or padded)");
  if (crc32c(data + kHeader, size - kHeader) != crc)
    throw Error(name + ": checksum mismatch (corrupt file)");
  Reader r(data + kHeader, size - kHeader, name);
  PoseModel m;
  m.feature = r.enum8<SplitFeatures>("feature", kMaxSplitFeatures);
  m.normal_method = r.enum8<NormalMethod>("normal_method", 1);
  m.finger_mode = r.enum8<FingerMode>("finger_mode", 2);
  m.pca.radius_mm = r.f32("pca.radius_mm", 2.f, 30.f);
  m.pca.max_depth_jump_mm = r.f32("pca.max_depth_jump_mm", 0.f, 1000.f);
  m.pca.min_neighbours = static_cast<int>(r.u32("pca.min_neighbours"));
  if (m.pca.min_neighbours < 3 || m.pca.min_neighbours > 10000)
    r.fail("pca.min_neighbours", "out of range");
  SegmentParams& s = m.segment;
  s.min_depth = r.f32("segment.min_depth", 0.f, 1e5f);
  s.max_depth = r.f32("segment.max_depth", 0.f, 1e5f);
  s.max_jump = r.f32("segment.max_jump", 0.f, 1e4f);
  s.band = r.f32("segment.band", 0.f, 1e4f);
  s.min_area = r.f32("segment.min_area", 0.f, 1e7f);
  s.hand_length = r.f32("segment.hand_length", 0.f, 1e4f);
  s.end_slice = r.f32("segment.end_slice", 0.f, 1e4f);
  s.min_pixels = static_cast<int>(r.u32("segment.min_pixels"));
  if (s.min_pixels < 0 || s.min_pixels > (1 << 24)) r.fail("segment.min_pixels", "out of range");
  s.trim_forearm = r.u8("segment.trim_forearm") != 0;
  s.border_margin = static_cast<int>(r.u32("segment.border_margin"));
  if (s.border_margin < 0 || s.border_margin > 1000)
    r.fail("segment.border_margin", "out of range");
  m.wrist_s = r.settings("wrist_settings");
  m.mcp_s = r.settings("mcp_settings");
  m.pip_s = r.settings("pip_settings");
  m.dip_s = r.settings("dip_settings");
  m.tip_s = r.settings("tip_settings");
  m.finger_s = r.settings("finger_settings");
  if (version >= 2) m.refine_s = r.settings("refine_settings");
  for (auto& t : m.palm_template) t = r.vec3("palm_template", 500.f);
  for (float& a : m.finger_angle) a = r.f32("finger_angle", -7.f, 7.f);
  for (auto& f : m.fallback)
    for (auto& v : f) v = r.vec3("fallback", 500.f);
  m.pip_lateral_limit = r.f32("pip_lateral_limit", 0.f, 100.f);
  m.wrist = read_forest(r, name, "wrist_forest");
  m.mcp = read_forest(r, name, "mcp_forest");
  for (int k = 0; k < 5; ++k) {
    m.pip[k] = read_forest(r, name, "pip_forest");
    m.dip[k] = read_forest(r, name, "dip_forest");
    m.tip[k] = read_forest(r, name, "tip_forest");
    m.finger[k] = read_forest(r, name, "finger_forest");
  }
  if (version >= 2)
    for (Forest& f : m.refine) f = read_forest(r, name, "refine_forest");
  if (version >= 3)
    for (Forest& f : m.tip_refine) f = read_forest(r, name, "tip_refine_forest");
  if (version >= 4) {
    const std::uint8_t extras = r.u8("extras");
    if (extras == 0 || extras > 15) r.fail("extras", "not 1 to 15 in a version 4 file");
    m.scale_norm = (extras & 1u) != 0;
    if (m.scale_norm) m.scale = read_forest(r, name, "scale_forest");
    if (extras & 2u) m.hand_class = read_forest(r, name, "hand_class_forest");
    if (extras & 4u) {
      m.gesture_s = r.settings("gesture_settings");
      for (auto& g : m.gesture_template)
        for (auto& t : g) t = r.vec3("gesture_template", 500.f);
      m.gesture = read_forest(r, name, "gesture_forest");
      if (m.gesture.num_joints != kNumGestures)
        r.fail("gesture_forest", "not one joint per gesture class");
    }
    if (extras & 8u) {
      m.wrist_cut_mm = r.f32("wrist_cut", 0.f, 500.f);
      if (!(m.wrist_cut_mm > 0.f)) r.fail("wrist_cut", "0 although flagged");
      if (m.hand_class.num_trees() == 0) r.fail("wrist_cut", "without a hand_class forest");
    }
  }
  if (m.finger_mode == FingerMode::kClassify && m.gesture.num_trees() == 0)
    r.fail("finger_mode", "classify without a gesture forest");
  m.normal_tree = r.blob("normal_tree");
  const auto info = r.blob("info");
  m.info.assign(info.begin(), info.end());
  if (!r.done()) throw Error(name + ": trailing bytes after the last field");
  return m;
}

void PoseModel::save(const std::string& path) const {
  const auto bytes = serialize();
  const std::string tmp = path + ".tmp";
  {
    std::ofstream f(tmp, std::ios::binary);
    if (!f) throw Error(path + ": cannot open for writing");
    f.write(reinterpret_cast<const char*>(bytes.data()),
            static_cast<std::streamsize>(bytes.size()));
    if (!f.flush()) throw Error(path + ": write failed");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) throw Error(path + ": cannot rename into place");
}

PoseModel PoseModel::load(const std::string& path) {
  const std::vector<std::uint8_t> b = read_file_bytes(path);
  return deserialize(b.data(), b.size(), path);
}

PoseModelView PoseModel::view() const {
  const PoseModel& p = *this;
  PoseModelView v;
  v.feature = p.feature;
  v.normal_method = p.normal_method;
  v.pca = p.pca;
  v.normal_tree = p.normal_tree.empty() ? nullptr : p.normal_tree.data();
  v.normal_tree_bytes = p.normal_tree.size();
  v.segment = p.segment;
  v.finger_mode = p.finger_mode;
  v.wrist = p.wrist.view();
  v.mcp = p.mcp.view();
  for (int k = 0; k < 5; ++k) {
    v.pip[k] = p.pip[k].view();
    v.dip[k] = p.dip[k].view();
    v.tip[k] = p.tip[k].view();
    v.finger[k] = p.finger[k].view();
  }
  v.palm_template = p.palm_template;
  v.finger_angle = p.finger_angle;
  v.fallback = p.fallback;
  v.pip_lateral_limit = p.pip_lateral_limit;
  v.wrist_s = p.wrist_s;
  v.mcp_s = p.mcp_s;
  v.pip_s = p.pip_s;
  v.dip_s = p.dip_s;
  v.tip_s = p.tip_s;
  v.finger_s = p.finger_s;
  for (int j = 0; j < 6; ++j)
    if (p.refine[j].num_trees()) v.refine[j] = p.refine[j].view();
  for (int k = 0; k < 5; ++k)
    if (p.tip_refine[k].num_trees()) v.tip_refine[k] = p.tip_refine[k].view();
  v.refine_s = p.refine_s;
  v.scale_norm = p.scale_norm;
  if (p.scale.num_trees()) v.scale = p.scale.view();
  if (p.hand_class.num_trees()) v.hand_class = p.hand_class.view();
  v.wrist_cut_mm = p.wrist_cut_mm;
  if (p.gesture.num_trees()) v.gesture = p.gesture.view();
  v.gesture_template = p.gesture_template;
  v.gesture_s = p.gesture_s;
  return v;
}

PoseModelFile::PoseModelFile(const std::string& path) : path_(path) {
  if (path.size() >= 4 && path.compare(path.size() - 4, 4, ".ptm") == 0) {
    bytes_ = read_aligned_file(path);
    model_ = std::make_unique<Model>();
    if (!model_->load(bytes_.data(), bytes_.size())) throw Error(path + ": " + model_->error());
  } else {
    ptpm_ = std::make_unique<LoadedPoseModel>(path);
  }
}

LoadedPoseModel::LoadedPoseModel(PoseModel m) : model_(std::move(m)) {
  const PoseModel& p = model_;
  if (p.normal_method == NormalMethod::kTree) {
    if (p.normal_tree.empty())
      throw Error("pose model: normal method is tree but no tree is stored");
    tree_ = std::make_unique<NormalTreeHandle>(p.normal_tree.data(), p.normal_tree.size(),
                                               "pose model normal tree");
  }
  view_ = p.view();
  if (!view_.validate()) throw Error("pose model: a stage forest is missing or malformed");
}

}  // namespace palmtree::train
