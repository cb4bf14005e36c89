// CRC-32C (Castagnoli, polynomial 0x1EDC6F41, reflected 0x82F63B78), the checksum of palmtree
// model files. Software table implementation (no heap, no exceptions); usable at init time on
// any target. Check value: crc32c("123456789", 9) == 0xE3069283.
#pragma once

#include <cstddef>
#include <cstdint>

namespace palmtree {

// CRC-32C of `size` bytes at `data`. To checksum a buffer in pieces, pass the previous result
// as `crc`: crc32c(b, nb, crc32c(a, na)) == crc32c(a followed by b).
std::uint32_t crc32c(const void* data, std::size_t size, std::uint32_t crc = 0);

}  // namespace palmtree
