// libFuzzer target over the .ptrec recording reader (platform RecordingReader: header checks,
// the record scan, frame reads with their checksums). Input byte 0 selects the mode: odd = the
// header's CRC-32 and every whole record's CRC-32 are rewritten first (so the fuzzer reaches the
// checks behind the checksums), even = the rest as it is. The reader reports bad input by
// throwing train::Error from its constructor or by read() returning false with a message;
// anything else (a crash, an out-of-bounds access, another exception) is a finding.
#include <palmtree/platform/recording.h>
#include <palmtree/train/frame.h>

#include <unistd.h>

#include <algorithm>
#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>
#include <vector>

namespace {

const std::string& path() {
  static const std::string p = [] {
    const auto d = std::filesystem::temp_directory_path() /
                   ("palmtree_fuzz_recording_" + std::to_string(::getpid()));
    std::filesystem::create_directories(d);
    return (d / "in.ptrec").string();
  }();
  return p;
}

std::uint32_t u32(const std::vector<unsigned char>& b, std::size_t at) {
  return static_cast<std::uint32_t>(b[at]) | static_cast<std::uint32_t>(b[at + 1]) << 8 |
         static_cast<std::uint32_t>(b[at + 2]) << 16 | static_cast<std::uint32_t>(b[at + 3]) << 24;
}
void put_u32(std::vector<unsigned char>& b, std::size_t at, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) b[at + i] = static_cast<unsigned char>(v >> (8 * i));
}

// Rewrites the header CRC (bytes 60..63 over 0..59) and, when the header's size fields make
// sense, the CRC of every whole record after it.
void reseal(std::vector<unsigned char>& b) {
  using palmtree::platform::crc32_update;
  if (b.size() < 64) return;
  put_u32(b, 60, crc32_update(0, b.data(), 60));
  const std::uint64_t header = u32(b, 12), w = u32(b, 16), h = u32(b, 20);
  if (header < 64 || header > 4096 || w < 1 || h < 1 || w > 4096 || h > 4096) return;
  const std::uint64_t record = 24 + 2 * w * h;
  for (std::uint64_t at = header; at + record <= b.size(); at += record) {
    std::uint32_t crc = crc32_update(0, b.data() + at + 4, 16);
    crc = crc32_update(crc, b.data() + at + 24, record - 24);
    put_u32(b, at + 20, crc);
  }
}

}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  std::vector<unsigned char> file(data + 1, data + size);
  if ((data[0] & 1) != 0) reseal(file);
  if (std::FILE* f = std::fopen(path().c_str(), "wb")) {
    if (!file.empty()) std::fwrite(file.data(), 1, file.size(), f);
    std::fclose(f);
  } else {
    return 0;
  }
  try {
    palmtree::platform::RecordingReader r(path());
    const palmtree::platform::RecordingInfo& info = r.info();
    if (info.width < 1 || info.height < 1) __builtin_trap();  // the constructor checked them
    (void)r.report();
    palmtree::platform::RawDepthFrame frame;
    const std::size_t n = std::min<std::size_t>(r.size(), 16);
    for (std::size_t i = 0; i <= n; ++i) {  // i == n: one past the frames read (or the end)
      std::string err;
      if (r.read(i, frame, &err)) {
        if (i >= r.size() || frame.width != info.width || frame.height != info.height ||
            frame.storage.size() < frame.pixels())
          __builtin_trap();
      } else if (err.empty()) {
        __builtin_trap();  // a failure must say why
      }
    }
  } catch (const palmtree::train::Error& e) {
    if (e.what()[0] == '\0') __builtin_trap();
  }
  return 0;
}
