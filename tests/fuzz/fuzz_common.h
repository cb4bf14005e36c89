// Shared by the libFuzzer targets: input copies with the loaders' alignment, the re-seal of a
// .ptm or .ptn image's length and CRC-32C fields, and the small synthetic frames the run
// targets estimate on.
#pragma once

#include <palmtree/crc32c.h>
#include <palmtree/model.h>
#include <palmtree/normal_tree.h>
#include <palmtree/pipeline.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <vector>

namespace fuzz {

// A 16-byte aligned copy of the input (the .ptm loader requires the alignment, .ptn 4 bytes).
struct AlignedImage {
  AlignedImage(const std::uint8_t* p, std::size_t n) : words((n + 15) / 16 + 1), size(n) {
    if (n > 0) std::memcpy(data(), p, n);
  }
  std::uint8_t* data() { return reinterpret_cast<std::uint8_t*>(words.data()); }
  struct alignas(16) Block {
    std::uint8_t b[16];
  };
  std::vector<Block> words;
  std::size_t size;
};

// Input byte 0 selects the mode: odd = the rest is an image whose length and CRC-32C fields
// are rewritten first (so the fuzzer reaches the checks behind the checksum), even = the rest
// as it is. These rewrite the fields as train::seal_ptm and the .ptn writer do (the fuzz build
// links the runtime alone).
inline void seal_ptm(AlignedImage& img) {
  if (img.size < palmtree::ptm::kHeaderBytes) return;
  const std::uint64_t len = img.size;
  std::memcpy(img.data() + 8, &len, 8);
  const std::uint32_t crc = palmtree::crc32c(img.data() + palmtree::ptm::kHeaderBytes,
                                             img.size - palmtree::ptm::kHeaderBytes);
  std::memcpy(img.data() + 16, &crc, 4);
}

inline void seal_ntree(AlignedImage& img) {
  if (img.size < palmtree::ntree::kHeaderBytes) return;
  const auto len = static_cast<std::uint32_t>(img.size);
  std::memcpy(img.data() + 8, &len, 4);
  const std::uint32_t crc = palmtree::crc32c(img.data() + 16, img.size - 16);
  std::memcpy(img.data() + 12, &crc, 4);
}

// Loads a .ptm input (byte 0: the re-seal switch). A failure must say why, and a model that
// loads must validate; anything else traps. True when the model loaded.
inline bool load_model(const std::uint8_t* data, AlignedImage& img, palmtree::Model& m) {
  if ((data[0] & 1) != 0) seal_ptm(img);
  if (!m.load(img.data(), img.size)) {
    if (m.error()[0] == '\0') __builtin_trap();
    return false;
  }
  if (!m.view().validate()) __builtin_trap();
  return true;
}

// Loads a .ptn input (byte 0: the re-seal switch). load() must give verify_normal_tree's status,
// and a failure a message and an empty tree. True when the tree loaded.
inline bool load_tree(const std::uint8_t* data, AlignedImage& img, palmtree::NormalTree& tree) {
  if ((data[0] & 1) != 0) seal_ntree(img);
  const palmtree::NormalTreeCheck v = palmtree::verify_normal_tree(img.data(), img.size);
  const palmtree::NormalTreeCheck c = tree.load(img.data(), img.size);
  if (c.status != v.status) __builtin_trap();
  if (!c.ok()) {
    if (c.message == nullptr || c.message[0] == '\0' || tree.loaded()) __builtin_trap();
    return false;
  }
  return true;
}

// A disc of depth in front of a wall (fuzz_model_run).
struct DiscScene {
  static constexpr int kW = 64, kH = 48;
  std::vector<float> depth = std::vector<float>(kW * kH, 900.f);
  DiscScene() {
    for (int v = 0; v < kH; ++v)
      for (int u = 0; u < kW; ++u)
        if ((u - 32) * (u - 32) + (v - 24) * (v - 24) < 200) depth[v * kW + u] = 400.f + u;
  }
};

// A sphere cap in front of a wall (varied normals, a silhouette), with a hole in the cap
// (fuzz_normal_tree_run).
struct CapScene {
  static constexpr int kW = 48, kH = 36;
  std::vector<float> depth = std::vector<float>(kW * kH, 0.f);
  std::vector<std::uint8_t> mask = std::vector<std::uint8_t>(kW * kH, 0);
  CapScene() {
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

}  // namespace fuzz
