// Plugin modules: see module.h.
#include <palmtree/train/module.h>

#include <dlfcn.h>
#include <unistd.h>

#include <cstdlib>
#include <map>
#include <mutex>

#ifndef PALMTREE_MODULE_BUILD_DIR
#define PALMTREE_MODULE_BUILD_DIR ""
#endif

namespace palmtree::train {

std::vector<std::string> module_dirs() {
  std::vector<std::string> dirs;
  if (const char* env = std::getenv("PALMTREE_MODULE_DIR"); env && *env) dirs.emplace_back(env);
  char exe[4096];
  const ssize_t n = ::readlink("/proc/self/exe", exe, sizeof exe - 1);
  if (n > 0) {
    std::string p(exe, static_cast<std::size_t>(n));
    const std::size_t slash = p.rfind('/');
    if (slash != std::string::npos) dirs.push_back(p.substr(0, slash));
  }
  if (*PALMTREE_MODULE_BUILD_DIR) dirs.emplace_back(PALMTREE_MODULE_BUILD_DIR);
  return dirs;
}

void* module_symbol(const std::string& name, const char* symbol, std::string* error) {
  static std::mutex m;
  static std::map<std::string, void*> loaded;  // never closed: modules keep static state
  std::lock_guard<std::mutex> lock(m);
  void* handle = nullptr;
  if (auto it = loaded.find(name); it != loaded.end()) {
    handle = it->second;
  } else {
    std::string tried;
    for (const std::string& dir : module_dirs()) {
      const std::string path = dir + "/" + name;
      if (::access(path.c_str(), F_OK) != 0) {
        tried += (tried.empty() ? "" : ", ") + path + " (absent)";
        continue;
      }
      handle = ::dlopen(path.c_str(), RTLD_NOW | RTLD_LOCAL);
      if (handle) break;
      const char* why = ::dlerror();
      tried += (tried.empty() ? "" : ", ") + path + " (" + (why ? why : "cannot load") + ")";
    }
    if (!handle) {
      if (error)
        *error = "cannot load the module " + name + ": tried " +
                 (tried.empty() ? std::string("no directory") : tried) +
                 " (set PALMTREE_MODULE_DIR to the directory that holds it)";
      return nullptr;
    }
    loaded[name] = handle;
  }
  ::dlerror();
  void* sym = ::dlsym(handle, symbol);
  if (!sym && error) {
    const char* why = ::dlerror();
    *error = "module " + name + " has no symbol " + symbol + (why ? std::string(": ") + why : "");
  }
  return sym;
}

}  // namespace palmtree::train
