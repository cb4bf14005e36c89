// CRC-32C: the CPU instruction path (SSE4.2 / ARMv8 CRC, where the CPU has it) against the
// table reference and the published check values.
#include <palmtree/crc32c.h>

#include <catch2/catch.hpp>
#include <cstdint>
#include <cstdio>
#include <random>
#include <vector>

using namespace palmtree;

TEST_CASE("crc32c: check values on every backend", "[crc32c]") {
  std::printf("crc32c backend here: %s\n", crc32c_backend());
  const char* s = "123456789";
  CHECK(crc32c(s, 9) == 0xE3069283u);
  CHECK(crc32c_table(s, 9) == 0xE3069283u);
  CHECK(crc32c(s, 0) == 0u);
  CHECK(crc32c_table(s, 0) == 0u);
  // RFC 3720 B.4: 32 zero bytes, 32 0xFF bytes, 0..31 ascending.
  std::vector<std::uint8_t> z(32, 0), f(32, 0xFF), up(32);
  for (int i = 0; i < 32; ++i) up[static_cast<std::size_t>(i)] = static_cast<std::uint8_t>(i);
  for (auto fn : {&crc32c, &crc32c_table}) {
    CHECK(fn(z.data(), z.size(), 0) == 0x8A9136AAu);
    CHECK(fn(f.data(), f.size(), 0) == 0x62A8AB43u);
    CHECK(fn(up.data(), up.size(), 0) == 0x46DD794Eu);
  }
}

TEST_CASE("crc32c: the instruction path equals the table at every length, offset and split",
          "[crc32c]") {
  std::mt19937 rng(5);
  std::vector<std::uint8_t> buf(4096 + 16);
  for (auto& b : buf) b = static_cast<std::uint8_t>(rng());
  int checked = 0;
  for (std::size_t off = 0; off < 16; ++off) {
    for (std::size_t len = 0; len <= 160; ++len) {
      const std::uint32_t seed = rng();
      REQUIRE(crc32c(buf.data() + off, len, seed) == crc32c_table(buf.data() + off, len, seed));
      ++checked;
    }
  }
  for (int i = 0; i < 200; ++i) {
    const std::size_t off = rng() % 16, len = rng() % 4096, cut = len ? rng() % len : 0;
    const std::uint8_t* p = buf.data() + off;
    const std::uint32_t whole = crc32c_table(p, len);
    REQUIRE(crc32c(p, len) == whole);
    REQUIRE(crc32c(p + cut, len - cut, crc32c(p, cut)) == whole);
  }
  CHECK(checked == 16 * 161);
}
