// default_intrinsics (source.h), in a file of its own: the recording reader uses it, and the
// fuzz build compiles that reader without the rest of the sources (tests/fuzz/CMakeLists.txt).
#include <palmtree/platform/source.h>

namespace palmtree::platform {

Intrinsics default_intrinsics(int w, int h) {
  if (w <= 0 || h <= 0) return Intrinsics::msra();
  return Intrinsics::msra().scaled_to(w, h);
}

}  // namespace palmtree::platform
