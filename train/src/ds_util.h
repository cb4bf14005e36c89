// Internal helpers shared by the dataset readers (not installed).
#pragma once

#include <palmtree/train/frame.h>
#include <palmtree/train/png_io.h>

#include <array>
#include <bit>
#include <cerrno>
#include <cmath>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <filesystem>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace palmtree::train::ds {

struct FileCloser {
  void operator()(std::FILE* f) const {
    if (f) std::fclose(f);
  }
};
using File = std::unique_ptr<std::FILE, FileCloser>;

inline File open_read(const std::string& path) {
  std::error_code ec;
  if (std::filesystem::is_directory(path, ec)) throw Error(path + ": is a directory, not a file");
  File f(std::fopen(path.c_str(), "rb"));
  if (!f) throw Error(path + ": cannot open (" + std::strerror(errno) + ")");
  return f;
}

// Size of an open file in bytes.
inline long long file_size(std::FILE* f, const std::string& path) {
  if (std::fseek(f, 0, SEEK_END) != 0) throw Error(path + ": cannot seek");
  const long long n = std::ftell(f);
  if (n < 0 || std::fseek(f, 0, SEEK_SET) != 0) throw Error(path + ": cannot seek");
  return n;
}

inline void read_exact(std::FILE* f, void* dst, std::size_t n, const std::string& path) {
  if (n != 0 && std::fread(dst, 1, n, f) != n) throw Error(path + ": truncated file");
}

inline std::int32_t le_i32(const unsigned char* p) {
  return static_cast<std::int32_t>(
      static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
      (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24));
}
inline float le_f32(const unsigned char* p) {
  const std::uint32_t u = static_cast<std::uint32_t>(le_i32(p));
  float f;
  std::memcpy(&f, &u, 4);
  return f;
}
// Reads n little-endian float32 values into dst: straight into it on a little-endian host (one
// read, no pass; a frame's normals are 230,400 floats), through a byte buffer otherwise.
inline void read_le_f32s(std::FILE* f, float* dst, std::size_t n, const std::string& path) {
  if constexpr (std::endian::native == std::endian::little) {
    read_exact(f, dst, n * sizeof(float), path);
  } else {
    std::vector<unsigned char> raw(n * 4);
    read_exact(f, raw.data(), raw.size(), path);
    for (std::size_t i = 0; i < n; ++i) dst[i] = le_f32(raw.data() + 4 * i);
  }
}
// The index of the first value in [v, v + n) that is not finite or (with negative) below zero;
// n when there is none. A branch-free pass over the bits first (it vectorises), the search only
// when it found one.
inline std::size_t first_bad_f32(const float* v, std::size_t n, bool negative) {
  std::uint32_t any = 0;
  for (std::size_t i = 0; i < n; ++i) {
    std::uint32_t u;
    std::memcpy(&u, v + i, 4);
    // Exponent all ones: infinite or NaN. Sign set and not -0: below zero.
    const bool bad = (u & 0x7f800000u) == 0x7f800000u || (negative && u > 0x80000000u);
    any |= bad;
  }
  if (!any) return n;
  for (std::size_t i = 0; i < n; ++i)
    if (!std::isfinite(v[i]) || (negative && v[i] < 0.f)) return i;
  return n;
}
inline void put_le_u32(unsigned char* p, std::uint32_t u) {
  p[0] = static_cast<unsigned char>(u);
  p[1] = static_cast<unsigned char>(u >> 8);
  p[2] = static_cast<unsigned char>(u >> 16);
  p[3] = static_cast<unsigned char>(u >> 24);
}
inline void put_le_f32(unsigned char* p, float f) {
  std::uint32_t u;
  std::memcpy(&u, &f, 4);
  put_le_u32(p, u);
}

// Writes a whole buffer to a new file (replaced if present).
inline void write_file(const std::string& path, const void* data, std::size_t n) {
  File f(std::fopen(path.c_str(), "wb"));
  if (!f) throw Error(path + ": cannot open for writing (" + std::strerror(errno) + ")");
  if (n != 0 && std::fwrite(data, 1, n, f.get()) != n) throw Error(path + ": write failed");
  if (std::fflush(f.get()) != 0) throw Error(path + ": write failed");
}

// Parses whitespace-separated floats from a line. Returns false (with *what) on a token that is
// not a number or is not finite.
inline bool parse_floats(const char* s, std::vector<float>& out, std::string* what) {
  out.clear();
  while (true) {
    while (*s == ' ' || *s == '\t' || *s == '\r' || *s == '\n') ++s;
    if (*s == '\0') return true;
    char* end = nullptr;
    errno = 0;
    const double v = std::strtod(s, &end);
    if (end == s) {
      const char* e = s;
      while (*e && *e != ' ' && *e != '\t' && *e != '\r' && *e != '\n') ++e;
      *what = "value " + std::to_string(out.size() + 1) + " ('" + std::string(s, e) +
              "') is not a number";
      return false;
    }
    if (!std::isfinite(v) || std::fabs(v) > 3.0e38) {
      *what = "value " + std::to_string(out.size() + 1) + " ('" +
              std::string(s, static_cast<const char*>(end)) + "') is not finite";
      return false;
    }
    out.push_back(static_cast<float>(v));
    s = end;
    if (*s != '\0' && *s != ' ' && *s != '\t' && *s != '\r' && *s != '\n') {
      *what = "value " + std::to_string(out.size()) + " is followed by garbage";
      return false;
    }
  }
}

