// libFuzzer target over the .ptn normal-tree loader alone (verify_normal_tree through
// NormalTree::load): parse and verify, the fast target (fuzz_normal_tree_run also runs what
// loads). Input byte 0: the re-seal switch (fuzz_common.h).
#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  fuzz::AlignedImage img(data + 1, size - 1);
  palmtree::NormalTree tree;
  fuzz::load_tree(data, img, tree);
  return 0;
}
