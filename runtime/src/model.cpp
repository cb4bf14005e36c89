#include <palmtree/crc32c.h>
#include <palmtree/flat_forest.h>
#include <palmtree/model.h>
#include <palmtree/normal_tree.h>
#include <palmtree/palmtree_generated.h>
#include <palmtree/pipeline.h>

#include <cmath>
#include <cstdarg>
#include <cstdio>
#include <cstring>
#include <new>

namespace palmtree {

namespace {

static_assert(sizeof(fb::Node) == sizeof(FlatNode));
static_assert(sizeof(fb::FeatureQ) == sizeof(FlatFeature) && alignof(fb::FeatureQ) == 16);
static_assert(sizeof(fb::FeatureF32) == sizeof(FlatFeatureF32) && alignof(fb::FeatureF32) == 16);
static_assert(sizeof(fb::Vote) == sizeof(LeafVote) && alignof(fb::Vote) == 16);
static_assert(sizeof(fb::Vec3) == 12);
static_assert(sizeof(fb::VoteQ) == sizeof(CompactVote));

bool in_range(float v, float lo, float hi) { return std::isfinite(v) && v >= lo && v <= hi; }

bool aligned(const void* p, std::size_t a) { return reinterpret_cast<std::uintptr_t>(p) % a == 0; }

template <class T>
T read_le(const std::uint8_t* p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  return v;
}

// Maps one stored forest onto `out`. Returns nullptr (fine; *present says whether the stage
// has a forest) or a static message; *where gets the offending index.
// A compact forest (Forest.units) or a dense one (Forest.words); `version`: the file's schema
// version (compact needs 2 or more, dense 3).
const char* map_packed(const fb::Forest* f, FlatForestView* out, std::uint32_t version,
                       std::uint32_t* where) {
  const auto* tb = f->tree_begin();
  const auto* units = f->units();
  const auto* words = f->words();
  const auto* votes = f->votes();
  const auto* class_votes = f->class_votes();
  const bool dense = words != nullptr && words->size() != 0;
  if (dense && version < ptm::kSchemaVersionDense)
    return "dense words in a schema version 1 or 2 file (needs version 3)";
  if (!dense && version < ptm::kSchemaVersionCompact)
    return "compact units in a schema version 1 file (needs version 2)";
  if ((f->nodes() != nullptr && f->nodes()->size() != 0) ||
      (f->leaves() != nullptr && f->leaves()->size() != 0) ||
      (f->features_q() != nullptr && f->features_q()->size() != 0) ||
      (f->features_f32() != nullptr && f->features_f32()->size() != 0) ||
      (dense && units != nullptr && units->size() != 0))
    return "compact units or dense words together with nodes, features, leaves or each other";
  if (tb == nullptr || tb->size() < 2 || tb->size() - 1 > flat::kMaxTrees)
    return "tree_begin: tree count not in [1, 64]";
  if (dense) {
    if (words->size() > flat::kMaxNodes) return "words: more than 2^28";
  } else {
    if (units->size() % 4 != 0) return "units: count not a multiple of 4 (8-byte units)";
    if (units->size() / 4 > flat::kMaxNodes) return "units: more than 2^28";
  }
  const std::uint32_t nj = f->num_joints();
  if (nj == 0 || nj > flat::kMaxJoints) return "num_joints not in [1, 64]";
  const bool has_votes = votes != nullptr && votes->size() != 0;
  const bool has_class = class_votes != nullptr && class_votes->size() != 0;
  if (has_votes && votes->size() % nj != 0) return "votes: count not a multiple of num_joints";
  if (has_votes && votes->size() / nj != f->num_leaves())
    return "votes: count not num_leaves * num_joints";
  if (has_class && (!dense || has_votes)) return "class_votes: without dense words or with votes";
  if (has_class && (class_votes->size() % nj != 0 || class_votes->size() / nj != f->num_leaves()))
    return "class_votes: count not num_leaves * num_joints";
  if (f->kind() > static_cast<std::uint8_t>(FeatureKind::kNormalDirection))
    return "kind: unknown feature kind";
  const void* array = dense ? static_cast<const void*>(words->Data()) : units->Data();
  if (!aligned(tb->Data(), 4) || !aligned(array, 16) ||
      (has_votes && !aligned(votes->Data(), 16)) ||
      (has_class && !aligned(class_votes->Data(), 16)))
    return "an array is not aligned in the image (units, words and votes 16 bytes)";
  out->tree_begin = reinterpret_cast<const std::uint32_t*>(tb->Data());
  out->num_trees = tb->size() - 1;
  if (dense) {
    out->words = reinterpret_cast<const std::uint32_t*>(words->Data());
    out->num_words = words->size();
  } else {
    out->units = reinterpret_cast<const std::uint16_t*>(units->Data());
    out->num_units = units->size() / 4;
  }
  out->num_nodes = f->num_nodes();
  out->num_leaves = f->num_leaves();
  out->num_joints = nj;
  out->kind = static_cast<FeatureKind>(f->kind());
  out->offset_step = f->offset_step_mm();
  out->threshold_step = f->threshold_step();
  out->vote_step = f->vote_step_mm();
  out->votes = has_votes ? reinterpret_cast<const CompactVote*>(votes->Data()) : nullptr;
  out->class_votes =
      has_class ? reinterpret_cast<const std::uint16_t*>(class_votes->Data()) : nullptr;
  out->class_unit = f->class_unit();
  return out->check(where);
}

const char* map_forest(const fb::Forest* f, FlatForestView* out, bool* present,
                       std::uint32_t* where, std::uint32_t version) {
  *present = false;
  *where = 0;
  *out = FlatForestView{};
  if (f == nullptr) return nullptr;
  if ((f->units() != nullptr && f->units()->size() != 0) ||
      (f->words() != nullptr && f->words()->size() != 0)) {
    *present = true;
    return map_packed(f, out, version, where);
  }
  if ((f->votes() != nullptr && f->votes()->size() != 0) ||
      (f->class_votes() != nullptr && f->class_votes()->size() != 0))
    return "votes without compact units or dense words";
  const auto* tb = f->tree_begin();
  const auto* nodes = f->nodes();
  const auto* leaves = f->leaves();
  const auto* fq = f->features_q();
  const auto* ff = f->features_f32();
  if (tb == nullptr || tb->size() == 0) {
    if ((nodes != nullptr && nodes->size() != 0) || (leaves != nullptr && leaves->size() != 0))
      return "tree_begin missing but nodes or leaves present";
    return nullptr;  // an unused stage
  }
  *present = true;
  if (tb->size() < 2 || tb->size() - 1 > flat::kMaxTrees)
    return "tree_begin: tree count not in [1, 64]";
  if (nodes == nullptr || nodes->size() == 0) return "nodes: missing";
  if (nodes->size() > flat::kMaxNodes) return "nodes: more than 2^28";
  if (leaves == nullptr || leaves->size() == 0) return "leaves: missing";
  const std::uint32_t nj = f->num_joints();
  if (nj == 0 || nj > flat::kMaxJoints) return "num_joints not in [1, 64]";
  if (leaves->size() % nj != 0) return "leaves: count not a multiple of num_joints";
  if (leaves->size() / nj > flat::kMaxNodes) return "leaves: more than 2^28 leaves";
  const bool has_q = fq != nullptr && fq->size() != 0;
  const bool has_f = ff != nullptr && ff->size() != 0;
  if (has_q && has_f) return "both features_q and features_f32 present";
  if ((has_q ? fq->size() : 0u) > flat::kMaxNodes || (has_f ? ff->size() : 0u) > flat::kMaxNodes)
    return "features: more than 2^28";
  if (!aligned(tb->Data(), 4) || !aligned(nodes->Data(), 8) || !aligned(leaves->Data(), 16) ||
      (has_q && !aligned(fq->Data(), 16)) || (has_f && !aligned(ff->Data(), 16)))
    return "an array is not aligned in the image (nodes 8, features and leaves 16 bytes)";
  out->tree_begin = reinterpret_cast<const std::uint32_t*>(tb->Data());
  out->num_trees = tb->size() - 1;
  out->nodes = reinterpret_cast<const FlatNode*>(nodes->Data());
  out->num_nodes = nodes->size();
  out->leaves = reinterpret_cast<const LeafVote*>(leaves->Data());
  out->num_leaves = leaves->size() / nj;
  out->num_joints = nj;
  out->offset_step = f->offset_step_mm();
  if (has_q) {
    out->features = reinterpret_cast<const FlatFeature*>(fq->Data());
    out->num_features = fq->size();
  } else if (has_f) {
    out->features_f32 = reinterpret_cast<const FlatFeatureF32*>(ff->Data());
    out->num_features = ff->size();
  }
  return out->check(where);
}

// Strips the "forest: " prefix of FlatForestView::check's messages.
const char* bare(const char* msg) {
  constexpr char kPrefix[] = "forest: ";
  return std::strncmp(msg, kPrefix, sizeof(kPrefix) - 1) == 0 ? msg + sizeof(kPrefix) - 1 : msg;
}

StageSettings settings(const fb::StageSettings& s) {
  StageSettings o;
  o.max_points = s.max_points();
  o.bandwidth_mm = s.bandwidth_mm();
  o.radius_mm = s.radius_mm();
  return o;
}

bool settings_ok(const StageSettings& s) {
  return s.max_points >= 1 && s.max_points <= (1 << 16) &&
         in_range(s.bandwidth_mm, 0.01f, 1000.f) && in_range(s.radius_mm, 0.f, 1000.f);
}

}  // namespace

// wrist, mcp, then per finger pip, dip, tip, finger; refine, tip_refine, scale, hand_class,
// gesture.
struct Model::Impl {
  std::array<FlatForestView, 2 + 4 * 5 + 6 + 5 + 3> forests{};
  PoseModelView view{};
};

Model::Model() {
  static_assert(sizeof(Impl) <= kImplBytes, "Model::kImplBytes is too small for Model::Impl");
  static_assert(alignof(Impl) <= 16, "Model::Impl needs more than 16-byte alignment");
  new (impl_) Impl();
}
Model::~Model() { impl().~Impl(); }
Model::Impl& Model::impl() { return *std::launder(reinterpret_cast<Impl*>(impl_)); }
const Model::Impl& Model::impl() const {
  return *std::launder(reinterpret_cast<const Impl*>(impl_));
}
const PoseModelView& Model::view() const { return impl().view; }

bool Model::fail(const char* fmt, ...) {
  va_list ap;
  va_start(ap, fmt);
  std::vsnprintf(error_, sizeof(error_), fmt, ap);
  va_end(ap);
  impl().forests = {};
  impl().view = PoseModelView{};
  intrinsics_ = Intrinsics{};
  info_ = nullptr;
  info_bytes_ = 0;
  loaded_ = false;
  return false;
}

bool Model::load(const std::uint8_t* data, std::size_t size) {
  loaded_ = false;
  error_[0] = '\0';
  impl().forests = {};
  impl().view = PoseModelView{};
  if (data == nullptr) return fail("model: no data (null pointer)");
  if (!aligned(data, ptm::kAlign))
    return fail(
        "model: data at address %p is not 16-byte aligned; the model is used in place, so load "
        "it into 16-byte aligned memory (alignas(16) arrays, aligned allocation)",
        static_cast<const void*>(data));
  if (size < ptm::kHeaderBytes)
    return fail("model: truncated: %zu bytes, the header alone has %zu", size, ptm::kHeaderBytes);
  if (std::memcmp(data, ptm::kMagic, 4) != 0)
    return fail("model header: magic is not \"PTMF\" (not a palmtree .ptm model)");
  const auto version = read_le<std::uint32_t>(data + 4);
  const auto length = read_le<std::uint64_t>(data + 8);
  const auto crc = read_le<std::uint32_t>(data + 16);
  const auto fb_offset = read_le<std::uint32_t>(data + 20);
  const auto reserved = read_le<std::uint64_t>(data + 24);
  if (version != ptm::kHeaderVersion)
    return fail("model header: version %u not supported (this runtime reads %u)", version,
                ptm::kHeaderVersion);
  if (length != size)
    return fail(
        "model header: length field says %llu bytes but %zu were given (truncated or "
        "padded)",
        static_cast<unsigned long long>(length), size);
  if (size > ptm::kMaxBytes) return fail("model header: length %zu beyond 2 GiB", size);
  if (fb_offset != ptm::kHeaderBytes)
    return fail("model header: flatbuffer offset %u, expected 32", fb_offset);
  if (reserved != 0) return fail("model header: reserved bytes 24..31 not zero");
  const std::uint32_t actual = crc32c(data + ptm::kHeaderBytes, size - ptm::kHeaderBytes);
  if (actual != crc)
    return fail("model: CRC-32C mismatch (header says %08x, content has %08x): corrupt file", crc,
                actual);

  const std::uint8_t* buf = data + ptm::kHeaderBytes;
  const std::size_t n = size - ptm::kHeaderBytes;
  if (n < 8 || !flatbuffers::BufferHasIdentifier(buf, fb::ModelIdentifier()))
    return fail("model: flatbuffer file identifier is not \"PTM1\"");
  flatbuffers::Verifier verifier(buf, n, 64, 100000);
  if (!fb::VerifyModelBuffer(verifier))
    return fail(
        "model: the flatbuffer does not verify (flatbuffers Verifier: offsets, sizes or "
        "alignment out of bounds)");
  const fb::Model* m = fb::GetModel(buf);
  const std::uint32_t schema = m->schema_version();
  if (schema < ptm::kSchemaVersion || schema > ptm::kSchemaVersionDense)
    return fail("model field schema_version: %u not supported (this runtime reads %u to %u)",
                schema, ptm::kSchemaVersion, ptm::kSchemaVersionDense);

  PoseModelView& v = impl().view;
  if (m->feature() > kMaxSplitFeatures)
    return fail("model field feature: unknown value %u", m->feature());
  if (m->normal_method() > 1)
    return fail("model field normal_method: unknown value %u", m->normal_method());
  if (m->finger_mode() > 2)
    return fail("model field finger_mode: unknown value %u", m->finger_mode());
  v.feature = static_cast<SplitFeatures>(m->feature());
  v.normal_method = static_cast<NormalMethod>(m->normal_method());
  v.finger_mode = static_cast<FingerMode>(m->finger_mode());

  const fb::PcaParams* pca = m->pca();
  if (pca == nullptr) return fail("model field pca: missing");
  v.pca.radius_mm = pca->radius_mm();
  v.pca.max_depth_jump_mm = pca->max_depth_jump_mm();
  v.pca.min_neighbours = pca->min_neighbours();
  if (!in_range(v.pca.radius_mm, 2.f, 30.f))
    return fail("model field pca.radius_mm: not in [2, 30]");
  if (!in_range(v.pca.max_depth_jump_mm, 0.f, 1000.f))
    return fail("model field pca.max_depth_jump_mm: not in [0, 1000]");
  if (v.pca.min_neighbours < 3 || v.pca.min_neighbours > 10000)
    return fail("model field pca.min_neighbours: not in [3, 10000]");

  const fb::SegmentParams* sp = m->segment();
  if (sp == nullptr) return fail("model field segment: missing");
  SegmentParams& s = v.segment;
  s.min_depth = sp->min_depth();
  s.max_depth = sp->max_depth();
  s.max_jump = sp->max_jump();
  s.band = sp->band();
  s.min_area = sp->min_area();
  s.min_pixels = sp->min_pixels();
  s.trim_forearm = sp->trim_forearm();
  s.hand_length = sp->hand_length();
  s.end_slice = sp->end_slice();
  s.border_margin = sp->border_margin();
  if (!in_range(s.min_depth, 0.f, 1e5f))
    return fail("model field segment.min_depth: not in [0, 1e5]");
  if (!in_range(s.max_depth, 0.f, 1e5f))
    return fail("model field segment.max_depth: not in [0, 1e5]");
  if (!in_range(s.max_jump, 0.f, 1e4f))
    return fail("model field segment.max_jump: not in [0, 1e4]");
  if (!in_range(s.band, 0.f, 1e4f)) return fail("model field segment.band: not in [0, 1e4]");
  if (!in_range(s.min_area, 0.f, 1e7f))
    return fail("model field segment.min_area: not in [0, 1e7]");
  if (!in_range(s.hand_length, 0.f, 1e4f))
    return fail("model field segment.hand_length: not in [0, 1e4]");
  if (!in_range(s.end_slice, 0.f, 1e4f))
    return fail("model field segment.end_slice: not in [0, 1e4]");
  if (s.min_pixels < 0 || s.min_pixels > (1 << 24))
    return fail("model field segment.min_pixels: not in [0, 2^24]");
  if (s.border_margin < 0 || s.border_margin > 1000)
    return fail("model field segment.border_margin: not in [0, 1000]");

  struct NamedSettings {
    const fb::StageSettings* in;
    StageSettings* out;
    const char* name;
  };
  const NamedSettings all[] = {{m->wrist_settings(), &v.wrist_s, "wrist_settings"},
                               {m->mcp_settings(), &v.mcp_s, "mcp_settings"},
                               {m->pip_settings(), &v.pip_s, "pip_settings"},
                               {m->dip_settings(), &v.dip_s, "dip_settings"},
                               {m->tip_settings(), &v.tip_s, "tip_settings"},
                               {m->finger_settings(), &v.finger_s, "finger_settings"}};
  for (const NamedSettings& ns : all) {
    if (ns.in == nullptr) return fail("model field %s: missing", ns.name);
    *ns.out = settings(*ns.in);
    if (!settings_ok(*ns.out))
      return fail(
          "model field %s: max_points not in [1, 65536], bandwidth_mm not in [0.01, 1000] "
          "or radius_mm not in [0, 1000]",
          ns.name);
  }

  const auto* pt = m->palm_template();
  if (pt == nullptr || pt->size() != 6) return fail("model field palm_template: not 6 points");
  for (flatbuffers::uoffset_t i = 0; i < 6; ++i) {
    const fb::Vec3* p = pt->Get(i);
    v.palm_template[i] = Eigen::Vector3f(p->x(), p->y(), p->z());
    if (!in_range(p->x(), -500.f, 500.f) || !in_range(p->y(), -500.f, 500.f) ||
        !in_range(p->z(), -500.f, 500.f))
      return fail("model field palm_template[%u]: not finite within 500 mm", i);
  }
  const auto* fa = m->finger_angle();
  if (fa == nullptr || fa->size() != 5) return fail("model field finger_angle: not 5 values");
  for (flatbuffers::uoffset_t i = 0; i < 5; ++i) {
    v.finger_angle[i] = fa->Get(i);
    if (!in_range(v.finger_angle[i], -7.f, 7.f))
      return fail("model field finger_angle[%u]: not in [-7, 7] rad", i);
  }
  const auto* fbk = m->fallback();
  if (fbk == nullptr || fbk->size() != 15) return fail("model field fallback: not 15 offsets");
  for (flatbuffers::uoffset_t i = 0; i < 15; ++i) {
    const fb::Vec3* p = fbk->Get(i);
    if (!in_range(p->x(), -500.f, 500.f) || !in_range(p->y(), -500.f, 500.f) ||
        !in_range(p->z(), -500.f, 500.f))
      return fail("model field fallback[%u]: not finite within 500 mm", i);
    v.fallback[i / 3][i % 3] = Eigen::Vector3f(p->x(), p->y(), p->z());
  }
  v.pip_lateral_limit = m->pip_lateral_limit();
  if (!in_range(v.pip_lateral_limit, 0.f, 100.f))
    return fail("model field pip_lateral_limit: not in [0, 100]");

  const fb::CameraIntrinsics* K = m->default_intrinsics();
  if (K == nullptr) return fail("model field default_intrinsics: missing");
  if (!in_range(K->fx(), 1e-3f, 1e5f) || !in_range(K->fy(), 1e-3f, 1e5f) ||
      !in_range(K->cx(), -1e5f, 1e5f) || !in_range(K->cy(), -1e5f, 1e5f) || K->width() < 1 ||
      K->width() > 8192 || K->height() < 1 || K->height() > 8192)
    return fail(
        "model field default_intrinsics: focal lengths not in (0, 1e5], principal point "
        "not finite or size not in [1, 8192]");
  intrinsics_ = Intrinsics{K->fx(), K->fy(), K->cx(), K->cy(), K->width(), K->height()};

  // Forests: (name, stored forest, stage slot, joints it must have, required).
  const bool progressive = v.finger_mode == FingerMode::kProgressive;
  const bool whole = v.finger_mode == FingerMode::kWhole;
  const auto* pips = m->pip();
  const auto* dips = m->dip();
  const auto* tips = m->tip();
  const auto* fingers = m->finger();
  const struct {
    const flatbuffers::Vector<flatbuffers::Offset<fb::Forest>>* vec;
    const char* name;
  } lists[] = {{pips, "pip"}, {dips, "dip"}, {tips, "tip"}, {fingers, "finger"}};
  for (const auto& l : lists)
    if (l.vec == nullptr || l.vec->size() != 5)
      return fail("model field %s: not 5 forests (one per finger)", l.name);
  std::size_t slot = 0;
  auto map = [&](const fb::Forest* f, StageForest* stage, const char* name, int finger,
                 std::uint32_t joints, bool required) {
    FlatForestView& fv = impl().forests[slot++];
    bool present = false;
    std::uint32_t where = 0;
    char label[32];
    if (finger >= 0)
      std::snprintf(label, sizeof(label), "%s[%d]", name, finger);
    else
      std::snprintf(label, sizeof(label), "%s", name);
    if (const char* why = map_forest(f, &fv, &present, &where, schema))
      return fail("model field %s (forest): %s (index %u)", label, bare(why), where);
    if (!present) {
      if (required)
        return fail("model field %s: forest missing (the finger mode or the refinement needs it)",
                    label);
      *stage = StageForest{};
      return true;
    }
    if (fv.num_joints != joints)
      return fail("model field %s: forest has %u joints, the stage needs %u", label, fv.num_joints,
                  joints);
    *stage = StageForest(&fv);
    return true;
  };
  if (!map(m->wrist(), &v.wrist, "wrist", -1, 1, true)) return false;
  if (!map(m->mcp(), &v.mcp, "mcp", -1, 5, true)) return false;
  for (int k = 0; k < 5; ++k) {
    const auto u = static_cast<flatbuffers::uoffset_t>(k);
    if (!map(pips->Get(u), &v.pip[k], "pip", k, 1, progressive)) return false;
    if (!map(dips->Get(u), &v.dip[k], "dip", k, 1, progressive)) return false;
    if (!map(tips->Get(u), &v.tip[k], "tip", k, 1, progressive)) return false;
    if (!map(fingers->Get(u), &v.finger[k], "finger", k, 3, whole)) return false;
  }
  // Refinements: each absent (older files, or trained without it), or all its forests (6 for
  // the palm, 5 for the fingertips); their settings are required when either is present.
  const auto* refine = m->refine();
  const auto* tip_refine = m->tip_refine();
  if (refine != nullptr || tip_refine != nullptr) {
    if (m->refine_settings() == nullptr)
      return fail("model field refine_settings: missing (required by refine and tip_refine)");
    v.refine_s = settings(*m->refine_settings());
    if (!settings_ok(v.refine_s))
      return fail(
          "model field refine_settings: max_points not in [1, 65536], bandwidth_mm not in "
          "[0.01, 1000] or radius_mm not in [0, 1000]");
  }
  if (refine != nullptr) {
    if (refine->size() != 6)
      return fail("model field refine: not 6 forests (the wrist and the 5 MCPs)");
    for (int j = 0; j < 6; ++j)
      if (!map(refine->Get(static_cast<flatbuffers::uoffset_t>(j)),
               &v.refine[static_cast<std::size_t>(j)], "refine", j, 1, true))
        return false;
  }
  if (tip_refine != nullptr) {
    if (tip_refine->size() != 5)
      return fail("model field tip_refine: not 5 forests (one per finger)");
    for (int k = 0; k < 5; ++k)
      if (!map(tip_refine->Get(static_cast<flatbuffers::uoffset_t>(k)),
               &v.tip_refine[static_cast<std::size_t>(k)], "tip_refine", k, 1, true))
        return false;
  }

  v.scale_norm = m->scale_norm();
  if (!map(m->scale(), &v.scale, "scale", -1, 1, v.scale_norm)) return false;
  if (!v.scale_norm && !v.scale.empty())
    return fail("model field scale: a hand-scale forest without scale_norm");
  if (!map(m->hand_class(), &v.hand_class, "hand_class", -1, 1, false)) return false;
  if (!v.hand_class.only_kind(FeatureKind::kDepthDifference))
    return fail("model field hand_class: a split that is not a depth difference");
  v.wrist_cut_mm = m->wrist_cut();
  if (!in_range(v.wrist_cut_mm, 0.f, 500.f)) return fail("model field wrist_cut: not in [0, 500]");
  if (v.wrist_cut_mm > 0.f && !v.has_hand_class())
    return fail("model field wrist_cut: a wrist cut without a hand_class forest");

  // Gestures: absent (older files, or trained without them), or the forest with its settings
  // and 17 x 15 template joints; required by finger mode classify.
  const bool classify = v.finger_mode == FingerMode::kClassify;
  if (!map(m->gesture(), &v.gesture, "gesture", -1, kNumGestures, classify)) return false;
  v.gesture_template = zero_gesture_templates();
  if (v.has_gesture()) {
    if (m->gesture_settings() == nullptr)
      return fail("model field gesture_settings: missing (required by gesture)");
    v.gesture_s = settings(*m->gesture_settings());
    if (!settings_ok(v.gesture_s))
      return fail(
          "model field gesture_settings: max_points not in [1, 65536], bandwidth_mm not in "
          "[0.01, 1000] or radius_mm not in [0, 1000]");
    const auto* gt = m->gesture_template();
    constexpr flatbuffers::uoffset_t kTemplateJoints = kNumGestures * 15;
    if (gt == nullptr || gt->size() != kTemplateJoints)
      return fail("model field gesture_template: not %u points (17 gestures x 15 joints)",
                  kTemplateJoints);
    for (flatbuffers::uoffset_t i = 0; i < kTemplateJoints; ++i) {
      const fb::Vec3* p = gt->Get(i);
      if (!in_range(p->x(), -500.f, 500.f) || !in_range(p->y(), -500.f, 500.f) ||
          !in_range(p->z(), -500.f, 500.f))
        return fail("model field gesture_template[%u]: not finite within 500 mm", i);
      v.gesture_template[i / 15][i % 15] = Eigen::Vector3f(p->x(), p->y(), p->z());
    }
  }

  const auto* nt = m->normal_tree();
  if (v.normal_method == NormalMethod::kTree) {
    if (nt == nullptr || nt->size() == 0)
      return fail("model field normal_tree: missing (normal_method is tree)");
    if (!aligned(nt->Data(), ptm::kAlign))
      return fail("model field normal_tree: not 16-byte aligned in the image");
    const NormalTreeCheck c = verify_normal_tree(nt->Data(), nt->size());
    if (!c.ok()) return fail("model field normal_tree: %s (index %u)", c.message, c.index);
    v.normal_tree = nt->Data();
    v.normal_tree_bytes = nt->size();
  }
  if (const auto* info = m->info()) {
    info_ = info->c_str();
    info_bytes_ = info->size();
  }
  if (!v.validate())
    return fail("model: the pose model does not validate (PoseModelView::validate)");
  loaded_ = true;
  return true;
}

}  // namespace palmtree
