// palmtree train's --feature choices end to end on a few synthetic frames.
#include <palmtree/features.h>
#include <palmtree/train/pose_model.h>

#include <catch2/catch.hpp>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <sstream>
#include <string>

using namespace palmtree;

namespace {

std::string run(const std::string& args, const std::string& log, int* status) {
  const std::string cmd = std::string(PALMTREE_CLI) + " " + args + " > " + log + " 2>&1";
  *status = std::system(cmd.c_str());
  std::ifstream in(log);
  std::stringstream text;
  text << in.rdbuf();
  std::remove(log.c_str());
  return text.str();
}

}  // namespace

TEST_CASE("cli: train --feature direction splits every stage on normal directions",
          "[pipeline][cli]") {
  const std::string out = "train_cli_direction.ptpm";
  int status = 0;
  const std::string text =
      run("train --synth 20 --seed 3 --trees 1 --depth 5 --min-leaf 20"
          " --candidates 16 --threads 2 --feature direction --out " +
              out,
          "train_cli_direction.log", &status);
  INFO(text);
  REQUIRE(status == 0);
  CHECK(text.find("\"feature\":\"direction\"") != std::string::npos);
  const train::PoseModel m = train::PoseModel::load(out);
  std::remove(out.c_str());
  CHECK(m.feature == SplitFeatures::kDirection);
  int splits = 0, direction = 0;
  for (const train::Forest* f : {&m.wrist, &m.mcp, &m.pip[0], &m.dip[2], &m.tip[4]})
    for (const ForestNode& n : f->nodes) {
      if (n.is_leaf()) continue;
      ++splits;
      direction += n.kind == static_cast<std::uint8_t>(FeatureKind::kNormalDirection);
    }
  CHECK(splits > 20);
  CHECK(direction == splits);
  // An unknown feature is refused with the choices.
  const std::string bad =
      run("train --synth 2 --feature curvature --out x.ptpm", "train_cli_bad_feature.log", &status);
  CHECK(status != 0);
  CHECK(bad.find("curvature") != std::string::npos);
  CHECK(bad.find("direction") != std::string::npos);
}
