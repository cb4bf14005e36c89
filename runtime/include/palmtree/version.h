#pragma once

namespace palmtree {
// "major.minor.patch" of the runtime library this binary was linked with.
const char* version();
}  // namespace palmtree
