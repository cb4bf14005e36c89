// libFuzzer target: a .ptn tree that loads (fuzz_normal_tree's checks) is evaluated on a small
// synthetic frame with every traversal kernel, which must give the same normals bit for bit;
// the normals must be finite. Input byte 0: the re-seal switch (fuzz_common.h).
#include <palmtree/traversal.h>

#include "fuzz_common.h"

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  fuzz::AlignedImage img(data + 1, size - 1);
  palmtree::NormalTree tree;
  if (!fuzz::load_tree(data, img, tree)) return 0;
  static const fuzz::CapScene scene;
  constexpr int kW = fuzz::CapScene::kW, kH = fuzz::CapScene::kH;
  const palmtree::Intrinsics K{60.f, 60.f, 24.f, 18.f, kW, kH};
  const palmtree::DepthView dv{scene.depth.data(), K};
  std::vector<float> ref(3 * kW * kH), out(3 * kW * kH);
  const palmtree::Traversal kernels[] = {palmtree::Traversal::kSimd, palmtree::Traversal::kSimd4,
                                         palmtree::Traversal::kSimdScalar,
                                         palmtree::Traversal::kLanes};
  int ref_count = -2;
  for (const palmtree::Traversal t : kernels) {
    palmtree::NormalTreeParams p;
    p.traversal = t;
    if (!tree.init(kW, kH, p)) __builtin_trap();  // a loaded tree initialises
    float* dst = ref_count == -2 ? ref.data() : out.data();
    const int count = tree.compute(dv, scene.mask.data(), dst);
    if (count < 0) __builtin_trap();
    if (ref_count == -2) {
      ref_count = count;
      for (float x : ref)
        if (!std::isfinite(x)) __builtin_trap();  // leaves are finite unit normals
    } else if (count != ref_count || std::memcmp(ref.data(), out.data(), 4 * ref.size()) != 0) {
      __builtin_trap();  // every kernel gives the same normals
    }
  }
  return 0;
}
