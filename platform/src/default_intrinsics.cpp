// default_intrinsics (source.h), in a file of its own: the recording reader uses it, and the
// fuzz build compiles that reader without the rest of the sources (tests/fuzz/CMakeLists.txt).
#include <palmtree/platform/source.h>

namespace palmtree::platform {

Intrinsics default_intrinsics(int w, int h) {
  Intrinsics K = Intrinsics::msra();
  if (w <= 0 || h <= 0) return K;
  const float s = static_cast<float>(w) / 320.0f;
  K.fx *= s;
  K.fy *= s;
  K.cx = 0.5f * static_cast<float>(w);
  K.cy = 0.5f * static_cast<float>(h);
  K.width = w;
  K.height = h;
  return K;
}

}  // namespace palmtree::platform
