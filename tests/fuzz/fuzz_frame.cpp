// libFuzzer target over the host frame readers (train/datasets.h load_frame: MSRA .bin, PNG
// depth via libpng). Input byte 0 selects the reader: even = MSRA depth .bin, odd = PNG (auto:
// NYU, ICVL or generic 16-bit). The rest is written to a private temporary file and read back.
// Readers report bad input by throwing train::Error; anything else (a crash, an out-of-bounds
// read, another exception) is a finding.
#include <palmtree/train/datasets.h>
#include <palmtree/train/frame.h>

#include <unistd.h>

#include <cstdint>
#include <cstdio>
#include <filesystem>
#include <string>

namespace {
const std::string& work_dir() {
  static const std::string dir = [] {
    const std::string d = (std::filesystem::temp_directory_path() /
                           ("palmtree_fuzz_frame_" + std::to_string(::getpid())))
                              .string();
    std::filesystem::create_directories(d);
    return d;
  }();
  return dir;
}
}  // namespace

extern "C" int LLVMFuzzerTestOneInput(const std::uint8_t* data, std::size_t size) {
  if (size < 1) return 0;
  const bool png = (data[0] & 1) != 0;
  const std::string path = work_dir() + (png ? "/frame.png" : "/000000_depth.bin");
  if (std::FILE* f = std::fopen(path.c_str(), "wb")) {
    if (size > 1) std::fwrite(data + 1, 1, size - 1, f);
    std::fclose(f);
  } else {
    return 0;
  }
  try {
    palmtree::train::LoadOptions opts;
    opts.joints = false;
    const palmtree::train::Frame fr = palmtree::train::load_frame(
        path, png ? palmtree::train::Format::kAuto : palmtree::train::Format::kMsra, opts);
    // Touch every pixel: a reader must size its buffers to the frame it reports.
    float sum = 0.f;
    const auto v = fr.view();
    for (int y = 0; y < v.height(); ++y)
      for (int x = 0; x < v.width(); ++x) sum += v.at(x, y);
    if (sum < -1.f) std::printf("negative depth\n");
  } catch (const palmtree::train::Error&) {
  }
  return 0;
}
