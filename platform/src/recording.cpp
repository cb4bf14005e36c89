// .ptrec writer and reader (format in recording.h and docs/sources.md).
#include <palmtree/platform/recording.h>
#include <palmtree/train/frame.h>

#include <array>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstring>

namespace palmtree::platform {

namespace {

constexpr std::array<std::uint32_t, 256> make_crc_table() {
  std::array<std::uint32_t, 256> t{};
  for (std::uint32_t i = 0; i < 256; ++i) {
    std::uint32_t c = i;
    for (int k = 0; k < 8; ++k) c = (c & 1u) ? 0xEDB88320u ^ (c >> 1) : c >> 1;
    t[i] = c;
  }
  return t;
}
constexpr std::array<std::uint32_t, 256> kCrcTable = make_crc_table();

void put_u32(unsigned char* p, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) p[i] = static_cast<unsigned char>(v >> (8 * i));
}
void put_u64(unsigned char* p, std::uint64_t v) {
  for (int i = 0; i < 8; ++i) p[i] = static_cast<unsigned char>(v >> (8 * i));
}
void put_f32(unsigned char* p, float v) { put_u32(p, std::bit_cast<std::uint32_t>(v)); }
std::uint32_t get_u32(const unsigned char* p) {
  std::uint32_t v = 0;
  for (int i = 3; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}
std::uint64_t get_u64(const unsigned char* p) {
  std::uint64_t v = 0;
  for (int i = 7; i >= 0; --i) v = (v << 8) | p[i];
  return v;
}
float get_f32(const unsigned char* p) { return std::bit_cast<float>(get_u32(p)); }

constexpr char kRecordMarker[4] = {'P', 'T', 'F', 'R'};

[[noreturn]] void io_error(const std::string& path, const std::string& what) {
  throw train::Error(path + ": " + what);
}

std::string errno_str() { return std::strerror(errno); }

void encode_header(unsigned char* h, const RecordingInfo& info) {
  std::memset(h, 0, kRecordingHeaderBytes);
  std::memcpy(h, kRecordingMagic, 8);
  put_u32(h + 8, kRecordingVersion);
  put_u32(h + 12, static_cast<std::uint32_t>(kRecordingHeaderBytes));
  put_u32(h + 16, static_cast<std::uint32_t>(info.width));
  put_u32(h + 20, static_cast<std::uint32_t>(info.height));
  put_f32(h + 24, info.unit_mm);
  put_u32(h + 28, info.has_intrinsics ? 1u : 0u);
  put_u64(h + 32, info.frame_count);
  put_f32(h + 40, info.has_intrinsics ? info.K.fx : 0.0f);
  put_f32(h + 44, info.has_intrinsics ? info.K.fy : 0.0f);
  put_f32(h + 48, info.has_intrinsics ? info.K.cx : 0.0f);
  put_f32(h + 52, info.has_intrinsics ? info.K.cy : 0.0f);
  put_u32(h + 60, crc32_update(0, h, 60));
}

void check_size(const std::string& path, int w, int h) {
  if (w < 1 || h < 1 || w > kRecordingMaxSide || h > kRecordingMaxSide)
    io_error(path,
             "frame size " + std::to_string(w) + "x" + std::to_string(h) + " outside 1..4096");
}

}  // namespace

std::uint32_t crc32_update(std::uint32_t crc, const void* data, std::size_t n) {
  const auto* p = static_cast<const unsigned char*>(data);
  crc = ~crc;
  for (std::size_t i = 0; i < n; ++i) crc = kCrcTable[(crc ^ p[i]) & 0xFFu] ^ (crc >> 8);
  return ~crc;
}

// ---- Writer -------------------------------------------------------------------------------------

RecordingWriter::RecordingWriter(const std::string& path, const RecordingInfo& info)
    : path_(path), info_(info) {
  check_size(path_, info_.width, info_.height);
  if (!std::isfinite(info_.unit_mm) || info_.unit_mm <= 0.0f || info_.unit_mm > 1000.0f)
    io_error(path_, "depth unit " + std::to_string(info_.unit_mm) + " mm outside (0, 1000]");
  info_.frame_count = 0;
  info_.K.width = info_.width;
  info_.K.height = info_.height;
  f_ = std::fopen(path_.c_str(), "wb");
  if (!f_) io_error(path_, "cannot create: " + errno_str());
  unsigned char h[kRecordingHeaderBytes];
  encode_header(h, info_);
  if (std::fwrite(h, 1, sizeof h, f_) != sizeof h) {
    const std::string e = errno_str();
    std::fclose(f_);
    f_ = nullptr;
    io_error(path_, "write failed: " + e);
  }
  scratch_.resize(kRecordHeaderBytes + 2u * static_cast<std::size_t>(info_.width) * info_.height);
}

RecordingWriter::~RecordingWriter() {
  try {
    close();
  } catch (...) {
  }
}

void RecordingWriter::write(const RawDepthFrame& frame) {
  if (!f_) io_error(path_, "write after close");
  if (frame.width != info_.width || frame.height != info_.height)
    io_error(path_, "frame " + std::to_string(frames_) + " is " + std::to_string(frame.width) +
                        "x" + std::to_string(frame.height) + ", the recording is " +
                        std::to_string(info_.width) + "x" + std::to_string(info_.height));
  if (frame.storage.size() < frame.pixels())
    io_error(path_, "frame " + std::to_string(frames_) + " has too few samples");
  if (frame.unit_mm != info_.unit_mm)
    io_error(path_, "frame " + std::to_string(frames_) + " has depth unit " +
                        std::to_string(frame.unit_mm) + " mm, the recording " +
                        std::to_string(info_.unit_mm) + " mm");
  unsigned char* r = scratch_.data();
  const std::size_t payload = 2u * frame.pixels();
  std::memcpy(r, kRecordMarker, 4);
  put_u64(r + 4, static_cast<std::uint64_t>(frame.timestamp_us));
  put_u32(r + 12, frame.sequence);
  put_u32(r + 16, static_cast<std::uint32_t>(payload));
  unsigned char* s = r + kRecordHeaderBytes;
  if constexpr (std::endian::native == std::endian::little) {
    std::memcpy(s, frame.storage.data(), payload);
  } else {
    for (std::size_t i = 0; i < frame.pixels(); ++i) {
      s[2 * i] = static_cast<unsigned char>(frame.storage[i] & 0xFF);
      s[2 * i + 1] = static_cast<unsigned char>(frame.storage[i] >> 8);
    }
  }
  std::uint32_t crc = crc32_update(0, r + 4, 16);
  crc = crc32_update(crc, s, payload);
  put_u32(r + 20, crc);
  if (std::fwrite(r, 1, kRecordHeaderBytes + payload, f_) != kRecordHeaderBytes + payload)
    io_error(path_, "write of frame " + std::to_string(frames_) + " failed: " + errno_str());
  ++frames_;
}

void RecordingWriter::close() {
  if (!f_) return;
  std::FILE* f = f_;
  f_ = nullptr;
  info_.frame_count = frames_;
  unsigned char h[kRecordingHeaderBytes];
  encode_header(h, info_);
  bool ok = std::fflush(f) == 0;
  ok = ok && std::fseek(f, 0, SEEK_SET) == 0;
  ok = ok && std::fwrite(h, 1, sizeof h, f) == sizeof h;
  std::string e = ok ? std::string() : errno_str();
  if (std::fclose(f) != 0 && ok) {
    ok = false;
    e = errno_str();
  }
  if (!ok) io_error(path_, "finalising failed: " + e);
}

// ---- Reader -------------------------------------------------------------------------------------

RecordingReader::RecordingReader(const std::string& path) : path_(path) {
  f_ = std::fopen(path_.c_str(), "rb");
  if (!f_) io_error(path_, "cannot open recording: " + errno_str());
  try {
    if (std::fseek(f_, 0, SEEK_END) != 0) io_error(path_, "cannot seek: " + errno_str());
    const long long file_size = ftello(f_);
    if (file_size < 0) io_error(path_, "cannot tell size: " + errno_str());
    std::rewind(f_);
    unsigned char h[kRecordingHeaderBytes];
    const std::size_t got = std::fread(h, 1, sizeof h, f_);
    if (got >= 8 && std::memcmp(h, kRecordingMagic, 8) != 0)
      io_error(path_, "not a palmtree recording (bad magic; expected \"PALMTREC\")");
    if (got < sizeof h)
      io_error(path_, "too short for a recording header (" + std::to_string(got) + " of 64 bytes)");
    const std::uint32_t version = get_u32(h + 8);
    if (version != kRecordingVersion)
      io_error(path_, "unsupported recording version " + std::to_string(version) +
                          " (this build reads version 1)");
    if (get_u32(h + 60) != crc32_update(0, h, 60))
      io_error(path_, "header checksum mismatch (damaged header)");
    const std::uint32_t hb = get_u32(h + 12);
    if (hb < kRecordingHeaderBytes || hb > 4096)
      io_error(path_, "header size " + std::to_string(hb) + " outside 64..4096");
    header_bytes_ = hb;
    const std::uint32_t w = get_u32(h + 16);
    const std::uint32_t hh = get_u32(h + 20);
    if (w < 1 || hh < 1 || w > kRecordingMaxSide || hh > kRecordingMaxSide)
      io_error(path_,
               "frame size " + std::to_string(w) + "x" + std::to_string(hh) + " outside 1..4096");
    info_.width = static_cast<int>(w);
    info_.height = static_cast<int>(hh);
    info_.unit_mm = get_f32(h + 24);
    if (!std::isfinite(info_.unit_mm) || info_.unit_mm <= 0.0f || info_.unit_mm > 1000.0f)
      io_error(path_, "depth unit " + std::to_string(info_.unit_mm) + " mm outside (0, 1000]");
    info_.has_intrinsics = (get_u32(h + 28) & 1u) != 0;
    info_.frame_count = get_u64(h + 32);
    info_.K.fx = get_f32(h + 40);
    info_.K.fy = get_f32(h + 44);
    info_.K.cx = get_f32(h + 48);
    info_.K.cy = get_f32(h + 52);
    info_.K.width = info_.width;
    info_.K.height = info_.height;
    if (info_.has_intrinsics &&
        !(std::isfinite(info_.K.fx) && std::isfinite(info_.K.fy) && std::isfinite(info_.K.cx) &&
          std::isfinite(info_.K.cy) && info_.K.fx > 0.0f && info_.K.fy > 0.0f))
      io_error(path_, "invalid intrinsics in the header");
    if (!info_.has_intrinsics) info_.K = default_intrinsics(info_.width, info_.height);

    const std::uint64_t payload = 2ull * w * hh;
    record_bytes_ = kRecordHeaderBytes + payload;
    // Scan the record headers (fixed-size records, so no index is needed).
    std::uint64_t pos = header_bytes_;
    const auto size = static_cast<std::uint64_t>(file_size);
    if (size < header_bytes_) io_error(path_, "too short for its header size");
    while (pos < size) {
      if (size - pos < kRecordHeaderBytes) {
        truncated_bytes_ = size - pos;
        break;
      }
      unsigned char r[kRecordHeaderBytes];
      if (fseeko(f_, static_cast<off_t>(pos), SEEK_SET) != 0 ||
          std::fread(r, 1, sizeof r, f_) != sizeof r)
        io_error(path_, "read failed at byte " + std::to_string(pos) + ": " + errno_str());
      if (std::memcmp(r, kRecordMarker, 4) != 0 || get_u32(r + 16) != payload) {
        garbage_bytes_ = size - pos;
        break;
      }
      if (size - pos < record_bytes_) {
        truncated_bytes_ = size - pos;
        break;
      }
      ++frames_;
      pos += record_bytes_;
    }
    scratch_.resize(record_bytes_);
  } catch (...) {
    std::fclose(f_);
    f_ = nullptr;
    throw;
  }
}

RecordingReader::~RecordingReader() {
  if (f_) std::fclose(f_);
}

std::string RecordingReader::report() const {
  std::string s;
  if (info_.frame_count == 0)
    s += path_ + ": not finalised (frame count 0: the writer stopped without closing); " +
         std::to_string(frames_) + " frames found by scanning\n";
  else if (info_.frame_count != frames_)
    s += path_ + ": header says " + std::to_string(info_.frame_count) + " frames, " +
         std::to_string(frames_) + " found\n";
  if (truncated_bytes_ > 0)
    s += path_ + ": last frame truncated (" + std::to_string(truncated_bytes_) + " of " +
         std::to_string(record_bytes_) + " bytes), 1 frame lost\n";
  if (garbage_bytes_ > 0)
    s += path_ + ": " + std::to_string(garbage_bytes_) + " damaged bytes after frame " +
         std::to_string(frames_) + " (no record marker), ignored\n";
  return s;
}

bool RecordingReader::read(std::size_t i, RawDepthFrame& frame, std::string* error) {
  auto fail = [&](const std::string& why) {
    if (error) *error = path_ + ": frame " + std::to_string(i) + ": " + why;
    return false;
  };
  if (i >= frames_) return fail("out of range (" + std::to_string(frames_) + " frames)");
  const std::uint64_t pos = header_bytes_ + static_cast<std::uint64_t>(i) * record_bytes_;
  if (fseeko(f_, static_cast<off_t>(pos), SEEK_SET) != 0 ||
      std::fread(scratch_.data(), 1, record_bytes_, f_) != record_bytes_)
    return fail("read failed");
  const unsigned char* r = scratch_.data();
  const std::size_t payload = record_bytes_ - kRecordHeaderBytes;
  if (std::memcmp(r, kRecordMarker, 4) != 0 || get_u32(r + 16) != payload)
    return fail("bad record header");
  std::uint32_t crc = crc32_update(0, r + 4, 16);
  crc = crc32_update(crc, r + kRecordHeaderBytes, payload);
  if (crc != get_u32(r + 20)) return fail("checksum mismatch (damaged frame)");
  frame.shape(info_.width, info_.height);
  frame.unit_mm = info_.unit_mm;
  frame.timestamp_us = static_cast<std::int64_t>(get_u64(r + 4));
  frame.sequence = get_u32(r + 12);
  const unsigned char* s = r + kRecordHeaderBytes;
  if constexpr (std::endian::native == std::endian::little) {
    std::memcpy(frame.storage.data(), s, payload);
  } else {
    for (std::size_t k = 0; k < frame.pixels(); ++k)
      frame.storage[k] = static_cast<std::uint16_t>(s[2 * k] | (s[2 * k + 1] << 8));
  }
  return true;
}

}  // namespace palmtree::platform
