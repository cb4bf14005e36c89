// libFuzzer target over the .ptn normal-tree loader (verify_normal_tree through NormalTree::load)
// and, when an input loads, the tree's evaluation on a small synthetic frame with every
// traversal kernel, which must give the same normals bit for bit. Input byte 0 selects the
// mode: odd = the rest's length and CRC-32C fields are rewritten first (so the fuzzer reaches
// the header, table, node and leaf checks behind the checksum), even = the rest as it is.
#include <palmtree/crc32c.h>
#include <palmtree/normal_tree.h>
#include <palmtree/traversal.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace {

constexpr int kW = 48, kH = 36;

// A sphere cap in front of a wall (varied normals, a silhouette), with a hole in the cap.
struct Scene {
  std::vector<float> depth = std::vector<float>(kW * kH, 0.f);
  std::vector<std::uint8_t> mask = std::vector<std::uint8_t>(kW * kH, 0);
  Scene() {
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u) {
        const float du = static_cast<float>(u - 24), dv = static_cast<float>(v - 18);
        const float r2 = du * du + dv * dv;
        const std::size_t i = static_cast<std::size_t>(v) * kW + u;
        if (r2 < 200.f && !(u == 26 && v == 17)) {
          depth[i] = 400.f - 3.f * std::sqrt(200.f - r2);
          mask[i] = 1;
        } else {
          depth[i] = u == 26 && v == 17 ? 0.f : 900.f;
        }
      }
  }
};

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const bool reseal = (data[0] & 1) != 0;
  const std::size_t n = size - 1;
  std::vector<std::uint32_t> words(n / 4 + 1);  // the loader needs 4-byte alignment
  auto* img = reinterpret_cast<std::uint8_t*>(words.data());
  if (n > 0) std::memcpy(img, data + 1, n);
  if (reseal && n >= palmtree::ntree::kHeaderBytes) {
    const auto len = static_cast<std::uint32_t>(n);
    std::memcpy(img + 8, &len, 4);
    const std::uint32_t crc = palmtree::crc32c(img + 16, n - 16);
    std::memcpy(img + 12, &crc, 4);
  }
  const palmtree::NormalTreeCheck v = palmtree::verify_normal_tree(img, n);
  palmtree::NormalTree tree;
  const palmtree::NormalTreeCheck c = tree.load(img, n);
  if (c.status != v.status) __builtin_trap();  // load() runs the same verification
  if (!c.ok()) {
    if (c.message == nullptr || c.message[0] == '\0' || tree.loaded()) __builtin_trap();
    return 0;
  }
  static const Scene scene;
  palmtree::Intrinsics K{60.f, 60.f, 24.f, 18.f, kW, kH};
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
