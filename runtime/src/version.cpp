#include <palmtree/version.h>

namespace palmtree {
const char* version() { return "0.1.0"; }
}  // namespace palmtree
