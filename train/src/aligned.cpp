#include <palmtree/train/aligned.h>
#include <palmtree/train/frame.h>

#include <cstdio>
#include <fstream>

namespace palmtree::train {

AlignedVector<std::uint8_t> read_aligned_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary | std::ios::ate);
  if (!f) throw Error(path + ": cannot open");
  const std::streamoff n = f.tellg();
  if (n < 0) throw Error(path + ": cannot read its size");
  AlignedVector<std::uint8_t> out(static_cast<std::size_t>(n));
  f.seekg(0);
  if (n > 0 && !f.read(reinterpret_cast<char*>(out.data()), n)) throw Error(path + ": read failed");
  return out;
}

void write_file(const std::string& path, const std::uint8_t* data, std::size_t size) {
  const std::string tmp = path + ".tmp";
  {
    std::ofstream f(tmp, std::ios::binary);
    if (!f) throw Error(path + ": cannot open for writing");
    f.write(reinterpret_cast<const char*>(data), static_cast<std::streamsize>(size));
    if (!f.flush()) throw Error(path + ": write failed");
  }
  if (std::rename(tmp.c_str(), path.c_str()) != 0) throw Error(path + ": cannot rename into place");
}

}  // namespace palmtree::train
