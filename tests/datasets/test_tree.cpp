// Whole MSRA trees: folder listing, global indexing, subjects, leave-one-subject-out.
#include <palmtree/train/datasets.h>
#include <unistd.h>
#include <catch2/catch.hpp>

#include <filesystem>
#include <set>
#include "../test_util.h"

using namespace palmtree;
using namespace palmtree::train;
namespace fs = std::filesystem;
using palmtree::test::TempDir;

namespace {

// Writes a gesture folder whose frames encode (subject, gesture, index) in their depth/joints.
void write_gesture(const fs::path& dir, int subject, int gesture, int frames) {
  MsraWriter w(dir.string());
  for (int i = 0; i < frames; ++i) {
    Frame f;
    f.resize(Intrinsics::msra());
    f.depth[static_cast<std::size_t>(subject) * 320 + gesture] = 100.0f * subject + i + 1;
    f.has_joints = true;
    for (auto& j : f.joints) j = Eigen::Vector3f(float(subject), float(gesture), 300.0f + i);
    w.add(f);
  }
  w.finish();
}

}  // namespace

TEST_CASE("MSRA tree: listing, global index, leave-one-subject-out", "[datasets][tree]") {
  TempDir tmp;
  // P0: gestures 1, 2, 10 (natural order 1 < 2 < 10); P1: 1, IP; P2: 1 (empty), 5.
  write_gesture(tmp.path / "P0" / "1", 0, 1, 3);
  write_gesture(tmp.path / "P0" / "2", 0, 2, 2);
  write_gesture(tmp.path / "P0" / "10", 0, 10, 1);
  write_gesture(tmp.path / "P1" / "1", 1, 1, 4);
  write_gesture(tmp.path / "P1" / "IP", 1, 30, 2);
  write_gesture(tmp.path / "P2" / "1", 2, 1, 0);
  write_gesture(tmp.path / "P2" / "5", 2, 5, 3);
  fs::create_directories(tmp.path / "P2" / "notes");  // no joint.txt: ignored

  const auto folders = list_msra_folders(tmp.path.string());
  REQUIRE(folders.size() == 7);
  CHECK(fs::path(folders[0]).filename() == "1");
  CHECK(fs::path(folders[1]).filename() == "2");
  CHECK(fs::path(folders[2]).filename() == "10");
  CHECK(fs::path(folders[4]).filename() == "IP");
  CHECK(msra_subject(folders[3]) == 1);
  CHECK(msra_subject(folders[6]) == 2);

  Dataset ds(tmp.path.string());
  REQUIRE(ds.size() == 15);
  CHECK(ds.subjects() == std::vector<int>{0, 1, 2});
  // Global indexing walks folders in order, skipping the empty one.
  CHECK(ds.locate(0) == std::pair<std::size_t, std::size_t>{0, 0});
  CHECK(ds.locate(5) == std::pair<std::size_t, std::size_t>{2, 0});
  CHECK(ds.locate(12) == std::pair<std::size_t, std::size_t>{6, 0});
  const Frame f12 = ds.load(12);
  CHECK(f12.joints[0].x() == 2.0f);
  CHECK(f12.joints[0].y() == 5.0f);  // written y = 5 (file stores -5), read back 5
  CHECK_THROWS_AS(ds.locate(15), Error);

  for (int s = 0; s < 3; ++s) {
    const Split sp = leave_one_subject_out(ds, s);
    CHECK(sp.train.size() + sp.test.size() == ds.size());
    for (auto i : sp.test) CHECK(ds.subject(i) == s);
    for (auto i : sp.train) CHECK(ds.subject(i) != s);
    std::set<std::size_t> all(sp.train.begin(), sp.train.end());
    all.insert(sp.test.begin(), sp.test.end());
    CHECK(all.size() == ds.size());
    // Every test frame really comes from subject s's files.
    for (auto i : sp.test) CHECK(ds.load(i).joints[0].x() == float(s));
  }
  CHECK(leave_one_subject_out(ds, 0).test.size() == 6);
  CHECK(leave_one_subject_out(ds, 1).test.size() == 6);
  CHECK(leave_one_subject_out(ds, 2).test.size() == 3);
  CHECK_THROWS_AS(leave_one_subject_out(ds, 7), Error);

  // A single gesture folder is accepted as a root, with its subject from the parent.
  Dataset one((tmp.path / "P1" / "IP").string());
  CHECK(one.size() == 2);
  CHECK(one.subject(1) == 1);
  // A subject folder alone lists its gestures.
  CHECK(list_msra_folders((tmp.path / "P0").string()).size() == 3);
  CHECK_THROWS_AS(list_msra_folders((tmp.path / "P2" / "notes").string()), Error);
}
