// Plugin modules (train/module.h): the loader's search and errors, and that libcamera is mapped
// only once a libcamera source is made.
#include <palmtree/platform/libcamera_source.h>
#include <palmtree/train/module.h>

#include <stdlib.h>

#include <catch2/catch.hpp>
#include <filesystem>
#include <fstream>
#include <sstream>
#include <string>

#include "../test_util.h"

using palmtree::test::contains;

namespace {

// Sets PALMTREE_MODULE_DIR for the scope.
struct ModuleDir {
  explicit ModuleDir(const std::string& d) { ::setenv("PALMTREE_MODULE_DIR", d.c_str(), 1); }
  ~ModuleDir() { ::unsetenv("PALMTREE_MODULE_DIR"); }
};

}  // namespace

TEST_CASE("modules: the search order and a missing module's message", "[modules]") {
  namespace fs = std::filesystem;
  const fs::path dir = fs::temp_directory_path() / "palmtree_test_modules";
  fs::create_directories(dir);
  ModuleDir env(dir.string());
  const auto dirs = palmtree::train::module_dirs();
  REQUIRE(dirs.size() >= 2);
  CHECK(dirs[0] == dir.string());
  std::string error;
  CHECK(palmtree::train::module_symbol("libpalmtree-no-such-module.so", "f", &error) == nullptr);
  CHECK(contains(error, "libpalmtree-no-such-module.so"));
  CHECK(contains(error, (dir / "libpalmtree-no-such-module.so").string() + " (absent)"));
  CHECK(contains(error, "PALMTREE_MODULE_DIR"));

  // A file that is not a shared object: the loader's own reason, and the next directory tried.
  { std::ofstream(dir / "libpalmtree-bogus.so") << "not an ELF file"; }
  error.clear();
  CHECK(palmtree::train::module_symbol("libpalmtree-bogus.so", "f", &error) == nullptr);
  CHECK(contains(error, (dir / "libpalmtree-bogus.so").string() + " ("));
  CHECK_FALSE(contains(error, (dir / "libpalmtree-bogus.so").string() + " (absent)"));
  fs::remove_all(dir);
}

#ifdef PALMTREE_HAVE_LIBCAMERA
namespace {
std::string maps() {
  std::ifstream in("/proc/self/maps");
  std::stringstream ss;
  ss << in.rdbuf();
  return ss.str();
}
}  // namespace

TEST_CASE("modules: libcamera is mapped only once a libcamera source is made", "[modules]") {
  // Each test case runs in a process of its own (catch_discover_tests).
  CHECK_FALSE(contains(maps(), "libcamera"));
  palmtree::platform::LibcameraSource src({});
  const std::string m = maps();
  CHECK(contains(m, "libpalmtree-libcamera.so"));
  CHECK(contains(m, "/libcamera.so"));
  std::string error;
  CHECK(palmtree::train::module_symbol("libpalmtree-libcamera.so", "no_such_symbol", &error) ==
        nullptr);
  CHECK(contains(error, "has no symbol no_such_symbol"));
}
#endif
