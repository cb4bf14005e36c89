// libFuzzer target over palmtree::Model::load (the .ptm loader) alone: parse and verify, the
// fast target (fuzz_model_run also runs what loads). Input byte 0: the re-seal switch
// (fuzz_common.h).
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  fuzz::AlignedImage img(data + 1, size - 1);
  palmtree::Model m;
  fuzz::load_model(data, img, m);
  return 0;
}
