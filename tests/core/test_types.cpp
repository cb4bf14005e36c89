#include <palmtree/types.h>
#include <catch2/catch.hpp>

using namespace palmtree;

TEST_CASE("backproject and project are inverse", "[types]") {
  const Intrinsics K = Intrinsics::msra();
  const Eigen::Vector3f p = K.backproject(37.5f, 201.25f, 432.0f);
  const Eigen::Vector2f uv = K.project(p);
  CHECK(uv.x() == Approx(37.5f));
  CHECK(uv.y() == Approx(201.25f));
  CHECK(p.z() == 432.0f);
  CHECK(p.x() < 0.0f);  // left of the principal point
  CHECK(p.y() > 0.0f);  // below it: y down
}

TEST_CASE("intrinsics scaled to another resolution", "[types]") {
  const Intrinsics K = Intrinsics::nyu().scaled_to(320, 240);
  CHECK(K.fx == Approx(588.03f / 2));
  CHECK(K.fy == Approx(587.07f / 2));
  CHECK(K.cx == 160.0f);
  CHECK(K.cy == 120.0f);
  CHECK(K.width == 320);
  CHECK(K.height == 240);
  Intrinsics no_size = Intrinsics::msra();
  no_size.width = 0;  // no reference width: focal lengths kept
  CHECK(no_size.scaled_to(640, 480).fx == Intrinsics::msra().fx);
  CHECK(no_size.scaled_to(640, 480).cx == 320.0f);
}

TEST_CASE("joint tree follows MSRA order", "[types]") {
  for (int f = 0; f < kNumFingers; ++f) {
    CHECK(kJointParent[finger_joint(f, 0)] == kWrist);
    for (int l = 1; l < 4; ++l) CHECK(kJointParent[finger_joint(f, l)] == finger_joint(f, l - 1));
  }
  CHECK(finger_joint(kThumb, 3) == kThumbTip);
  CHECK(std::string(kJointNames[kMiddleMcp]) == "middle_mcp");
}
