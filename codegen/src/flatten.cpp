#include <palmtree/codegen/flatten.h>
#include <palmtree/crc32c.h>
#include <palmtree/model.h>
#include <palmtree/palmtree_generated.h>
#include <palmtree/train/renderer.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <fstream>
#include <string>
#include <unordered_map>

namespace palmtree::codegen {

using namespace palmtree::train;

namespace {

[[noreturn]] void fail(const std::string& name, const std::string& what) {
  throw Error(name + ": " + what);
}

std::string at_node(std::uint32_t t, std::uint32_t i) {
  return " (tree " + std::to_string(t) + ", node " + std::to_string(i) + ")";
}

}  // namespace

FlatForestView FlatForest::view() const {
  FlatForestView v;
  v.nodes = nodes.data();
  v.num_nodes = static_cast<std::uint32_t>(nodes.size());
  v.tree_begin = tree_begin.data();
  v.num_trees = num_trees();
  if (exact) {
    v.features_f32 = features_f32.empty() ? nullptr : features_f32.data();
    v.num_features = static_cast<std::uint32_t>(features_f32.size());
  } else {
    v.features = features.empty() ? nullptr : features.data();
    v.num_features = static_cast<std::uint32_t>(features.size());
  }
  v.leaves = leaves.data();
  v.num_leaves = num_leaves();
  v.num_joints = num_joints;
  v.offset_step = offset_step;
  return v;
}

std::size_t FlatForest::bytes() const {
  return nodes.size() * sizeof(FlatNode) + features.size() * sizeof(FlatFeature) +
         features_f32.size() * sizeof(FlatFeatureF32) + leaves.size() * sizeof(LeafVote) +
         tree_begin.size() * sizeof(std::uint32_t);
}

FlatForest flatten_forest(const ForestView& in, const std::string& name, FlattenStats* stats,
                          const FlattenOptions& opts) {
  if (!in.validate()) fail(name, "the input forest does not validate (ForestView::validate)");
  if (in.num_trees > flat::kMaxTrees)
    fail(name, std::to_string(in.num_trees) + " trees exceed the limit of " +
                   std::to_string(flat::kMaxTrees));
  if (in.num_joints > flat::kMaxJoints)
    fail(name, std::to_string(in.num_joints) + " joints exceed the limit of " +
                   std::to_string(flat::kMaxJoints));
  if (in.num_nodes > flat::kMaxNodes)
    fail(name, std::to_string(in.num_nodes) + " nodes exceed the limit of " +
                   std::to_string(flat::kMaxNodes) + " per forest");

  FlattenStats st;
  st.nodes = in.num_nodes;
  st.leaves_in = in.num_leaves;
  // The offset step from the largest offset component.
  float max_abs = 0.0f;
  for (std::uint32_t i = 0; i < in.num_nodes; ++i) {
    const ForestNode& n = in.nodes[i];
    if (n.is_leaf()) continue;
    for (int c = 0; c < 3; ++c) {
      max_abs = std::max({max_abs, std::fabs(n.delta1[c]), std::fabs(n.delta2[c])});
    }
  }
  if (max_abs > flat::kMaxOffsetMm)
    fail(name, "probe offset " + std::to_string(max_abs) + " mm exceeds the limit of " +
                   std::to_string(flat::kMaxOffsetMm) + " mm");
  // Offsets all on the training grid (forest_train.h, kOffsetGridMm): the int16 layout on
  // that grid is exact, so it is used unless the caller asks for the lossy one.
  bool on_grid = !opts.quantise;
  for (std::uint32_t i = 0; on_grid && i < in.num_nodes; ++i) {
    std::int16_t q[6];
    on_grid = in.nodes[i].is_leaf() || offsets_on_grid(in.nodes[i], q);
  }
  const float step = on_grid          ? kOffsetGridMm
                     : max_abs > 0.0f ? max_abs / static_cast<float>(flat::kOffsetSteps)
                                      : 1.0f / flat::kOffsetSteps;
  const bool exact = !opts.quantise && !on_grid;
  st.offset_step = exact ? 0.0f : step;
  st.max_offset_abs = max_abs;

  FlatForest out;
  out.num_joints = in.num_joints;
  out.exact = exact;
  out.offset_step = exact ? 0.0f : step;
  out.nodes.resize(in.num_nodes);
  out.tree_begin.assign(in.tree_begin, in.tree_begin + in.num_trees + 1);

  const std::size_t vote_bytes = sizeof(LeafVote) * in.num_joints;
  std::unordered_map<std::string, std::uint32_t> leaf_ids;
  auto quantise = [&](float d, std::uint32_t t, std::uint32_t i) -> std::int16_t {
    const long q = std::lround(d / step);
    if (q < -flat::kOffsetSteps || q > flat::kOffsetSteps)
      fail(name, "offset quantisation out of range" + at_node(t, i));
    const float err = std::fabs(static_cast<float>(q) * step - d);
    // |err| <= step / 2 plus the rounding of the float product q * step (2^-22 |d|).
    if (err > 0.5f * step + 2.4e-7f * std::fabs(d) + 1e-9f)
      fail(name, "offset quantisation error " + std::to_string(err) + " mm above the bound" +
                     at_node(t, i));
    st.max_offset_error_mm = std::max(st.max_offset_error_mm, err);
    return static_cast<std::int16_t>(q);
  };

  for (std::uint32_t t = 0; t < in.num_trees; ++t) {
    const std::uint32_t b = in.tree_begin[t], e = in.tree_begin[t + 1];
    // Depth by a pre-order walk (the ForestView is pre-order already: left child next).
    std::vector<std::uint32_t> right_stack;
    std::uint32_t depth_at = 0;
    std::vector<std::uint32_t> depth(e - b, 0);
    for (std::uint32_t i = b; i < e; ++i) {
      const ForestNode& n = in.nodes[i];
      const std::uint32_t d = depth[i - b];
      depth_at = std::max(depth_at, d);
      FlatNode& o = out.nodes[i];
      if (n.is_leaf()) {
        const LeafVote* lv = in.leaf(n.right);
        for (std::uint32_t k = 0; k < in.num_joints; ++k) {
          for (int c = 0; c < 3; ++c)
            if (!(std::fabs(lv[k].offset[c]) <= flat::kMaxVoteMm))
              fail(name, "leaf vote offset beyond " + std::to_string(flat::kMaxVoteMm) + " mm" +
                             at_node(t, i));
          if (!(lv[k].weight >= 0.0f && lv[k].weight <= 1.0f))
            fail(name, "leaf vote weight not in [0, 1]" + at_node(t, i));
        }
        std::string key(reinterpret_cast<const char*>(lv), vote_bytes);
        auto [it, inserted] =
            leaf_ids.try_emplace(std::move(key), static_cast<std::uint32_t>(leaf_ids.size()));
        if (inserted) out.leaves.insert(out.leaves.end(), lv, lv + in.num_joints);
        o.index = it->second;
        o.link = flat::kLeafBit;
        continue;
      }
      if (d >= flat::kMaxDepth)
        fail(name, "tree deeper than the limit of " + std::to_string(flat::kMaxDepth) +
                       " split levels" + at_node(t, i));
      if (!(std::fabs(n.threshold) <= flat::kMaxThreshold))
        fail(name, "threshold " + std::to_string(n.threshold) + " beyond the limit of 1e6" +
                       at_node(t, i));
      const std::uint32_t off = n.right - i;
      if (off > flat::kOffsetMask) fail(name, "right-child offset too large" + at_node(t, i));
      depth[i + 1 - b] = d + 1;
      depth[n.right - b] = d + 1;
      o.link = (static_cast<std::uint32_t>(n.kind) << flat::kKindShift) | off;
      if (exact) {
        FlatFeatureF32 f{};
        for (int c = 0; c < 3; ++c) {
          f.d1[c] = n.delta1[c];
          f.d2[c] = n.delta2[c];
        }
        f.threshold = n.threshold;
        o.index = static_cast<std::uint32_t>(out.features_f32.size());
        out.features_f32.push_back(f);
      } else {
        FlatFeature f{};
        for (int c = 0; c < 3; ++c) {
          f.d1[c] = quantise(n.delta1[c], t, i);
          f.d2[c] = quantise(n.delta2[c], t, i);
        }
        f.threshold = n.threshold;
        o.index = static_cast<std::uint32_t>(out.features.size());
        out.features.push_back(f);
      }
      ++st.splits;
    }
    st.max_depth = std::max(st.max_depth, depth_at);
  }
  st.leaves_out = out.num_leaves();
  std::uint32_t where = 0;
  if (const char* why = out.view().check(&where))
    fail(name, std::string("flattened forest fails its check: ") + why + " (index " +
                   std::to_string(where) + ")");
  if (stats != nullptr) *stats = st;
  return out;
}

Forest dequantised_forest(const FlatForest& f) {
  const FlatForestView v = f.view();
  Forest out;
  out.num_joints = f.num_joints;
  out.tree_begin.assign(f.tree_begin.begin(), f.tree_begin.end());
  out.leaves.assign(f.leaves.begin(), f.leaves.end());
  out.nodes.resize(f.nodes.size());
  for (std::size_t i = 0; i < f.nodes.size(); ++i) {
    const FlatNode& n = f.nodes[i];
    ForestNode& o = out.nodes[i];
    std::memset(&o, 0, sizeof(o));
    if (n.is_leaf()) {
      o.kind = kLeafNode;
      o.right = n.index;
      continue;
    }
    if (f.exact) {
      const FlatFeatureF32& ft = f.features_f32[n.index];
      for (int c = 0; c < 3; ++c) {
        o.delta1[c] = ft.d1[c];
        o.delta2[c] = ft.d2[c];
      }
      o.threshold = ft.threshold;
    } else {
      const FlatFeature& ft = f.features[n.index];
      for (int c = 0; c < 3; ++c) {
        o.delta1[c] = v.dequantise(ft.d1[c]);
        o.delta2[c] = v.dequantise(ft.d2[c]);
      }
      o.threshold = ft.threshold;
    }
    o.right = static_cast<std::uint32_t>(i) + n.right_offset();
    o.kind = static_cast<std::uint8_t>(n.kind());
  }
  return out;
}

FlatPoseModel::FlatPoseModel(const PoseModel& m, const FlattenOptions& opts) : view_(m.view()) {
  int slot = 0;
  auto one = [&](const Forest& f, FlatForest& out, StageForest& sf, const std::string& name) {
    if (f.num_trees() == 0) {
      sf = StageForest{};
      return;
    }
    FlattenStats st;
    out = flatten_forest(f.view(), name + " forest", &st, opts);
    views_[static_cast<std::size_t>(slot)] = out.view();
    sf = StageForest(&views_[static_cast<std::size_t>(slot)]);
    ++slot;
    entries_.push_back({name, &out, st});
  };
  one(m.wrist, wrist_, view_.wrist, "wrist");
  one(m.mcp, mcp_, view_.mcp, "mcp");
  for (int k = 0; k < 5; ++k) {
    const std::string d = std::to_string(k);
    one(m.pip[k], pip_[k], view_.pip[k], "pip" + d);
    one(m.dip[k], dip_[k], view_.dip[k], "dip" + d);
    one(m.tip[k], tip_[k], view_.tip[k], "tip" + d);
    one(m.finger[k], finger_[k], view_.finger[k], "finger" + d);
  }
  for (int j = 0; j < 6; ++j)
    one(m.refine[j], refine_[j], view_.refine[j], "refine" + std::to_string(j));
  for (int k = 0; k < 5; ++k)
    one(m.tip_refine[k], tip_refine_[k], view_.tip_refine[k], "tip_refine" + std::to_string(k));
  one(m.scale, scale_, view_.scale, "scale");
  one(m.hand_class, hand_class_, view_.hand_class, "hand_class");
  one(m.gesture, gesture_, view_.gesture, "gesture");
  view_.scale_norm = m.scale_norm;
}

namespace {

flatbuffers::Offset<fb::Forest> write_forest(flatbuffers::FlatBufferBuilder& b,
                                             const FlatForest* f) {
  if (f == nullptr) return fb::CreateForest(b);
  // Every array 16-byte aligned (structs of 16 bytes are by their own alignment).
  b.ForceVectorAlignment(f->tree_begin.size(), sizeof(std::uint32_t), flat::kAlign);
  const auto tb = b.CreateVector(f->tree_begin.data(), f->tree_begin.size());
  b.ForceVectorAlignment(f->nodes.size(), sizeof(FlatNode), flat::kAlign);
  const auto nodes =
      b.CreateVectorOfStructs(reinterpret_cast<const fb::Node*>(f->nodes.data()), f->nodes.size());
  flatbuffers::Offset<flatbuffers::Vector<const fb::FeatureQ*>> fq = 0;
  flatbuffers::Offset<flatbuffers::Vector<const fb::FeatureF32*>> ff = 0;
  if (f->exact) {
    if (!f->features_f32.empty())
      ff = b.CreateVectorOfStructs(reinterpret_cast<const fb::FeatureF32*>(f->features_f32.data()),
                                   f->features_f32.size());
  } else if (!f->features.empty()) {
    fq = b.CreateVectorOfStructs(reinterpret_cast<const fb::FeatureQ*>(f->features.data()),
                                 f->features.size());
  }
  const auto leaves = b.CreateVectorOfStructs(reinterpret_cast<const fb::Vote*>(f->leaves.data()),
                                              f->leaves.size());
  return fb::CreateForest(b, f->num_joints, f->offset_step, tb, nodes, fq, ff, leaves);
}

fb::StageSettings settings(const StageSettings& s) {
  return fb::StageSettings(s.max_points, s.bandwidth_mm, s.radius_mm);
}

}  // namespace

AlignedVector<std::uint8_t> write_ptm(const PoseModel& m, const FlatPoseModel& flat,
                                      const Intrinsics& K) {
  flatbuffers::FlatBufferBuilder b(1 << 20);
  const auto wrist = write_forest(b, flat.wrist());
  const auto mcp = write_forest(b, flat.mcp());
  std::vector<flatbuffers::Offset<fb::Forest>> pip, dip, tip, finger;
  for (int k = 0; k < 5; ++k) {
    pip.push_back(write_forest(b, flat.pip(k)));
    dip.push_back(write_forest(b, flat.dip(k)));
    tip.push_back(write_forest(b, flat.tip(k)));
    finger.push_back(write_forest(b, flat.finger(k)));
  }
  const auto pipv = b.CreateVector(pip), dipv = b.CreateVector(dip), tipv = b.CreateVector(tip),
             fingerv = b.CreateVector(finger);
  // The refinement's fields only when the model has it (a model without it: the same bytes as
  // before the fields existed).
  flatbuffers::Offset<flatbuffers::Vector<flatbuffers::Offset<fb::Forest>>> refinev = 0;
  if (flat.refine(0) != nullptr) {
    std::vector<flatbuffers::Offset<fb::Forest>> refine;
    for (int j = 0; j < 6; ++j) refine.push_back(write_forest(b, flat.refine(j)));
    refinev = b.CreateVector(refine);
  }
  flatbuffers::Offset<flatbuffers::Vector<flatbuffers::Offset<fb::Forest>>> tiprefinev = 0;
  if (flat.tip_refine(0) != nullptr) {
    std::vector<flatbuffers::Offset<fb::Forest>> tips;
    for (int k = 0; k < 5; ++k) tips.push_back(write_forest(b, flat.tip_refine(k)));
    tiprefinev = b.CreateVector(tips);
  }
  flatbuffers::Offset<fb::Forest> scalef = 0;  // only with scale normalisation (same bytes)
  if (flat.scale() != nullptr) scalef = write_forest(b, flat.scale());
  flatbuffers::Offset<fb::Forest> classf = 0;
  if (flat.hand_class() != nullptr) classf = write_forest(b, flat.hand_class());
  // The gestures' fields only when the model has them (same bytes without).
  flatbuffers::Offset<fb::Forest> gesturef = 0;
  flatbuffers::Offset<flatbuffers::Vector<const fb::Vec3*>> gesturet = 0;
  if (flat.gesture() != nullptr) {
    gesturef = write_forest(b, flat.gesture());
    std::vector<fb::Vec3> t;
    for (const auto& g : m.gesture_template)
      for (const auto& p : g) t.emplace_back(p.x(), p.y(), p.z());
    gesturet = b.CreateVectorOfStructs(t);
  }
  flatbuffers::Offset<flatbuffers::Vector<std::uint8_t>> nt = 0;
  if (!m.normal_tree.empty()) {
    b.ForceVectorAlignment(m.normal_tree.size(), 1, ptm::kAlign);
    nt = b.CreateVector(m.normal_tree.data(), m.normal_tree.size());
  }
  std::vector<fb::Vec3> palm, fallback;
  for (const auto& p : m.palm_template) palm.emplace_back(p.x(), p.y(), p.z());
  for (const auto& f : m.fallback)
    for (const auto& p : f) fallback.emplace_back(p.x(), p.y(), p.z());
  const auto palmv = b.CreateVectorOfStructs(palm);
  const auto fallbackv = b.CreateVectorOfStructs(fallback);
  const auto anglev = b.CreateVector(m.finger_angle.data(), m.finger_angle.size());
  const auto info = b.CreateString(m.info);
  const fb::PcaParams pca(m.pca.radius_mm, m.pca.max_depth_jump_mm, m.pca.min_neighbours);
  const SegmentParams& s = m.segment;
  const fb::SegmentParams seg(s.min_depth, s.max_depth, s.max_jump, s.band, s.min_area,
                              s.min_pixels, s.trim_forearm, s.hand_length, s.end_slice,
                              s.border_margin);
  const fb::StageSettings ws = settings(m.wrist_s), ms = settings(m.mcp_s), ps = settings(m.pip_s),
                          ds = settings(m.dip_s), ts = settings(m.tip_s), fs = settings(m.finger_s),
                          rs = settings(m.refine_s), gs = settings(m.gesture_s);
  const fb::CameraIntrinsics cam(K.fx, K.fy, K.cx, K.cy, K.width, K.height);
  const auto root = fb::CreateModel(
      b, ptm::kSchemaVersion, static_cast<std::uint8_t>(m.feature),
      static_cast<std::uint8_t>(m.normal_method), static_cast<std::uint8_t>(m.finger_mode), &pca,
      &seg, &ws, &ms, &ps, &ds, &ts, &fs, palmv, anglev, fallbackv, m.pip_lateral_limit, &cam,
      wrist, mcp, pipv, dipv, tipv, fingerv, nt, info,
      refinev.IsNull() && tiprefinev.IsNull() ? nullptr : &rs, refinev, tiprefinev, m.scale_norm,
      scalef, classf, gesturef.IsNull() ? nullptr : &gs, gesturet, gesturef);
  b.Finish(root, fb::ModelIdentifier());
  const std::size_t n = b.GetSize();
  if (n % ptm::kAlign != 0) throw Error("ptm: flatbuffer size not a multiple of 16 (internal)");
  AlignedVector<std::uint8_t> out(ptm::kHeaderBytes + n, 0);
  std::memcpy(out.data(), ptm::kMagic, 4);
  const std::uint32_t version = ptm::kHeaderVersion;
  const auto off = static_cast<std::uint32_t>(ptm::kHeaderBytes);
  std::memcpy(out.data() + 4, &version, 4);
  std::memcpy(out.data() + 20, &off, 4);
  std::memcpy(out.data() + ptm::kHeaderBytes, b.GetBufferPointer(), n);
  seal_ptm(out);
  return out;
}

void seal_ptm(AlignedVector<std::uint8_t>& image) {
  if (image.size() < ptm::kHeaderBytes) throw Error("ptm: image shorter than its header");
  const std::uint64_t len = image.size();
  std::memcpy(image.data() + 8, &len, 8);
  const std::uint32_t crc =
      crc32c(image.data() + ptm::kHeaderBytes, image.size() - ptm::kHeaderBytes);
  std::memcpy(image.data() + 16, &crc, 4);
}

PoseComparison compare_pipelines(const PoseModelView& a, const PoseModelView& b, int frames,
                                 std::uint64_t seed) {
  const SynthConfig cfg;
  PosePipeline pa, pb;
  if (!pa.init(a, cfg.K.width, cfg.K.height)) throw Error("compare: model a does not initialise");
  if (!pb.init(b, cfg.K.width, cfg.K.height)) throw Error("compare: model b does not initialise");
  const SynthGenerator gen(cfg, seed);
  PoseComparison c;
  double sum = 0.0;
  for (int i = 0; i < frames; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    const PoseResult ra = pa.estimate(f.view());
    const PoseResult rb = pb.estimate(f.view());
    ++c.frames;
    if (ra.found != rb.found) {
      ++c.found_mismatch;
      continue;
    }
    if (!ra.found) continue;
    ++c.found;
    for (int j = 0; j < kNumJoints; ++j) {
      const float d = (ra.joints[j] - rb.joints[j]).norm();
      sum += d;
      if (d > c.max_move_mm || c.worst_frame < 0) {
        c.max_move_mm = std::max(c.max_move_mm, d);
        c.worst_frame = i;
        c.worst_joint = j;
      }
    }
  }
  c.mean_move_mm = c.found > 0 ? static_cast<float>(sum / (21.0 * c.found)) : 0.f;
  return c;
}

}  // namespace palmtree::codegen
