// palmtree info MODEL [--json]: what a model file holds. Per stage: trees, nodes (splits and
// leaves), depth, feature kinds and bytes; the totals with bytes per node; the model's format
// version, settings and the training summary recorded in it (the command and its data, when
// the trainer recorded them). A .ptm is verified first (palmtree::Model, as the device loads
// it); a .ptpm (the trainer's format) is described from its trees.
#include <palmtree/model.h>

#include <nlohmann/json.hpp>

#include <algorithm>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <vector>

#include "pose_common.h"

namespace palmtree::cli {
namespace {

constexpr const char* kFingers[5] = {"index", "middle", "ring", "little", "thumb"};
constexpr const char* kKindNames[3] = {"normal_difference", "depth_difference", "normal_direction"};

struct ForestStats {
  std::string stage;
  std::uint32_t trees = 0, joints = 0, nodes = 0, splits = 0, leaves = 0;  // leaves: nodes
  std::uint32_t leaf_table = 0;  // distinct leaves (the .ptm's deduplicated table)
  std::uint32_t depth = 0;       // split levels on the deepest root-to-leaf path
  std::uint64_t bytes = 0;       // nodes, features, leaf votes and tree table
  std::uint32_t kinds[3] = {0, 0, 0};
  bool quantised = false;
  bool compact = false;
  bool dense = false;
};

// Depth of every tree in [begin, end) by an explicit stack: `right(i)` is split i's right
// child (its left is i + 1), `leaf(i)` whether node i is a leaf.
template <class IsLeaf, class Right>
std::uint32_t tree_depth(std::uint32_t begin, std::uint32_t end, IsLeaf leaf, Right right) {
  std::vector<std::pair<std::uint32_t, std::uint32_t>> stack{{begin, 0}};
  std::uint32_t deepest = 0;
  while (!stack.empty()) {
    const auto [i, d] = stack.back();
    stack.pop_back();
    if (i >= end) continue;  // (a validated forest never gets here)
    if (leaf(i)) {
      deepest = std::max(deepest, d);
      continue;
    }
    stack.push_back({right(i), d + 1});
    stack.push_back({i + 1, d + 1});
  }
  return deepest;
}

// Counts and depths of a forest's nodes, whichever layout: is_leaf(i), kind(i) and right(i)
// (split i's right child; its left is i + 1).
template <class IsLeaf, class Kind, class Right>
void node_stats(const std::uint32_t* tree_begin, std::uint32_t trees, std::uint32_t nodes,
                IsLeaf is_leaf, Kind kind, Right right, ForestStats& s) {
  for (std::uint32_t i = 0; i < nodes; ++i) {
    if (is_leaf(i)) {
      ++s.leaves;
    } else {
      ++s.splits;
      if (kind(i) < 3) ++s.kinds[kind(i)];
    }
  }
  for (std::uint32_t t = 0; t < trees; ++t)
    s.depth = std::max(s.depth, tree_depth(tree_begin[t], tree_begin[t + 1], is_leaf, right));
}

// A compact() or dense() forest: its units or words walked from each root (a split is 2 units or
// 3 words, its left child the unit or word after them).
ForestStats compact_stats(const FlatForestView& f) {
  ForestStats s;
  s.trees = f.num_trees;
  s.joints = f.num_joints;
  s.nodes = f.num_nodes;
  s.quantised = true;
  s.compact = f.compact();
  s.dense = f.dense();
  for (std::uint32_t t = 0; t < f.num_trees; ++t) {
    std::vector<std::pair<std::uint32_t, std::uint32_t>> stack{{f.tree_begin[t], 0}};
    while (!stack.empty()) {
      const auto [i, d] = stack.back();
      stack.pop_back();
      const std::uint32_t head = f.dense() ? f.words[i] : f.units[4 * static_cast<std::size_t>(i)];
      if ((head & (f.dense() ? flat::kWordLeaf : flat::kUnitLeaf)) != 0) {
        ++s.leaves;
        s.depth = std::max(s.depth, d);
        continue;
      }
      ++s.splits;
      ++s.kinds[static_cast<int>(f.kind)];
      stack.push_back({i + head, d + 1});
      stack.push_back({i + (f.dense() ? 3 : 2), d + 1});
    }
  }
  s.leaf_table = f.num_joints > 1 ? f.num_leaves : s.leaves;
  s.bytes = std::uint64_t{f.num_units} * 8 + std::uint64_t{f.num_words} * 4 +
            (f.num_joints > 1 ? std::uint64_t{f.num_leaves} * f.num_joints *
                                    (f.class_votes != nullptr ? 2 : sizeof(CompactVote))
                              : 0) +
            (std::uint64_t{f.num_trees} + 1) * 4;
  return s;
}

ForestStats flat_stats(const FlatForestView& f) {
  if (f.compact() || f.dense()) return compact_stats(f);
  ForestStats s;
  s.trees = f.num_trees;
  s.joints = f.num_joints;
  s.nodes = f.num_nodes;
  s.leaf_table = f.num_leaves;
  s.quantised = !f.exact();
  node_stats(
      f.tree_begin, f.num_trees, f.num_nodes, [&](std::uint32_t i) { return f.nodes[i].is_leaf(); },
      [&](std::uint32_t i) { return f.nodes[i].kind(); },
      [&](std::uint32_t i) { return i + f.nodes[i].right_offset(); }, s);
  s.bytes =
      std::uint64_t{f.num_nodes} * sizeof(FlatNode) +
      std::uint64_t{f.num_features} * (f.exact() ? sizeof(FlatFeatureF32) : sizeof(FlatFeature)) +
      std::uint64_t{f.num_leaves} * f.num_joints * sizeof(LeafVote) +
      (std::uint64_t{f.num_trees} + 1) * 4;
  return s;
}

ForestStats tree_stats(const ForestView& f) {
  ForestStats s;
  s.trees = f.num_trees;
  s.joints = f.num_joints;
  s.nodes = f.num_nodes;
  s.leaf_table = f.num_leaves;
  node_stats(
      f.tree_begin, f.num_trees, f.num_nodes, [&](std::uint32_t i) { return f.nodes[i].is_leaf(); },
      [&](std::uint32_t i) { return std::uint32_t{f.nodes[i].kind}; },
      [&](std::uint32_t i) { return f.nodes[i].right; }, s);
  s.bytes = std::uint64_t{f.num_nodes} * sizeof(ForestNode) +
            std::uint64_t{f.num_leaves} * f.num_joints * sizeof(LeafVote) +
            (std::uint64_t{f.num_trees} + 1) * 4;
  return s;
}

// Every present forest of the model, in the pipeline's order.
std::vector<ForestStats> model_stats(const PoseModelView& v) {
  std::vector<ForestStats> out;
  auto add = [&](const std::string& name, const StageForest& f) {
    if (f.empty()) return;
    out.push_back(f.flat != nullptr ? flat_stats(*f.flat) : tree_stats(f.tree));
    out.back().stage = name;
  };
  add("hand_class", v.hand_class);
  add("scale", v.scale);
  add("wrist", v.wrist);
  add("mcp", v.mcp);
  add("wrist_refine", v.refine[0]);
  for (int k = 0; k < 5; ++k) add(std::string(kFingers[k]) + "_refine", v.refine[1 + k]);
  for (int k = 0; k < 5; ++k) {
    const std::string f = kFingers[k];
    add(f + "_pip", v.pip[k]);
    add(f + "_dip", v.dip[k]);
    add(f + "_tip", v.tip[k]);
    add(f + "_finger", v.finger[k]);
    add(f + "_tip_refine", v.tip_refine[k]);
  }
  add("gesture", v.gesture);
  return out;
}

const char* feature_name(SplitFeatures f) {
  switch (f) {
    case SplitFeatures::kNormal:
      return "normal";
    case SplitFeatures::kDepth:
      return "depth";
    case SplitFeatures::kMixed:
      return "mixed";
    case SplitFeatures::kDirection:
      return "direction";
    case SplitFeatures::kDirectionDepth:
      return "direction_depth";
  }
  return "?";
}

const char* finger_mode_name(FingerMode m) {
  switch (m) {
    case FingerMode::kProgressive:
      return "progressive";
    case FingerMode::kWhole:
      return "whole";
    case FingerMode::kClassify:
      return "classify";
  }
  return "?";
}

nlohmann::json kinds_json(const std::uint32_t (&kinds)[3]) {
  nlohmann::json j = nlohmann::json::object();
  for (int k = 0; k < 3; ++k)
    if (kinds[k] > 0) j[kKindNames[k]] = kinds[k];
  return j;
}

nlohmann::json describe(const std::string& path, std::uintmax_t file_bytes, const PoseModelView& v,
                        const Model* ptm, const std::string& info_text) {
  nlohmann::json j;
  j["file"] = path;
  j["file_bytes"] = file_bytes;
  if (ptm != nullptr) {
    j["format"] = "ptm";
    j["header_version"] = ptm::kHeaderVersion;
    // Version 3 exactly when a forest is dense, else 2 when one is compact (as codegen writes).
    bool compact = false, dense = false;
    for (const ForestStats& f : model_stats(v)) {
      compact = compact || f.compact;
      dense = dense || f.dense;
    }
    j["schema_version"] = dense     ? ptm::kSchemaVersionDense
                          : compact ? ptm::kSchemaVersionCompact
                                    : ptm::kSchemaVersion;
  } else {
    j["format"] = "ptpm";
  }
  j["feature"] = feature_name(v.feature);
  j["normal_method"] = v.normal_method == NormalMethod::kTree ? "tree" : "pca";
  j["normal_tree_bytes"] = v.normal_tree_bytes;
  j["finger_mode"] = finger_mode_name(v.finger_mode);
  j["scale_norm"] = v.scale_norm;
  j["hand_class"] = v.has_hand_class();
  j["gesture"] = !v.gesture.empty();
  if (ptm != nullptr) {
    const Intrinsics K = ptm->default_intrinsics();
    j["default_intrinsics"] = {{"fx", K.fx}, {"fy", K.fy},       {"cx", K.cx},
                               {"cy", K.cy}, {"width", K.width}, {"height", K.height}};
  }
  const std::vector<ForestStats> stats = model_stats(v);
  nlohmann::json stages = nlohmann::json::array();
  ForestStats total;
  std::uint32_t max_trees = 0;
  for (const ForestStats& s : stats) {
    stages.push_back({{"stage", s.stage},
                      {"trees", s.trees},
                      {"joints", s.joints},
                      {"nodes", s.nodes},
                      {"splits", s.splits},
                      {"leaves", s.leaves},
                      {"leaf_table", s.leaf_table},
                      {"depth", s.depth},
                      {"bytes", s.bytes},
                      {"bytes_per_node", s.nodes > 0 ? double(s.bytes) / s.nodes : 0.0},
                      {"quantised", s.quantised},
                      {"compact", s.compact},
                      {"dense", s.dense},
                      {"feature_kinds", kinds_json(s.kinds)}});
    total.nodes += s.nodes;
    total.splits += s.splits;
    total.leaves += s.leaves;
    total.leaf_table += s.leaf_table;
    total.bytes += s.bytes;
    total.depth = std::max(total.depth, s.depth);
    for (int k = 0; k < 3; ++k) total.kinds[k] += s.kinds[k];
    max_trees = std::max(max_trees, s.trees);
    total.trees += s.trees;
  }
  j["stages"] = stages;
  j["forests"] = stats.size();
  j["trees"] = total.trees;
  j["max_trees_per_stage"] = max_trees;
  j["nodes"] = total.nodes;
  j["splits"] = total.splits;
  j["leaves"] = total.leaves;
  j["leaf_table"] = total.leaf_table;
  j["max_depth"] = total.depth;
  j["forest_bytes"] = total.bytes;
  j["feature_kinds"] = kinds_json(total.kinds);
  // The forests' bytes per node, and the whole file's (with the normal tree, the templates,
  // the settings and the metadata).
  j["bytes_per_node"] = total.nodes > 0 ? double(total.bytes) / total.nodes : 0.0;
  j["file_bytes_per_node"] = total.nodes > 0 ? double(file_bytes) / total.nodes : 0.0;
  nlohmann::json info = nlohmann::json::parse(info_text, nullptr, false);
  if (info_text.empty() || info.is_discarded()) info = nlohmann::json::object();
  j["training"] = info;
  return j;
}

void print_text(const nlohmann::json& j) {
  std::printf("%s: %s, %ju bytes", j["file"].get<std::string>().c_str(),
              j["format"].get<std::string>().c_str(), j["file_bytes"].get<std::uintmax_t>());
  if (j.contains("schema_version"))
    std::printf(" (header version %u, schema version %u)", j["header_version"].get<unsigned>(),
                j["schema_version"].get<unsigned>());
  std::printf("\n");
  std::printf("features %s, normals %s", j["feature"].get<std::string>().c_str(),
              j["normal_method"].get<std::string>().c_str());
  if (j["normal_tree_bytes"].get<std::size_t>() > 0)
    std::printf(" (normal tree %zu bytes)", j["normal_tree_bytes"].get<std::size_t>());
  std::printf(", fingers %s, scale_norm %s, hand_class %s, gesture %s\n",
              j["finger_mode"].get<std::string>().c_str(),
              j["scale_norm"].get<bool>() ? "yes" : "no",
              j["hand_class"].get<bool>() ? "yes" : "no", j["gesture"].get<bool>() ? "yes" : "no");
  if (j.contains("default_intrinsics")) {
    const auto& K = j["default_intrinsics"];
    std::printf("default camera fx %.3f fy %.3f cx %.3f cy %.3f, %d x %d\n", K["fx"].get<float>(),
                K["fy"].get<float>(), K["cx"].get<float>(), K["cy"].get<float>(),
                K["width"].get<int>(), K["height"].get<int>());
  }
  std::printf("\n%-18s %5s %6s %8s %8s %8s %5s %10s %6s  %s\n", "stage", "trees", "joints", "nodes",
              "leaves", "table", "depth", "bytes", "B/node", "feature kinds");
  for (const auto& s : j["stages"]) {
    std::string kinds;
    for (const auto& [k, n] : s["feature_kinds"].items())
      kinds += (kinds.empty() ? "" : ", ") + k + " " + std::to_string(n.get<unsigned>());
    std::printf(
        "%-18s %5u %6u %8u %8u %8u %5u %10ju %6.1f  %s\n", s["stage"].get<std::string>().c_str(),
        s["trees"].get<unsigned>(), s["joints"].get<unsigned>(), s["nodes"].get<unsigned>(),
        s["leaves"].get<unsigned>(), s["leaf_table"].get<unsigned>(), s["depth"].get<unsigned>(),
        s["bytes"].get<std::uintmax_t>(), s["bytes_per_node"].get<double>(), kinds.c_str());
  }
  std::printf("%-18s %5u %6s %8u %8u %8u %5u %10ju %6.1f\n", "total", j["trees"].get<unsigned>(),
              "", j["nodes"].get<unsigned>(), j["leaves"].get<unsigned>(),
              j["leaf_table"].get<unsigned>(), j["max_depth"].get<unsigned>(),
              j["forest_bytes"].get<std::uintmax_t>(), j["bytes_per_node"].get<double>());
  std::printf("\n%u forests; %.1f bytes per node in the forests, %.1f in the whole file\n",
              j["forests"].get<unsigned>(), j["bytes_per_node"].get<double>(),
              j["file_bytes_per_node"].get<double>());
  const auto& t = j["training"];
  auto field = [&](const char* key) -> std::string {
    if (!t.contains(key)) return "not recorded";
    return t[key].is_string() ? t[key].get<std::string>() : t[key].dump();
  };
  std::printf("\ntraining command: %s\n", field("command").c_str());
  std::printf("training data:    %s\n", field("data").c_str());
  for (const char* key : {"frames", "trees", "max_depth", "seed", "seconds"})
    if (t.contains(key)) std::printf("  %s: %s\n", key, t[key].dump().c_str());
  if (t.contains("gesture_command"))
    std::printf("gesture command:  %s\n", t["gesture_command"].get<std::string>().c_str());
}

struct InfoArgs {
  std::string model;
  bool json = false;
};

int run(const InfoArgs& a) {
  std::error_code ec;
  const std::uintmax_t bytes = std::filesystem::file_size(a.model, ec);
  if (ec) throw train::Error(a.model + ": cannot read (" + ec.message() + ")");
  nlohmann::json j;
  const train::PoseModelFile file(a.model);
  if (const Model* m = file.runtime_model())
    j = describe(a.model, bytes, m->view(), m,
                 m->info() != nullptr ? std::string(m->info(), m->info_bytes()) : std::string());
  else
    j = describe(a.model, bytes, file.view(), nullptr, file.training_model()->model().info);
  if (a.json)
    std::printf("%s\n", j.dump().c_str());  // one line, as the other commands' --json
  else
    print_text(j);
  return 0;
}

const Registrar reg{"info",
                    "What a model file holds: stages, trees, nodes, depth, bytes, training record",
                    [](CLI::App& sub) -> std::function<int()> {
                      auto a = std::make_shared<InfoArgs>();
                      sub.add_option("model", a->model, "Model file (.ptm or .ptpm)")->required();
                      sub.add_flag("--json", a->json, "Print JSON");
                      return [a] { return run(*a); };
                    }};

}  // namespace
}  // namespace palmtree::cli
