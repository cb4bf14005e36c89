// Weighted mean shift over 3D votes.
#include <palmtree/meanshift.h>
#include <catch2/catch.hpp>

#include <limits>
#include <random>
#include <vector>

using Eigen::Vector3f;
using palmtree::Vote;

TEST_CASE("mean shift finds the dominant mode of a Gaussian mixture", "[fcrf][meanshift]") {
  std::mt19937 g(3);
  std::normal_distribution<float> n(0.0f, 1.0f);
  std::vector<Vote> votes;
  const Vector3f major(10, -20, 400), minor(80, 40, 430), far(-150, 0, 600);
  // Interleave so that no mode sits in one contiguous block.
  for (int i = 0; i < 600; ++i) {
    votes.push_back({major + 8.0f * Vector3f(n(g), n(g), n(g)), 1.0f});
    if (i % 2 == 0) votes.push_back({minor + 8.0f * Vector3f(n(g), n(g), n(g)), 1.0f});
    if (i % 3 == 0) votes.push_back({far + 30.0f * Vector3f(n(g), n(g), n(g)), 1.0f});
  }
  palmtree::MeanShiftParams p;
  p.bandwidth = 10.0f;
  const palmtree::MeanShiftResult r =
      palmtree::mean_shift(votes.data(), static_cast<int>(votes.size()), p);
  REQUIRE(r.valid);
  CHECK((r.mode - major).norm() < 2.0f);
  // The weighted mean lies between the modes: far from the answer.
  Vector3f mean = Vector3f::Zero();
  for (const Vote& v : votes) mean += v.pos;
  mean /= static_cast<float>(votes.size());
  CHECK((mean - major).norm() > 20.0f);
  CHECK(r.confidence() > 0.2f);
  CHECK(r.confidence() <= 1.0f);
  CHECK(r.total_weight == Approx(static_cast<float>(votes.size())));

  // Deterministic.
  const palmtree::MeanShiftResult r2 =
      palmtree::mean_shift(votes.data(), static_cast<int>(votes.size()), p);
  CHECK(r2.mode == r.mode);
  CHECK(r2.support == r.support);

  // Weights decide: make the minor mode's votes 4x heavier.
  std::vector<Vote> weighted = votes;
  for (Vote& v : weighted) {
    if ((v.pos - minor).norm() < 30.0f) v.weight = 4.0f;
  }
  const palmtree::MeanShiftResult rw =
      palmtree::mean_shift(weighted.data(), static_cast<int>(weighted.size()), p);
  CHECK((rw.mode - minor).norm() < 2.0f);

  // The flat kernel finds it too.
  p.flat_kernel = true;
  p.bandwidth = 15.0f;
  const palmtree::MeanShiftResult rf =
      palmtree::mean_shift(votes.data(), static_cast<int>(votes.size()), p);
  CHECK((rf.mode - major).norm() < 3.0f);
}

TEST_CASE("mean shift handles empty, zero-weight and non-finite votes", "[fcrf][meanshift]") {
  palmtree::MeanShiftParams p;
  CHECK_FALSE(palmtree::mean_shift(nullptr, 0, p).valid);
  Vote zero[3] = {{Vector3f(1, 2, 3), 0.0f}, {Vector3f(4, 5, 6), -1.0f}, {Vector3f(7, 8, 9), 0.0f}};
  CHECK_FALSE(palmtree::mean_shift(zero, 3, p).valid);
  const float nan = std::numeric_limits<float>::quiet_NaN();
  Vote mixed[4] = {{Vector3f(nan, 0, 0), 1.0f},
                   {Vector3f(0, 0, 500), 1.0f},
                   {Vector3f(1, 0, 500), nan},
                   {Vector3f(0, 1, 500), 1.0f}};
  const palmtree::MeanShiftResult r = palmtree::mean_shift(mixed, 4, p);
  REQUIRE(r.valid);
  CHECK(r.mode.allFinite());
  CHECK((r.mode - Vector3f(0, 0.5f, 500)).norm() < 0.1f);
  CHECK(r.total_weight == Approx(2.0f));
  // One vote.
  Vote one{Vector3f(3, 4, 5), 2.0f};
  const palmtree::MeanShiftResult r1 = palmtree::mean_shift(&one, 1, p);
  CHECK(r1.mode == Vector3f(3, 4, 5));
  CHECK(r1.confidence() == Approx(1.0f));
}

TEST_CASE("VoteBuffer never writes past its capacity", "[fcrf][meanshift]") {
  Vote storage[4];
  palmtree::VoteBuffer buf(storage, 3);
  for (int i = 0; i < 5; ++i) buf.push(Vector3f(i, 0, 0), 1.0f);
  CHECK(buf.count == 3);
  CHECK(buf.dropped == 2);
  buf.clear();
  CHECK(buf.count == 0);
}
