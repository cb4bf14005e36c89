// Depth sources for the device side: the DepthSource interface every source implements
// (V4L2, replay, and later libcamera and the synthetic live source), the raw 16-bit frame they
// deliver, source spec strings ("v4l2:/dev/video0?unit=0.125") and the factory that turns a spec
// into a source. User guide: docs/sources.md.
//
// Error handling: setting a source up (spec parsing, make_source) throws SourceError with a
// message naming the spec/device; the streaming calls (open, start, next, reopen) return a
// SourceStatus instead, so a capture loop never needs exceptions.
#pragma once

#include <palmtree/types.h>

#include <cstddef>
#include <cstdint>
#include <functional>
#include <memory>
#include <span>
#include <stdexcept>
#include <string>
#include <utility>
#include <vector>

namespace palmtree::platform {

// Setup failure (malformed spec, unknown source kind, source not built in this binary).
struct SourceError : std::runtime_error {
  using std::runtime_error::runtime_error;
};

enum class SourceCode : int {
  kOk = 0,
  kTimeout,       // no frame within the timeout (a stall); the stream may continue
  kEnd,           // the source has no more frames (end of a replay)
  kDisconnected,  // the device went away (unplugged); call reopen() until it succeeds
  kError,         // anything else; the message says what
};
const char* to_string(SourceCode c);

struct SourceStatus {
  SourceCode code = SourceCode::kOk;
  std::string message;  // empty for kOk (so a successful call never allocates)

  bool ok() const { return code == SourceCode::kOk; }
  static SourceStatus Ok() { return {}; }
  static SourceStatus make(SourceCode c, std::string msg) { return {c, std::move(msg)}; }
};

// One raw depth frame: width x height little-endian-decoded uint16 samples, row-major; a sample
// s means s * unit_mm millimetres, 0 = no measurement.
//
// The samples live in `storage`, which belongs to the caller's frame object and is reused: a
// source resizes it to width * height on the first frame (or when the resolution changes) and
// afterwards only copies into it, so a capture loop that keeps one RawDepthFrame allocates
// nothing per frame. Call reserve() after open() to move even that first allocation out of the
// loop. The frame stays valid until the caller passes it to next() again.
struct RawDepthFrame {
  int width = 0;
  int height = 0;
  float unit_mm = 1.0f;
  std::int64_t timestamp_us = 0;  // from the source (driver timestamp, recorded time, ...)
  std::uint32_t sequence = 0;     // from the source; consecutive unless frames were dropped
  std::vector<std::uint16_t> storage;

  std::size_t pixels() const { return static_cast<std::size_t>(width) * height; }
  std::span<const std::uint16_t> samples() const { return {storage.data(), pixels()}; }
  std::span<std::uint16_t> samples() { return {storage.data(), pixels()}; }
  std::uint16_t at(int u, int v) const { return storage[static_cast<std::size_t>(v) * width + u]; }
  // Makes storage hold w * h samples (allocates only if it is too small).
  void reserve(int w, int h) {
    const std::size_t n = static_cast<std::size_t>(w) * h;
    if (storage.size() < n) storage.resize(n);
  }
  // Sets the size and makes storage big enough (used by sources).
  void shape(int w, int h) {
    width = w;
    height = h;
    reserve(w, h);
  }
};

// Raw samples -> float millimetres (s * unit_mm, 0 stays 0) into a caller-provided buffer.
// Returns false (writing nothing) when `out` is smaller than `raw`.
bool to_millimetres(std::span<const std::uint16_t> raw, float unit_mm, std::span<float> out);
inline bool to_millimetres(const RawDepthFrame& f, std::span<float> out) {
  return to_millimetres(f.samples(), f.unit_mm, out);
}

// What a source delivers, known after open().
struct SourceInfo {
  int width = 0;
  int height = 0;
  float unit_mm = 1.0f;
  double fps = 0.0;             // nominal frame rate, 0 = unknown
  bool has_intrinsics = false;  // K below comes from the source or the spec
  Intrinsics K{};               // when !has_intrinsics: the MSRA camera scaled to width
  std::string format;           // e.g. "Z16 ", "Y16 ", "ptrec", "msra", "png"
};

// Counters since construction (not reset by reopen()).
struct SourceStats {
  std::uint64_t frames = 0;       // frames handed out
  std::uint64_t drops = 0;        // frames skipped (older ready frames discarded, sequence gaps)
  std::uint64_t timeouts = 0;     // next() calls that returned kTimeout (stalls)
  std::uint64_t errors = 0;       // next() calls that returned kError
  std::uint64_t disconnects = 0;  // kDisconnected events
  std::uint64_t reconnects = 0;   // successful reopen() calls after a disconnect
  std::uint64_t retries = 0;      // interrupted system calls retried transparently (EINTR)
};

class DepthSource {
 public:
  virtual ~DepthSource() = default;
  DepthSource() = default;
  DepthSource(const DepthSource&) = delete;
  DepthSource& operator=(const DepthSource&) = delete;

