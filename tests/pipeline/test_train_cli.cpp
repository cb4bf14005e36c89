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

TEST_CASE("cli: train-gesture adds a gesture forest, and classify drops the finger forests",
          "[pipeline][cli][gesture]") {
  const std::string base = "train_cli_gesture_base.ptpm", out = "train_cli_gesture.ptpm",
                    cls = "train_cli_gesture_classify.ptpm";
  int status = 0;
  std::string text =
      run("train --synth 30 --seed 3 --trees 1 --depth 5 --min-leaf 20"
          " --candidates 16 --threads 2 --quiet --out " +
              base,
          "train_cli_gesture_base.log", &status);
  INFO(text);
  REQUIRE(status == 0);
  text = run("train-gesture --model " + base + " --out " + out +
                 " --synth 60 --seed 4 --gesture-depth 6 --gesture-min-leaf 10"
                 " --candidates 16 --threads 2 --quiet",
             "train_cli_gesture.log", &status);
  INFO(text);
  REQUIRE(status == 0);
  CHECK(text.find("gesture forest of") != std::string::npos);
  const train::PoseModel b = train::PoseModel::load(base), g = train::PoseModel::load(out);
  CHECK(b.gesture.num_trees() == 0);
  CHECK(g.gesture.num_trees() == 1);
  CHECK(g.gesture.num_joints == kNumGestures);
  CHECK(g.info.find("\"gesture\"") != std::string::npos);
  // Every other forest is the base model's, byte for byte.
  CHECK(g.wrist.serialize() == b.wrist.serialize());
  CHECK(g.tip[3].serialize() == b.tip[3].serialize());
  text = run("train-gesture --model " + base + " --out " + cls +
                 " --synth 60 --seed 4 --gesture-depth 6 --finger classify --threads 2 --quiet",
             "train_cli_gesture_classify.log", &status);
  INFO(text);
  REQUIRE(status == 0);
  const train::PoseModel c = train::PoseModel::load(cls);
  CHECK(c.finger_mode == FingerMode::kClassify);
  CHECK(c.pip[0].num_trees() == 0);
  CHECK(c.tip[4].num_trees() == 0);
  // Bad input: a runtime .ptm, random poses only (no gesture label), a bad finger choice.
  const std::string ptm = run("train-gesture --model " + std::string(PALMTREE_MODELS_DIR) +
                                  "/default.ptm --out x.ptpm --synth 5",
                              "train_cli_gesture_bad1.log", &status);
  CHECK(status != 0);
  CHECK(ptm.find(".ptpm") != std::string::npos);
  const std::string nolabel =
      run("train-gesture --model " + base + " --out x.ptpm --synth 5 --poses random --quiet",
          "train_cli_gesture_bad2.log", &status);
  CHECK(status != 0);
  CHECK(nolabel.find("gesture label") != std::string::npos);
  const std::string finger =
      run("train-gesture --model " + base + " --out x.ptpm --synth 5 --finger whole",
          "train_cli_gesture_bad3.log", &status);
  CHECK(status != 0);
  CHECK(finger.find("finger") != std::string::npos);
  // The runtime's gesture switches: out-of-range values are refused, naming the option.
  const std::string pts =
      run("eval --synth 2 --gesture-points 70000", "train_cli_gesture_bad4.log", &status);
  CHECK(status != 0);
  CHECK(pts.find("--gesture-points") != std::string::npos);
  const std::string tau =
      run("eval --synth 2 --gesture-tau -3", "train_cli_gesture_bad5.log", &status);
  CHECK(status != 0);
  CHECK(tau.find("--gesture-tau") != std::string::npos);
  for (const char* bad : {"0", "5"}) {
    const std::string passes = run(std::string("eval --synth 2 --refine-passes ") + bad,
                                   "train_cli_refine_bad.log", &status);
    CHECK(status != 0);
    CHECK(passes.find("--refine-passes must be in [1, 4]") != std::string::npos);
  }
  for (const char* bad : {"0.2", "5", "nan"}) {
    const std::string bw = run(std::string("eval --synth 2 --mcp-bandwidth ") + bad,
                               "train_cli_mcp_bw_bad.log", &status);
    CHECK(status != 0);
    CHECK(bw.find("--mcp-bandwidth") != std::string::npos);
  }
  const std::string ok =
      run("eval --model " + out + " --synth 4 --poses gestures --gesture-points 32",
          "train_cli_gesture_ok.log", &status);
  CHECK(status == 0);
  CHECK(ok.find("gesture accuracy") != std::string::npos);
  for (const std::string& f : {base, out, cls}) std::remove(f.c_str());
}

TEST_CASE("cli: train repairs its frames as the runtime does, or not with --no-depth-repair",
          "[pipeline][cli][depth_repair]") {
  // ToF frames (flying pixels at every depth edge): the repair changes the training masks and
  // normals, so the forests differ; the same arguments give the same forests.
  const std::string common =
      "train --synth 12 --seed 3 --trees 1 --depth 5 --min-leaf 20 --candidates 16 --threads 2"
      " --quiet --family random --sensor tof --out ";
  const std::string on = "train_cli_repair_on.ptpm", again = "train_cli_repair_again.ptpm",
                    off = "train_cli_repair_off.ptpm";
  int status = 0;
  for (const std::string& args :
       {common + on, common + again, common + off + " --no-depth-repair"}) {
    const std::string text = run(args, "train_cli_repair.log", &status);
    INFO(args << "\n" << text);
    REQUIRE(status == 0);
  }
  const train::PoseModel a = train::PoseModel::load(on), b = train::PoseModel::load(again),
                         c = train::PoseModel::load(off);
  for (const std::string& f : {on, again, off}) std::remove(f.c_str());
  CHECK(a.wrist.serialize() == b.wrist.serialize());
  CHECK(a.mcp.serialize() == b.mcp.serialize());
  CHECK(a.wrist.serialize() != c.wrist.serialize());
  CHECK(a.mcp.serialize() != c.mcp.serialize());
  // The model records the switch in its training command.
  CHECK(c.info.find("--no-depth-repair") != std::string::npos);
  CHECK(a.info.find("--no-depth-repair") == std::string::npos);
}
