// End to end: `palmtree normals` and `palmtree eval-normals` on a small synthetic dataset
// (rendered here with train::SynthGenerator and written with MsraWriter).
#include <palmtree/train/datasets.h>
#include <palmtree/train/renderer.h>

#include <catch2/catch.hpp>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <nlohmann/json.hpp>
#include <string>

namespace fs = std::filesystem;

namespace {

fs::path make_dataset(int frames) {
  const fs::path dir = fs::temp_directory_path() /
                       ("palmtree_test_normals_" + std::to_string(static_cast<long>(::getpid())));
  fs::remove_all(dir);
  palmtree::train::SynthConfig cfg;
  const palmtree::train::SynthGenerator gen(cfg, 3);
  palmtree::train::MsraWriter w(dir.string());
  for (int i = 0; i < frames; ++i) w.add(gen.render(i));
  w.finish();
  return dir;
}

int run(const std::string& args) {
  const std::string cmd = std::string(PALMTREE_CLI) + " " + args;
  return std::system(cmd.c_str());
}

}  // namespace

TEST_CASE("cli: normals and eval-normals on synthetic frames") {
  const fs::path dir = make_dataset(4);
  const fs::path out = dir / "n.bin", png = dir / "n.png", json = dir / "e.json";
  REQUIRE(run("normals --input " + (dir / "000000_depth.bin").string() + " --method pca --out " +
              out.string() + " --png " + png.string() + " > /dev/null") == 0);
  REQUIRE(fs::exists(png));
  REQUIRE(fs::file_size(out) == 320u * 240u * 3u * sizeof(float));
  {
    std::ifstream in(out, std::ios::binary);
    std::vector<float> n(320 * 240 * 3);
    in.read(reinterpret_cast<char*>(n.data()), static_cast<std::streamsize>(n.size() * 4));
    const palmtree::train::Frame f = palmtree::train::MsraFolder(dir.string()).load(0);
    std::size_t hand = 0, with = 0, off_nonzero = 0;
    for (std::size_t i = 0; i < f.depth.size(); ++i) {
      const bool nz = n[3 * i] != 0.f || n[3 * i + 1] != 0.f || n[3 * i + 2] != 0.f;
      const bool h = f.depth[i] > 0.f && (palmtree::part::is_hand(f.labels[i]) ||
                                          f.labels[i] == palmtree::part::kForearm);
      hand += h;
      with += h && nz;
      off_nonzero += !h && nz;
    }
    CHECK(hand > 500);
    CHECK(with > 0.95 * hand);
    CHECK(off_nonzero == 0);
  }
  REQUIRE(run("eval-normals --dataset " + dir.string() + " --method pca --radius 7 --json " +
              json.string() + " --frames 3 > /dev/null") == 0);
  std::ifstream in(json);
  const nlohmann::json j = nlohmann::json::parse(in);
  for (const char* k : {"mean_deg", "median_deg", "missing", "ms_per_frame"})
    REQUIRE(j.contains(k));
  CHECK(j["frames"].get<int>() == 3);
  CHECK(j["mean_deg"].get<double>() > 1.0);
  CHECK(j["mean_deg"].get<double>() < 40.0);
  CHECK(j["median_deg"].get<double>() <= j["mean_deg"].get<double>());
  CHECK(j["missing"].get<double>() < 0.05);
  CHECK(j["ms_per_frame"].get<double>() > 0.0);
  // Bad input is an error with a non-zero exit.
  CHECK(run("eval-normals --dataset " + (dir / "nope").string() + " 2> /dev/null") != 0);
  CHECK(run("normals --input " + (dir / "000000_depth.bin").string() + " --method nope --out " +
            out.string() + " 2> /dev/null") != 0);
  CHECK(run("normals --input " + (dir / "000000_depth.bin").string() + " --radius 50 --out " +
            out.string() + " 2> /dev/null") != 0);
  fs::remove_all(dir);
}

TEST_CASE("cli: eval --json --json-joints carries each frame's estimate and labels") {
  const fs::path dir = make_dataset(3);
  const fs::path json = dir / "pose.json";
  REQUIRE(run("eval --dataset " + dir.string() + " --json " + json.string() +
              " --json-joints > /dev/null") == 0);
  std::ifstream in(json);
  const nlohmann::json j = nlohmann::json::parse(in);
  REQUIRE(j.contains("per_frame"));
  REQUIRE(j.at("per_frame").size() == 3u);
  const palmtree::train::MsraFolder folder(dir.string());
  for (int i = 0; i < 3; ++i) {
    const nlohmann::json& pf = j.at("per_frame").at(static_cast<std::size_t>(i));
    REQUIRE(pf.contains("joints"));
    REQUIRE(pf.contains("labels"));
    REQUIRE(pf.contains("mean_mm"));
    REQUIRE(pf.at("joints").size() == 21u);
    REQUIRE(pf.at("labels").size() == 21u);
    const palmtree::train::Frame f = folder.load(static_cast<std::size_t>(i));
    double sum = 0.0;
    for (int k = 0; k < 21; ++k) {
      const auto& e = pf.at("joints").at(static_cast<std::size_t>(k));
      const auto& l = pf.at("labels").at(static_cast<std::size_t>(k));
      REQUIRE(e.size() == 3u);
      REQUIRE(l.size() == 3u);
      const Eigen::Vector3f est(e[0].get<float>(), e[1].get<float>(), e[2].get<float>());
      const Eigen::Vector3f lab(l[0].get<float>(), l[1].get<float>(), l[2].get<float>());
      CHECK((lab - f.joints[static_cast<std::size_t>(k)]).norm() < 1e-3f);
      sum += (est - lab).norm();
    }
    // The joints written are the ones scored.
    CHECK(sum / 21.0 == Approx(pf.at("mean_mm").get<double>()).margin(1e-3));
    CHECK(pf.contains("finger_switches"));
    CHECK(pf.contains("wrist_alternative"));
  }
  // Without --json-joints the per-frame entries keep their counts, not the joints.
  REQUIRE(run("eval --dataset " + dir.string() + " --json " + json.string() + " > /dev/null") == 0);
  std::ifstream in2(json);
  const nlohmann::json j2 = nlohmann::json::parse(in2);
  REQUIRE(j2.contains("per_frame"));
  REQUIRE(j2.at("per_frame").size() == 3u);
  CHECK_FALSE(j2.at("per_frame").at(0).contains("joints"));
  CHECK_FALSE(j2.at("per_frame").at(0).contains("labels"));
  CHECK(j2.at("per_frame").at(0).contains("finger_switches"));
  // --json-joints needs --json.
  CHECK(run("eval --dataset " + dir.string() + " --json-joints > /dev/null 2>&1") != 0);
  fs::remove_all(dir);
}
