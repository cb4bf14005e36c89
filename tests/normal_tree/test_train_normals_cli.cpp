// palmtree train-normals end to end on a few synthetic frames.
#include <palmtree/normal_tree.h>
#include <palmtree/train/normal_tree_train.h>

#include <catch2/catch.hpp>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

using namespace palmtree;

TEST_CASE("train-normals writes a verified model and reports the held-out error",
          "[normal_tree][cli]") {
  const std::string out = "train_normals_cli_test.ptn", log = "train_normals_cli_test.log";
  const std::string cmd = std::string(PALMTREE_CLI) +
                          " train-normals --synth 4 --seed 3 --samples-per-frame 200 --depth 8"
                          " --theta-levels 4 --features 16 --holdout 2 --out " +
                          out + " > " + log + " 2>&1";
  REQUIRE(std::system(cmd.c_str()) == 0);
  std::ifstream in(log);
  std::stringstream text;
  text << in.rdbuf();
  INFO(text.str());
  CHECK(text.str().find("trained 1 tree(s)") != std::string::npos);
  CHECK(text.str().find("tree: mean") != std::string::npos);
  CHECK(text.str().find("pca:  mean") != std::string::npos);
  const train::NormalTreeModel m = train::load_normal_tree(out);
  CHECK(m.max_depth == 8);
  CHECK(m.theta_levels == 4);
  CHECK(m.actual_depth() <= 8);
  CHECK(m.leaf_count() > 1);
  std::remove(out.c_str());
  std::remove(log.c_str());

  // Both sources at once, or neither, is refused.
  const std::string bad =
      std::string(PALMTREE_CLI) + " train-normals --out x.ptn > " + log + " 2>&1";
  CHECK(std::system(bad.c_str()) != 0);
  std::remove(log.c_str());
}
