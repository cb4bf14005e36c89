// Helpers shared by the test programs: a scratch directory and a substring test.
#pragma once

#include <filesystem>
#include <string>
#include <system_error>

#include <unistd.h>

namespace palmtree::test {

// A fresh directory under the system's temporary directory, removed with everything in it at
// scope exit. Its name holds the tag, the process id and a per-process count, so test processes
// running in parallel and several directories in one test never share one.
struct TempDir {
  std::filesystem::path path;
  explicit TempDir(const std::string& tag = "tmp") {
    static int counter = 0;
    path = std::filesystem::temp_directory_path() /
           ("palmtree_" + tag + "_" + std::to_string(::getpid()) + "_" + std::to_string(counter++));
    std::filesystem::remove_all(path);
    std::filesystem::create_directories(path);
  }
  ~TempDir() {
    std::error_code ec;
    std::filesystem::remove_all(path, ec);
  }
  TempDir(const TempDir&) = delete;
  TempDir& operator=(const TempDir&) = delete;
  std::string str() const { return path.string(); }
  std::string file(const std::string& name) const { return (path / name).string(); }
};

inline bool contains(const std::string& s, const std::string& part) {
  return s.find(part) != std::string::npos;
}

}  // namespace palmtree::test
