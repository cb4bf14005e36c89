// The normal estimator chosen by --method, shared by `palmtree normals` and `eval-normals`.
#pragma once

#include <palmtree/normals.h>
#include <palmtree/train/normal_tree_train.h>

#include <cstdio>
#include <functional>
#include <memory>
#include <string>

#include "command.h"

namespace palmtree::cli {

// compute() has the PcaNormals::compute contract: 3 floats per pixel (zero off the mask),
// optional edge mask, returns the normals written.
struct NormalEstimator {
  std::function<int(const DepthView&, const std::uint8_t* mask, float* normals, std::uint8_t* edge)>
      compute;
};

struct MethodArgs {
  std::string method = "pca";
  std::string model;
  float radius_mm = PcaNormalParams{}.radius_mm;  // pca only (the tree's comes from its model)
};

// One branch per method; `cmd` names the command in warnings.
inline NormalEstimator make_normal_estimator(const MethodArgs& a, int width, int height,
                                             const char* cmd) {
  if (a.method == "pca") {
    if (!a.model.empty()) std::fprintf(stderr, "palmtree %s: --model is ignored by pca\n", cmd);
    auto pca = std::make_shared<PcaNormals>();
    PcaNormalParams p;
    p.radius_mm = a.radius_mm;
    if (!pca->init(width, height, p))
      throw train::Error("pca: --radius " + std::to_string(a.radius_mm) +
                         " mm is out of range (2-30 mm)");
    return {[pca](const DepthView& d, const std::uint8_t* m, float* n, std::uint8_t* e) {
      return pca->compute(d, m, n, e);
    }};
  }
  if (a.method == "tree") {  // the normal tree (docs/normal_tree.md); --radius comes from the model
    const std::string path = a.model.empty() ? models_dir() + "/normal_tree.ptn" : a.model;
    auto tree = std::make_shared<train::NormalTreeHandle>(path);
    if (!tree->tree().init(width, height))
      throw train::Error(path + ": cannot size the normal tree for " + std::to_string(width) +
                         " x " + std::to_string(height));
    return {[tree](const DepthView& d, const std::uint8_t* m, float* n, std::uint8_t* e) {
      return tree->tree().compute(d, m, n, e);
    }};
  }
  throw train::Error("unknown --method '" + a.method + "' (known: pca, tree)");
}

}  // namespace palmtree::cli