  // Acquires and configures the source (opens the device/file, negotiates the format).
  virtual SourceStatus open() = 0;
  // Starts delivering frames (STREAMON, replay clock start). open() must have succeeded.
  virtual SourceStatus start() = 0;
  // Waits up to timeout_ms (< 0: forever, 0: poll) for the next frame and copies it into
  // `frame`. kOk fills the frame; any other code leaves it untouched.
  virtual SourceStatus next(RawDepthFrame& frame, int timeout_ms) = 0;
  // Stops delivering frames (STREAMOFF). Safe to call at any time.
  virtual void stop() = 0;
  // Releases everything open() acquired. Safe to call at any time, also after a disconnect.
  virtual void close() = 0;
  // close(), open(), start(): after kDisconnected call this (with a wait between calls) until
  // it returns kOk; a device that is not back yet gives kDisconnected again.
  virtual SourceStatus reopen();

  virtual SourceInfo info() const = 0;
  virtual SourceStats stats() const = 0;
  // Human-readable: what this source reads ("v4l2 /dev/video0 (Z16  640x480 @30 fps)").
  virtual std::string description() const = 0;
};

// ---- Source specs ------------------------------------------------------------------------------
//   v4l2:/dev/video0[?unit=0.125&width=640&height=480&fps=30&format=z16|y16|grey&fx=..&fy=..&cx=..&cy=..]
//   replay:PATH[?speed=recorded|fast|loop&loop=0|1&unit=1&fps=30&fx=..]   (PATH: .ptrec, MSRA
//   folder, PNG folder) synth[:NAME][?...]          reserved: implemented by the synthetic live
//   source (not built here) libcamera:ID[?...]          reserved: libcamera support (not built
//   here)
// The target runs up to the first '?'; parameters are key=value separated by '&'.
enum class SourceKind { kV4l2, kReplay, kSynth, kLibcamera };
const char* to_string(SourceKind k);

struct SourceSpec {
  SourceKind kind = SourceKind::kV4l2;
  std::string target;                                       // device path, replay path, camera id
  std::vector<std::pair<std::string, std::string>> params;  // in spec order, keys unique
  std::string text;                                         // the spec as given

  bool has(const std::string& key) const;
  // The value of `key` or `fallback`.
  std::string get(const std::string& key, const std::string& fallback = "") const;
  // Typed getters; throw SourceError naming the spec and key on a malformed value or one
  // outside [lo, hi].
  double get_double(const std::string& key, double fallback, double lo, double hi) const;
  int get_int(const std::string& key, int fallback, int lo, int hi) const;
  // The intrinsics from fx, fy, cx, cy (all four or none; throws when only some are given).
  bool get_intrinsics(Intrinsics& K) const;
};

// Parses and validates a spec (known kind, well-formed parameters, known keys and valid values
// for the kinds built here). Throws SourceError with the reason.
SourceSpec parse_source_spec(const std::string& text);

// Makes the source for a spec. V4L2 and replay are built in; synth and libcamera need a factory
// registered by the code that implements them, and without one this throws SourceError
// "... is not built in this binary". The returned source is not opened yet.
std::unique_ptr<DepthSource> make_source(const SourceSpec& spec);
std::unique_ptr<DepthSource> make_source(const std::string& spec);

using SourceFactory = std::function<std::unique_ptr<DepthSource>(const SourceSpec&)>;
// Installs (or replaces) the factory for a kind; for the sources implemented outside this file
// (synth, libcamera). Call it explicitly at startup (static registrars in a static library are
// dropped by the linker unless referenced).
void register_source_factory(SourceKind kind, SourceFactory factory);

// The MSRA camera scaled to a w x h image (the guess used when a source has no intrinsics).
Intrinsics default_intrinsics(int w, int h);

// "Z16 " style string for a V4L2 fourcc (non-printable bytes as '?').
inline std::string fourcc_to_string(std::uint32_t fourcc) {
  std::string s(4, ' ');
  for (int i = 0; i < 4; ++i) {
    const char c = static_cast<char>((fourcc >> (8 * i)) & 0xFF);
    s[static_cast<std::size_t>(i)] = (c >= 32 && c < 127) ? c : '?';
  }
  return s;
}

}  // namespace palmtree::platform
