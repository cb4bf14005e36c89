// Links the installed palmtree runtime through its public API only (the installed headers):
// prints its version, checks the camera maths, that a model image that is not one is refused
// with a message naming what is wrong, by Model and by the C API, and that an estimator cannot
// be created from it. Prints "palmtree X.Y.Z ok" on success.
#include <palmtree/estimator.h>
#include <palmtree/model.h>
#include <palmtree/palmtree.h>
#include <palmtree/profiler.h>
#include <palmtree/stream.h>
#include <palmtree/types.h>
#include <palmtree/version.h>

#include <cstdio>
#include <cstring>

int main() {
  const palmtree::Intrinsics K = palmtree::Intrinsics::msra();
  const Eigen::Vector3f p = K.backproject(K.cx, K.cy, 500.f);
  if (p.z() != 500.f || p.x() != 0.f) return 1;
  alignas(16) static unsigned char bogus[64] = {'n', 'o', 't', ' ', 'a', ' ', 'm', 'o', 'd'};
  palmtree::Model model;
  if (model.load(bogus, sizeof bogus) || std::strlen(model.error()) == 0) {
    std::printf("a bogus model image was accepted\n");
    return 1;
  }
  palmtree::Estimator est;
  if (est.create(model, palmtree::EstimatorConfig{}) != palmtree::Status::kBadModel) {
    std::printf("an estimator was created from an unloaded model\n");
    return 1;
  }
  palmtree_config cfg;
  palmtree_config_default(&cfg);
  palmtree_estimator* handle = nullptr;
  if (palmtree_create(bogus, sizeof bogus, &cfg, nullptr, 0, &handle) == PALMTREE_OK) {
    std::printf("the C API accepted a bogus model image\n");
    return 1;
  }
  palmtree_destroy(handle);
  if (std::strcmp(palmtree_stage_name(0), palmtree::kStageNames[0]) != 0) return 1;
  std::printf("palmtree %s ok\n", palmtree::version());
  return 0;
}
