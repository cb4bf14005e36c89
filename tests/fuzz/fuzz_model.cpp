// libFuzzer target over palmtree::Model::load (the .ptm loader) and, when an input loads, the
// pipeline on the model it describes. Input byte 0 selects the mode: odd = the rest is an image
// whose header length and CRC-32C are rewritten first (so the fuzzer reaches the flatbuffer
// and semantic checks behind the checksum), even = the rest is used as it is.
#include <palmtree/crc32c.h>
#include <palmtree/model.h>
#include <palmtree/pipeline.h>

#include <cstdint>
#include <cstring>
#include <vector>

namespace {
// A 16-byte aligned copy of the input (the loader requires the alignment).
struct AlignedImage {
  explicit AlignedImage(const std::uint8_t* p, std::size_t n) : words((n + 15) / 16 + 1), size(n) {
    if (n > 0) std::memcpy(data(), p, n);
  }
  std::uint8_t* data() { return reinterpret_cast<std::uint8_t*>(words.data()); }
  struct alignas(16) Block {
    std::uint8_t b[16];
  };
  std::vector<Block> words;
  std::size_t size;
};

// The header's length and CRC-32C rewritten for the current bytes, as train::seal_ptm does
// (the fuzz build links the runtime alone).
void seal(AlignedImage& img) {
  const std::uint64_t len = img.size;
  std::memcpy(img.data() + 8, &len, 8);
  const std::uint32_t crc = palmtree::crc32c(img.data() + palmtree::ptm::kHeaderBytes,
                                             img.size - palmtree::ptm::kHeaderBytes);
  std::memcpy(img.data() + 16, &crc, 4);
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const bool reseal = (data[0] & 1) != 0;
  AlignedImage img(data + 1, size - 1);
  if (reseal && img.size >= palmtree::ptm::kHeaderBytes) seal(img);
  palmtree::Model m;
  if (!m.load(img.data(), img.size)) {
    if (m.error()[0] == '\0') __builtin_trap();  // a failure must say why
    return 0;
  }
  if (!m.view().validate()) __builtin_trap();  // load() promised a valid model
  // Run the loaded model on a small synthetic frame: a disc of depth in front of a wall.
  constexpr int kW = 64, kH = 48;
  static std::vector<float> depth = [] {
    std::vector<float> d(kW * kH, 900.f);
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u)
        if ((u - 32) * (u - 32) + (v - 24) * (v - 24) < 200) d[v * kW + u] = 400.f + u;
    return d;
  }();
  palmtree::Intrinsics K{60.f, 60.f, 32.f, 24.f, kW, kH};
  palmtree::DepthView dv{depth.data(), K};
  palmtree::PosePipeline pipe;
  if (pipe.init(m.view(), kW, kH)) pipe.estimate(dv);
  return 0;
}
