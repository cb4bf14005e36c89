#include <palmtree/crc32c.h>

#include <array>
#include <cstring>

#if defined(__x86_64__) && defined(__GNUC__)
#include <nmmintrin.h>
#define PALMTREE_CRC_X86 1
#elif defined(__aarch64__) && defined(__GNUC__) && defined(__linux__)
#include <sys/auxv.h>
#define PALMTREE_CRC_ARM64 1
#ifndef HWCAP_CRC32
#define HWCAP_CRC32 (1 << 7)  // asm/hwcap.h
#endif
#endif

namespace palmtree {
namespace {

// Slicing-by-4 tables, built at compile time from the reflected polynomial.
constexpr std::uint32_t kPoly = 0x82F63B78u;

constexpr std::array<std::array<std::uint32_t, 256>, 4> make_tables() {
  std::array<std::array<std::uint32_t, 256>, 4> t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? (c >> 1) ^ kPoly : c >> 1;
    t[0][i] = c;
  }
  for (std::uint32_t i = 0; i < 256; ++i) {
    for (int s = 1; s < 4; ++s) t[s][i] = (t[s - 1][i] >> 8) ^ t[0][t[s - 1][i] & 0xFFu];
  }
  return t;
}

constexpr auto kTables = make_tables();

// The running register (already inverted) over n bytes.
std::uint32_t table_update(std::uint32_t c, const std::uint8_t* p, std::size_t size) {
  while (size >= 4) {
    c ^= static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
         (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
    c = kTables[3][c & 0xFFu] ^ kTables[2][(c >> 8) & 0xFFu] ^ kTables[1][(c >> 16) & 0xFFu] ^
        kTables[0][c >> 24];
    p += 4;
    size -= 4;
  }
  while (size--) c = (c >> 8) ^ kTables[0][(c ^ *p++) & 0xFFu];
  return c;
}

// The instruction paths: the same register update, 8 bytes (little-endian) at a time. Only
// these functions are compiled for the extension (target attribute), and they run only when
// the CPU reports it.
#if defined(PALMTREE_CRC_X86)
__attribute__((target("sse4.2"))) std::uint32_t hw_update(std::uint32_t c, const std::uint8_t* p,
                                                          std::size_t size) {
  std::uint64_t c64 = c;
  while (size >= 8) {
    std::uint64_t v;
    std::memcpy(&v, p, 8);
    c64 = _mm_crc32_u64(c64, v);
    p += 8;
    size -= 8;
  }
  c = static_cast<std::uint32_t>(c64);
  while (size--) c = _mm_crc32_u8(c, *p++);
  return c;
}
bool hw_available() {
  static const bool has = __builtin_cpu_supports("sse4.2") != 0;
  return has;
}
constexpr const char* kHwName = "sse4.2";
#elif defined(PALMTREE_CRC_ARM64)
__attribute__((target("+crc"))) std::uint32_t hw_update(std::uint32_t c, const std::uint8_t* p,
                                                        std::size_t size) {
  while (size >= 8) {
    std::uint64_t v;
    std::memcpy(&v, p, 8);
    c = __builtin_aarch64_crc32cx(c, v);
    p += 8;
    size -= 8;
  }
  while (size--) c = __builtin_aarch64_crc32cb(c, *p++);
  return c;
}
bool hw_available() {
  static const bool has = (getauxval(AT_HWCAP) & HWCAP_CRC32) != 0;
  return has;
}
constexpr const char* kHwName = "armv8-crc";
#endif

}  // namespace

std::uint32_t crc32c_table(const void* data, std::size_t size, std::uint32_t crc) {
  return ~table_update(~crc, static_cast<const std::uint8_t*>(data), size);
}

std::uint32_t crc32c(const void* data, std::size_t size, std::uint32_t crc) {
  const auto* p = static_cast<const std::uint8_t*>(data);
#if defined(PALMTREE_CRC_X86) || defined(PALMTREE_CRC_ARM64)
  if (hw_available()) return ~hw_update(~crc, p, size);
#endif
  return ~table_update(~crc, p, size);
}

const char* crc32c_backend() {
#if defined(PALMTREE_CRC_X86) || defined(PALMTREE_CRC_ARM64)
  if (hw_available()) return kHwName;
#endif
  return "table";
}

}  // namespace palmtree
