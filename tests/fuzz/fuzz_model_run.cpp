// libFuzzer target: a .ptm that loads (fuzz_model's checks) is run through an Estimator on a
// caller block of bytes_needed() bytes, on a small synthetic frame, and (input byte 0 bit 1)
// through the pipeline too. The estimator's joints must be finite. Input byte 0 bit 0: the
// re-seal switch (fuzz_common.h).
#include <palmtree/estimator.h>
#include <palmtree/pipeline.h>

#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  fuzz::AlignedImage img(data + 1, size - 1);
  palmtree::Model m;
  if (!fuzz::load_model(data, img, m)) return 0;
  static const fuzz::DiscScene scene;
  constexpr int kW = fuzz::DiscScene::kW, kH = fuzz::DiscScene::kH;
  const palmtree::Intrinsics K{60.f, 60.f, 32.f, 24.f, kW, kH};
  const palmtree::DepthView dv{scene.depth.data(), K};
  if ((data[0] & 2) != 0) {
    palmtree::PosePipeline pipe;
    if (pipe.init(m.view(), kW, kH)) pipe.estimate(dv);
  }
  palmtree::EstimatorConfig cfg;
  cfg.max_width = kW;
  cfg.max_height = kH;
  cfg.threads = 1;  // no worker thread to start per input
  cfg.profile_frames = 0;
  const std::size_t bytes = palmtree::Estimator::bytes_needed(m, cfg);
  if (bytes == 0) return 0;
  std::vector<std::uint8_t> block(bytes);
  palmtree::Estimator est;
  if (est.create(m, cfg, block.data(), block.size()) != palmtree::Status::kOk)
    __builtin_trap();  // bytes_needed() promised that create succeeds on this block
  palmtree::Estimate out;
  if (est.estimate(dv, &out) == palmtree::Status::kOk)
    for (const auto& j : out.joints)
      if (!j.allFinite()) __builtin_trap();
  return 0;
}
