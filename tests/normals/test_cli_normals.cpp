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
