// Plugin modules (docs/device.md "libcamera", docs/datasets.md). The parts of the host tools that
// need large host libraries are shared objects of their own, loaded on first use:
// libpalmtree-libcamera.so (the libcamera source, platform/) and libpalmtree-nyu-mat.so (NYU's
// joint_data.mat through libmatio). A command that does not use them, such as every rank of a
// training run, then does not map and relocate libcamera, GnuTLS, HDF5 and the libraries behind
// them (some 10 MiB of resident memory per process).
#pragma once

#include <string>
#include <vector>

namespace palmtree::train {

// The directories searched for a module, in order: $PALMTREE_MODULE_DIR (when set), the
// directory of the running executable, and the build tree's module directory.
std::vector<std::string> module_dirs();

// The address of `symbol` in module `name` (a file name such as "libpalmtree-nyu-mat.so"),
// loading the module on first use (and keeping it loaded). nullptr when no directory has the
// module or it lacks the symbol: *error then names every path tried and the loader's message.
// Thread-safe.
void* module_symbol(const std::string& name, const char* symbol, std::string* error);

}  // namespace palmtree::train
