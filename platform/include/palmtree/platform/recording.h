// palmtree's own depth recording format (.ptrec): raw Z16 frames with timestamps, written by
// `palmtree record` and read back by the replay source. Full description: docs/sources.md.
//
// All fields little-endian. File header, 64 bytes:
//   0  char[8]  magic "PALMTREC"
//   8  u32      version (1)
//   12 u32      header size in bytes (64; readers skip extra bytes of a bigger header, <= 4096)
//   16 u32      width           20 u32 height          (1 .. 4096 each)
//   24 f32      depth unit in mm (sample s means s * unit mm; finite, > 0, <= 1000)
//   28 u32      flags: bit 0 = fx fy cx cy below are valid
//   32 u64      frame count, written when the file is closed (0 = unknown: the writer crashed
//               or is still writing; readers then count the frames by scanning)
//   40 f32 fx   44 f32 fy   48 f32 cx   52 f32 cy
//   56 u32      reserved (0)
//   60 u32      CRC-32 (IEEE) of bytes 0..59
// Then per frame a 24-byte record header and the samples:
//   0  char[4]  "PTFR"
//   4  i64      timestamp in microseconds (from the source)
//   12 u32      sequence number (from the source)
//   16 u32      payload bytes (= width * height * 2)
//   20 u32      CRC-32 of record bytes 4..19 followed by the payload
//   24 u16[width * height] samples, row-major
//
// Readers validate everything and never size an allocation from the file beyond one frame of at
// most 4096 x 4096 samples.
#pragma once

#include <palmtree/platform/source.h>

#include <cstdint>
#include <cstdio>
#include <string>
#include <vector>

namespace palmtree::platform {

inline constexpr char kRecordingMagic[8] = {'P', 'A', 'L', 'M', 'T', 'R', 'E', 'C'};
inline constexpr std::uint32_t kRecordingVersion = 1;
inline constexpr std::size_t kRecordingHeaderBytes = 64;
inline constexpr std::size_t kRecordHeaderBytes = 24;
inline constexpr int kRecordingMaxSide = 4096;

// CRC-32 (IEEE 802.3, as zlib's crc32): crc32_update(0, data, n) for a whole buffer; pass the
// previous value to continue.
std::uint32_t crc32_update(std::uint32_t crc, const void* data, std::size_t n);

struct RecordingInfo {
  int width = 0;
  int height = 0;
  float unit_mm = 1.0f;
  bool has_intrinsics = false;
  Intrinsics K{};                 // width/height mirror the fields above
  std::uint64_t frame_count = 0;  // as stored in the header (0 = not finalised)
};

// Writes a .ptrec file. Every failure throws train::Error naming the file.
class RecordingWriter {
 public:
  // Creates (truncates) `path` and writes the header with frame count 0.
  RecordingWriter(const std::string& path, const RecordingInfo& info);
  ~RecordingWriter();  // close(), errors ignored
  RecordingWriter(const RecordingWriter&) = delete;
  RecordingWriter& operator=(const RecordingWriter&) = delete;

  // Appends one frame; its size must match the header (throws otherwise).
  void write(const RawDepthFrame& frame);
  // Flushes and writes the frame count into the header. Idempotent.
  void close();
  std::uint64_t frames() const { return frames_; }
  const std::string& path() const { return path_; }

 private:
  std::string path_;
  RecordingInfo info_;
  std::FILE* f_ = nullptr;
  std::uint64_t frames_ = 0;
  std::vector<unsigned char> scratch_;  // one record, sized at open (no allocation per frame)
};

// Reads a .ptrec file. Opening validates the header and scans the record headers; a truncated or
// damaged tail is not an error but is reported (truncated(), report()).
class RecordingReader {
 public:
  // Throws train::Error naming the file: missing, too short, bad magic, unsupported version,
  // bad header checksum, sizes or unit out of range.
  explicit RecordingReader(const std::string& path);
  ~RecordingReader();
  RecordingReader(const RecordingReader&) = delete;
  RecordingReader& operator=(const RecordingReader&) = delete;

  const RecordingInfo& info() const { return info_; }
  const std::string& path() const { return path_; }
  // Number of complete frame records (the readable frames).
  std::size_t size() const { return frames_; }
  // The file ended inside a frame record (a crashed writer): that frame is not counted.
  bool truncated() const { return truncated_bytes_ > 0; }
  std::uint64_t truncated_bytes() const { return truncated_bytes_; }
  // Bytes after the last good record that do not start a record (damage); 0 normally.
  std::uint64_t garbage_bytes() const { return garbage_bytes_; }
  // The header's frame count was 0 (not finalised) or disagrees with the records found.
  bool count_mismatch() const { return info_.frame_count != frames_; }
  // Empty when the file is clean, else one line per problem ("... last frame truncated ...").
  std::string report() const;

  // Reads frame i (< size()) into `frame`; false with *error set on a checksum or read failure.
  bool read(std::size_t i, RawDepthFrame& frame, std::string* error = nullptr);

 private:
  std::string path_;
  RecordingInfo info_;
  std::FILE* f_ = nullptr;
  std::uint64_t header_bytes_ = kRecordingHeaderBytes;
  std::uint64_t record_bytes_ = 0;
  std::size_t frames_ = 0;
  std::uint64_t truncated_bytes_ = 0;
  std::uint64_t garbage_bytes_ = 0;
  std::vector<unsigned char> scratch_;
};

}  // namespace palmtree::platform
