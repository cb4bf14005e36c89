// Links the installed palmtree runtime: prints its version, checks a CRC-32C known answer and
// that a pipeline refuses an empty model. Prints "palmtree X.Y.Z ok" on success.
#include <palmtree/crc32c.h>
#include <palmtree/pipeline.h>
#include <palmtree/types.h>
#include <palmtree/version.h>

#include <cstdio>

int main() {
  const char digits[] = "123456789";
  if (palmtree::crc32c(digits, 9) != 0xE3069283u) {
    std::printf("crc32c mismatch\n");
    return 1;
  }
  const palmtree::Intrinsics K = palmtree::Intrinsics::msra();
  const Eigen::Vector3f p = K.backproject(K.cx, K.cy, 500.f);
  if (p.z() != 500.f || p.x() != 0.f) return 1;
  palmtree::PosePipeline pipe;
  palmtree::PoseModelView empty;
  if (pipe.init(empty, 320, 240)) {
    std::printf("an empty model was accepted\n");
    return 1;
  }
  std::printf("palmtree %s ok\n", palmtree::version());
  return 0;
}