// Reads all lines of a text file (at most max_bytes), without the line terminators.
// The largest label file the dataset readers read (ICVL, NYU text labels).
inline constexpr long long kMaxLabelBytes = 512ll << 20;

inline std::vector<std::string> read_lines(const std::string& path, long long max_bytes) {
  File f = open_read(path);
  const long long n = file_size(f.get(), path);
  if (n > max_bytes)
    throw Error(path + ": file too large (" + std::to_string(n) + " bytes, limit " +
                std::to_string(max_bytes) + ")");
  std::string text(static_cast<std::size_t>(n), '\0');
  read_exact(f.get(), text.data(), text.size(), path);
  std::vector<std::string> lines;
  std::size_t b = 0;
  for (std::size_t i = 0; i < text.size(); ++i) {
    if (text[i] == '\n') {
      lines.push_back(text.substr(b, i - b));
      b = i + 1;
    }
  }
  if (b < text.size()) lines.push_back(text.substr(b));
  for (auto& l : lines)
    if (!l.empty() && l.back() == '\r') l.pop_back();
  return lines;
}

inline bool is_blank(const std::string& s) {
  for (char c : s)
    if (c != ' ' && c != '\t' && c != '\r') return false;
  return true;
}

inline void check_intrinsics(const Intrinsics& K, const std::string& what) {
  if (!(K.width > 0 && K.height > 0 && K.width <= 4096 && K.height <= 4096))
    throw Error(what + ": bad image size in intrinsics (" + std::to_string(K.width) + "x" +
                std::to_string(K.height) + ")");
  if (!(std::isfinite(K.fx) && std::isfinite(K.fy) && std::isfinite(K.cx) && std::isfinite(K.cy) &&
        K.fx > 0 && K.fy > 0))
    throw Error(what + ": bad focal length / principal point in intrinsics");
}

// The uvd label files (ICVL's, NYU's text labels): one frame a line, a name, then 3 x N values
// u v d with d > 0, back-projected with K into Label::xyz. name_required (ICVL): the first token
// is the image's name; otherwise a first token that does not start like a number is taken as
// the name. A malformed line throws naming the file and line, or with skip_bad is skipped and
// counted in *skipped. Label: {name, uvd[N], xyz[N]}.
template <class Label, std::size_t N>
std::vector<Label> read_uvd_labels(const std::string& path, bool skip_bad, std::size_t* skipped,
                                   const Intrinsics& K, bool name_required,
                                   const std::array<const char*, N>& joint_names) {
  check_intrinsics(K, path);
  const auto lines = read_lines(path, kMaxLabelBytes);
  std::vector<Label> out;
  std::vector<float> v;
  std::string what;
  std::size_t bad = 0;
  for (std::size_t ln = 0; ln < lines.size(); ++ln) {
    const std::string& l = lines[ln];
    if (is_blank(l)) continue;
    Label lab;
    const char* s = l.c_str();
    const std::size_t b = l.find_first_not_of(" \t");
    const char c0 = l[b];
    const bool named =
        name_required || !((c0 >= '0' && c0 <= '9') || c0 == '-' || c0 == '+' || c0 == '.');
    bool ok = true;
    if (named) {
      const std::size_t e = l.find_first_of(" \t", b);
      lab.name = l.substr(b, e == std::string::npos ? std::string::npos : e - b);
      s = e == std::string::npos ? "" : l.c_str() + e;
      if (name_required && e == std::string::npos) {
        what = "no values after the image name";
        ok = false;
      }
    }
    ok = ok && parse_floats(s, v, &what);
    if (ok && v.size() != 3 * N) {
      // Appended piecewise: GCC 12 on 32-bit ARM flags "literal" + std::string&& with a false
      // -Wrestrict (GCC bug 105329).
      what = "expected ";
      what += std::to_string(3 * N);
      what += " values (";
      what += std::to_string(N);
      what += " joints x u v d), got ";
      what += std::to_string(v.size());
      ok = false;
    }
    for (std::size_t k = 0; ok && k < N; ++k) {
      lab.uvd[k] = Eigen::Vector3f(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
      if (!(lab.uvd[k].z() > 0.0f)) {
        what = "joint " + std::to_string(k) + " (" + joint_names[k] + ") has depth <= 0";
        ok = false;
      }
      lab.xyz[k] = K.backproject(lab.uvd[k].x(), lab.uvd[k].y(), lab.uvd[k].z());
    }
    if (!ok) {
      if (!skip_bad) throw Error(path + ": line " + std::to_string(ln + 1) + ": " + what);
      ++bad;
      continue;
    }
    out.push_back(std::move(lab));
  }
  if (skipped) *skipped = bad;
  return out;
}

// Defined in msra.cpp: the optional extras of MSRA frame `number` in `dir` (normals, labels),
// sized by fr.K; and the folder's intrinsics.txt when present.
void read_msra_extras(Frame& fr, const std::string& dir, std::size_t number);
std::optional<Intrinsics> read_msra_intrinsics(const std::string& dir);

// Defined in png_depth.cpp: depth from a decoded single-channel 16-bit PNG (value * unit_mm);
// the image size must match K.
Frame frame_from_gray16(const PngImage& img, const std::string& path, const Intrinsics& K,
                        float unit_mm, const char* what);
// Defined in nyu.cpp: depth from a decoded 8-bit RGB(A) PNG, (G << 8) | B.
Frame frame_from_nyu_rgb(const PngImage& img, const std::string& path, const Intrinsics& K);

}  // namespace palmtree::train::ds
