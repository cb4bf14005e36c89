// CRC-32C (Castagnoli, polynomial 0x1EDC6F41, reflected 0x82F63B78), the checksum of palmtree
// model files. No heap, no exceptions; usable at init time on any target. Check value:
// crc32c("123456789", 9) == 0xE3069283.
//
// crc32c() uses the CPU's CRC-32C instruction where there is one, chosen at run time: SSE4.2
// `crc32` on x86-64, the ARMv8 CRC extension's `crc32c` on aarch64 (HWCAP_CRC32); elsewhere
// (armv7, or CPUs without them) a slicing-by-4 table. Every path gives the same value.
#pragma once

#include <cstddef>
#include <cstdint>

namespace palmtree {

// CRC-32C of `size` bytes at `data`. To checksum a buffer in pieces, pass the previous result
// as `crc`: crc32c(b, nb, crc32c(a, na)) == crc32c(a followed by b).
std::uint32_t crc32c(const void* data, std::size_t size, std::uint32_t crc = 0);

// The table implementation alone (the reference the tests compare the instruction path with).
std::uint32_t crc32c_table(const void* data, std::size_t size, std::uint32_t crc = 0);

// What crc32c() runs on this CPU: "sse4.2", "armv8-crc" or "table".
const char* crc32c_backend();

}  // namespace palmtree
