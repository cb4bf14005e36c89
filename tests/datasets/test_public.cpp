// The public datasets as released (NYU joint_data.mat, HANDS2017 Training_Annotation.txt), the
// --intrinsics option of the frame commands and training on real + synthetic frames at once.
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>
#include <sys/wait.h>
#include <catch2/catch.hpp>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <filesystem>
#include <fstream>
#include <functional>
#include <nlohmann/json.hpp>
#include <sstream>

#include "../test_util.h"

#ifdef PALMTREE_TEST_HAVE_MATIO
#include <matio.h>
#endif

using namespace palmtree;
using namespace palmtree::train;
namespace fs = std::filesystem;
using palmtree::test::TempDir;

namespace {

const std::string kPubReal = std::string(PALMTREE_TEST_DATA_DIR) + "/real/";
const std::string kPubHands17Frame = kPubReal + "hands17_image_D00000030.png";
const std::string kPubHands17Camera = "475.066,475.066,315.945,245.287";

struct CliRun {
  int rc = -1;
  std::string out, err;
};

std::string pub_slurp(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  return ss.str();
}

// Runs the CLI with `args`; stdout and stderr captured apart.
CliRun run_cli(const std::string& args) {
  static int n = 0;
  const std::string base =
      (fs::temp_directory_path() /
       ("palmtree_public_run_" + std::to_string(::getpid()) + "_" + std::to_string(n++)))
          .string();
  const std::string cmd =
      std::string(PALMTREE_CLI) + " " + args + " >" + base + ".out 2>" + base + ".err";
  const int rc = std::system(cmd.c_str());
  CliRun r;
  r.rc = WIFEXITED(rc) ? WEXITSTATUS(rc) : -1;
  r.out = pub_slurp(base + ".out");
  r.err = pub_slurp(base + ".err");
  std::error_code ec;
  fs::remove(base + ".out", ec);
  fs::remove(base + ".err", ec);
  return r;
}

std::vector<Eigen::Vector3f> pub_estimate_joints(const std::string& extra) {
  const CliRun r = run_cli("estimate --input " + kPubHands17Frame + " --json " + extra);
  REQUIRE(r.rc == 0);
  const auto j = nlohmann::json::parse(r.out);
  std::vector<Eigen::Vector3f> out;
  for (const auto& p : j["joints"]) out.emplace_back(p[0].get<float>(), p[1].get<float>(), p[2]);
  REQUIRE(out.size() == 21);
  return out;
}

void pub_write_text(const std::string& path, const std::string& text) {
  std::ofstream f(path, std::ios::binary);
  f << text;
}

// A 16-bit grey PNG of w x h in mm with a plateau of `mm` in the middle.
void pub_depth_png(const std::string& path, int w, int h, std::uint16_t mm) {
  std::vector<std::uint16_t> px(static_cast<std::size_t>(w) * h, 0);
  for (int y = h / 4; y < 3 * h / 4; ++y)
    for (int x = w / 4; x < 3 * w / 4; ++x) px[static_cast<std::size_t>(y) * w + x] = mm;
  write_png_gray16(path, w, h, px);
}

// One Training_Annotation.txt line: the name, then 21 x (x y z) in BigHand order.
std::string pub_hands17_line(const std::string& name, const std::array<Eigen::Vector3f, 21>& big) {
  std::string s = name;
  char buf[64];
  for (const auto& p : big) {
    std::snprintf(buf, sizeof buf, "\t%.4f\t%.4f\t%.4f", static_cast<double>(p.x()),
                  static_cast<double>(p.y()), static_cast<double>(p.z()));
    s += buf;
  }
  return s + "\n";
}

// MSRA-order joints -> BigHand order (the inverse of kHands17ToMsra).
std::array<Eigen::Vector3f, 21> pub_to_bighand(const std::vector<Eigen::Vector3f>& msra) {
  std::array<Eigen::Vector3f, 21> big{};
  for (int k = 0; k < 21; ++k) big[k] = msra[kHands17ToMsra[k]];
  return big;
}

std::string pub_error_of(const std::function<void()>& f) {
  try {
    f();
  } catch (const Error& e) {
    return e.what();
  }
  return "";
}

}  // namespace

// ---- --intrinsics -------------------------------------------------------------------------------

TEST_CASE("load_frame with a camera: the frame's size, the given focal and centre",
          "[datasets][intrinsics]") {
  LoadOptions lo;
  lo.camera = std::array<float, 4>{475.066f, 475.066f, 315.945f, 245.287f};
  const LoadedFrame a = load_frame_labelled(kPubHands17Frame, Format::kAuto, lo);
  CHECK(a.format == Format::kPng);
  CHECK_FALSE(a.camera_assumed);
  CHECK(a.frame.K.width == 640);
  CHECK(a.frame.K.height == 480);
  CHECK(a.frame.K.fx == 475.066f);
  CHECK(a.frame.K.cy == 245.287f);
  lo.camera = std::array<float, 4>{950.132f, 950.132f, 315.945f, 245.287f};
  const LoadedFrame b = load_frame_labelled(kPubHands17Frame, Format::kAuto, lo);
  const Eigen::Vector3f pa = a.frame.K.backproject(100.f, 50.f, 600.f);
  const Eigen::Vector3f pb = b.frame.K.backproject(100.f, 50.f, 600.f);
  CHECK(pb.x() == Approx(pa.x() / 2).epsilon(1e-5));
  CHECK(pb.y() == Approx(pa.y() / 2).epsilon(1e-5));
  // Without it: the MSRA camera scaled to the frame, flagged.
  const LoadedFrame c = load_frame_labelled(kPubHands17Frame);
  CHECK(c.camera_assumed);
  CHECK(c.frame.K.fx == Approx(241.42f * 2));
  // A 320 x 240 grey PNG with a camera is a generic PNG (not ICVL) and takes it.
  TempDir t("intr");
  const std::string small = t.str() + "/small.png";
  pub_depth_png(small, 320, 240, 500);
  lo.camera = std::array<float, 4>{300.f, 301.f, 150.f, 110.f};
  const LoadedFrame d = load_frame_labelled(small, Format::kAuto, lo);
  CHECK(d.format == Format::kPng);
  CHECK(d.frame.K.fy == 301.f);
  CHECK(d.frame.K.width == 320);
  CHECK_FALSE(load_frame_labelled(small).camera_assumed);  // ICVL: its own camera
}

TEST_CASE("estimate --intrinsics: the joints follow the camera (1/f, principal point)",
          "[datasets][intrinsics][cli]") {
  const auto base = pub_estimate_joints("--intrinsics " + kPubHands17Camera);
  // 10 % longer focal length: x and y (camera frame) shrink by 1/1.1, z stays.
  const auto longer = pub_estimate_joints("--intrinsics 522.5726,522.5726,315.945,245.287");
  double num = 0, den = 0, dz = 0;
  for (int k = 0; k < 21; ++k) {
    num += base[k].head<2>().dot(longer[k].head<2>());
    den += base[k].head<2>().squaredNorm();
    dz += std::abs(base[k].z() - longer[k].z());
  }
  // Not exact: the hand-scale forest sees a hand 1/1.1 the size and the forests are not
  // equivariant (bundled model of 23 Dec 2026: 0.86).
  CHECK(num / den == Approx(1.0 / 1.1).margin(0.07));
  CHECK(dz / 21 < 10.0);
  // The principal point 20 px to the right: every point moves by -20 z / f in x.
  const auto shifted = pub_estimate_joints("--intrinsics 475.066,475.066,335.945,245.287");
  double ex = 0, ey = 0;
  for (int k = 0; k < 21; ++k) {
    ex += (shifted[k].x() - base[k].x()) - (-20.0 * base[k].z() / 475.066);
    ey += shifted[k].y() - base[k].y();
  }
  CHECK(std::abs(ex / 21) < 4.0);
  CHECK(std::abs(ey / 21) < 4.0);
}

TEST_CASE(
    "cli --intrinsics: bad values are refused naming the option, and the assumed camera warns",
    "[datasets][intrinsics][cli]") {
  TempDir t("intr_cli");
  const std::string out = t.str() + "/o";
  const std::vector<std::string> cmds = {
      "estimate --input " + kPubHands17Frame,
      "show --input " + kPubHands17Frame + " --out " + out + ".png",
      "normals --input " + kPubHands17Frame + " --out " + out + ".bin",
      "eval --dataset " + t.str() + " --model " + std::string(PALMTREE_MODELS_DIR) + "/default.ptm",
      "train --dataset " + t.str() + " --out " + out + ".ptpm",
  };
  for (const char* bad : {"1,2,3", "475,475,nan,240", "0,475,320,240", "475,-1,320,240", "a,b,c,d",
                          "475,475,320,240,", "475,475,inf,240"}) {
    for (const auto& c : cmds) {
      INFO(c << " --intrinsics " << bad);
      const CliRun r = run_cli(c + " --intrinsics " + bad);
      CHECK(r.rc != 0);
      CHECK(r.err.find("--intrinsics") != std::string::npos);
    }
  }
  // A generic PNG without --intrinsics: one warning line; with it: none.
  for (const std::string& c : {"show --input " + kPubHands17Frame + " --out " + out + ".png",
                               "normals --input " + kPubHands17Frame + " --out " + out + ".bin"}) {
    INFO(c);
    const CliRun warned = run_cli(c);
    CHECK(warned.rc == 0);
    CHECK(warned.err.find("warning") != std::string::npos);
    CHECK(warned.err.find("MSRA camera scaled") != std::string::npos);
    CHECK(std::count(warned.err.begin(), warned.err.end(), '\n') == 1);
    const CliRun quiet = run_cli(c + " --intrinsics " + kPubHands17Camera);
    CHECK(quiet.rc == 0);
    CHECK(quiet.err.empty());
  }
  const CliRun est = run_cli("estimate --input " + kPubHands17Frame + " --json");
  CHECK(est.err.find("MSRA camera scaled") != std::string::npos);
  // A known-format frame (NYU) has its own camera: no warning.
  const CliRun nyu =
      run_cli("show --input " + kPubReal + "depth_1_0000001.png --out " + out + ".png");
  CHECK(nyu.rc == 0);
  CHECK(nyu.err.empty());
}

// ---- HANDS2017 ----------------------------------------------------------------------------------

TEST_CASE("HANDS2017 annotations: BigHand order mapped to MSRA's", "[datasets][hands17]") {
  TempDir t("h17");
  std::array<Eigen::Vector3f, 21> big{};
  for (int k = 0; k < 21; ++k) big[k] = Eigen::Vector3f(float(k), float(-k), 300.f + k);
  pub_write_text(t.str() + "/Training_Annotation.txt",
                 pub_hands17_line("image_D00000001.png", big) + "\n" +
                     pub_hands17_line("image_D00000002.png", big));
  const auto labels = read_hands17_annotations(t.str() + "/Training_Annotation.txt");
  REQUIRE(labels.size() == 2);
  CHECK(labels[1].name == "image_D00000002.png");
  const Joints& j = labels[0].joints;
  CHECK(j[kWrist].z() == Approx(300));
  CHECK(j[kThumbMcp].z() == Approx(301));   // TMCP
  CHECK(j[kIndexMcp].z() == Approx(302));   // IMCP
  CHECK(j[kLittleMcp].z() == Approx(305));  // PMCP
  CHECK(j[kThumbPip].z() == Approx(306));   // TPIP
  CHECK(j[kThumbTip].z() == Approx(308));   // TTIP
  CHECK(j[kIndexPip].z() == Approx(309));   // IPIP
  CHECK(j[kIndexTip].z() == Approx(311));   // ITIP
  CHECK(j[kMiddleDip].z() == Approx(313));  // MDIP
  CHECK(j[kRingTip].z() == Approx(317));    // RTIP
  CHECK(j[kLittlePip].z() == Approx(318));  // PPIP
  CHECK(j[kLittleTip].z() == Approx(320));  // PTIP
  CHECK(j[kLittleTip].y() == Approx(-20));  // camera frame as written (y down)

  // A folder with the images in images/ (as released): frames in mm with their joints.
  fs::create_directories(t.path / "images");
  pub_depth_png((t.path / "images/image_D00000001.png").string(), 640, 480, 400);
  pub_depth_png((t.path / "images/image_D00000002.png").string(), 640, 480, 450);
  CHECK(detect_dataset(t.str()) == DatasetKind::kHands17);
  const AnyDataset ds(t.str());
  REQUIRE(ds.size() == 2);
  const Frame f = ds.load(1);
  CHECK(f.has_joints);
  CHECK(f.K.fx == hands17_intrinsics().fx);
  CHECK(f.depth[240 * 640 + 320] == 450.f);
  CHECK(f.joints[kRingTip].z() == Approx(317));
  // The annotation file itself works too, and a camera override reaches the frames.
  const AnyDataset by_file(t.str() + "/Training_Annotation.txt",
                           std::array<float, 4>{500.f, 501.f, 320.f, 240.f});
  CHECK(by_file.load(0).K.fy == 501.f);
}

TEST_CASE("HANDS2017 annotations: bad lines name the file and the line", "[datasets][hands17]") {
  TempDir t("h17bad");
  std::array<Eigen::Vector3f, 21> big{};
  for (int k = 0; k < 21; ++k) big[k] = Eigen::Vector3f(1, 2, 300);
  const std::string good = pub_hands17_line("image_D00000001.png", big);
  const std::string p = t.str() + "/Training_Annotation.txt";
  struct Case {
    std::string second_line, what;
  } cases[] = {
      {"image_D00000002.png 1 2 3\n", "expected 63 values"},
      {good.substr(0, good.size() - 1) + " 7\n", "expected 63 values"},
      {"image_D00000002.png" + std::string(63, ' ') + "x\n", "not a number"},
      {"1.0 2.0 3.0\n", "image name"},
      {"image_D00000002.png " + std::string("nan ") + good.substr(good.find('\t') + 1),
       "not finite"},
  };
  for (const auto& c : cases) {
    pub_write_text(p, good + c.second_line);
    const std::string e = pub_error_of([&] { read_hands17_annotations(p); });
    INFO(e);
    CHECK(e.find(p) != std::string::npos);
    CHECK(e.find("line 2") != std::string::npos);
  }
  big[3].z() = -5;
  pub_write_text(p, good + pub_hands17_line("image_D00000002.png", big));
  CHECK(pub_error_of([&] { read_hands17_annotations(p); }).find("line 2: joint 4 has z <= 0") !=
        std::string::npos);
  pub_write_text(p, "\n\n");
  CHECK(pub_error_of([&] { read_hands17_annotations(p); }).find("no annotation lines") !=
        std::string::npos);
  // A missing image names the image.
  pub_write_text(p, good);
  const AnyDataset ds(t.str());
  CHECK(pub_error_of([&] { ds.load(0); }).find("image_D00000001.png") != std::string::npos);
}

// ---- NYU joint_data.mat ---------------------------------------------------------------------

#ifdef PALMTREE_TEST_HAVE_MATIO
namespace {
// uvd of (kinect k, frame f, NYU joint j): distinct per index.
Eigen::Vector3f pub_nyu_uvd(std::size_t k, std::size_t f, std::size_t j) {
  return Eigen::Vector3f(200.f + 3.f * j + 0.5f * f, 150.f + 2.f * j + 40.f * k,
                         700.f + 5.f * j + 10.f * f + 100.f * k);
}

// Writes joint_uvd (and joint_xyz, zeros) as NYU stores them: double [3 x N x 36 x 3], MATLAB
// column-major.
void pub_write_joint_data(const std::string& path, std::size_t frames, mat_ft version) {
  std::size_t dims[4] = {3, frames, 36, 3};
  std::vector<double> uvd(3 * frames * 36 * 3), xyz(uvd.size(), 0.0);
  for (std::size_t k = 0; k < 3; ++k)
    for (std::size_t f = 0; f < frames; ++f)
      for (std::size_t j = 0; j < 36; ++j)
        for (std::size_t c = 0; c < 3; ++c)
          uvd[k + 3 * (f + frames * (j + 36 * c))] = pub_nyu_uvd(k, f, j)[static_cast<int>(c)];
  mat_t* mat = Mat_CreateVer(path.c_str(), nullptr, version);
  REQUIRE(mat);
  for (auto [name, data] :
       {std::pair<const char*, std::vector<double>*>{"joint_uvd", &uvd}, {"joint_xyz", &xyz}}) {
    matvar_t* v = Mat_VarCreate(name, MAT_C_DOUBLE, MAT_T_DOUBLE, 4, dims, data->data(), 0);
    REQUIRE(v);
    REQUIRE(Mat_VarWrite(mat, v, MAT_COMPRESSION_NONE) == 0);
    Mat_VarFree(v);
  }
  Mat_Close(mat);
}
}  // namespace

TEST_CASE("NYU joint_data.mat: kinect 1's joints mapped to MSRA's, with the PNG frames",
          "[datasets][nyu][mat]") {
  REQUIRE(nyu_mat_supported());
  for (mat_ft version : {MAT_FT_MAT5, MAT_FT_MAT73}) {
    INFO("mat version " << static_cast<int>(version));
    TempDir t("nyumat");
    const std::string mp = t.str() + "/joint_data.mat";
    pub_write_joint_data(mp, 2, version);
    const auto uvd = read_nyu_joint_data(mp);
    REQUIRE(uvd.size() == 2);
    CHECK(uvd[1][18].isApprox(pub_nyu_uvd(0, 1, 18)));
    CHECK(read_nyu_joint_data(mp, 2)[0][5].isApprox(pub_nyu_uvd(2, 0, 5)));
    fs::copy_file(kPubReal + "depth_1_0000001.png", t.path / "depth_1_0000001.png");
    fs::copy_file(kPubReal + "depth_1_0000001.png", t.path / "depth_1_0000002.png");
    CHECK(detect_dataset(t.str()) == DatasetKind::kNyu);
    const AnyDataset ds(t.str());
    REQUIRE(ds.size() == 2);
    const Frame f = ds.load(1);
    CHECK(f.has_joints);
    CHECK(f.K.fx == Intrinsics::nyu().fx);
    auto xyz = [&](std::size_t j) {
      const Eigen::Vector3f u = pub_nyu_uvd(0, 1, j);
      return Intrinsics::nyu().backproject(u.x(), u.y(), u.z());
    };
    CHECK(f.joints[kIndexTip].isApprox(xyz(18)));                  // F4_KNU3_A
    CHECK(f.joints[kIndexMcp].isApprox(xyz(23)));                  // F4_KNU1_B
    CHECK(f.joints[kMiddlePip].isApprox(xyz(15)));                 // F3_KNU2_B
    CHECK(f.joints[kRingDip].isApprox(xyz(7)));                    // F2_KNU3_B
    CHECK(f.joints[kLittleTip].isApprox(xyz(0)));                  // F1_KNU3_A
    CHECK(f.joints[kThumbMcp].isApprox(xyz(29)));                  // TH_KNU1_B
    CHECK(f.joints[kThumbTip].isApprox(xyz(24)));                  // TH_KNU3_A
    CHECK(f.joints[kWrist].isApprox(0.5f * (xyz(30) + xyz(31))));  // PALM_1, PALM_2
    // (a bool: Catch would print the two 307200-value vectors on failure, and under -s)
    const bool same_depth = f.depth == read_nyu_depth(kPubReal + "depth_1_0000001.png").depth;
    CHECK(same_depth);
    if (version == MAT_FT_MAT5) {
      // eval --dataset takes the folder as released.
      const CliRun e = run_cli("eval --dataset " + t.str() + " --model " +
                               std::string(PALMTREE_MODELS_DIR) + "/default.ptm");
      INFO(e.err);
      CHECK(e.rc == 0);
      CHECK(e.err.find("2 frames: 2 from " + t.str() + " (nyu)") != std::string::npos);
    }
  }
}

TEST_CASE("NYU joint_data.mat: corrupted, truncated and ill-shaped files name the file",
          "[datasets][nyu][mat]") {
  TempDir t("nyubad");
  const std::string mp = t.str() + "/joint_data.mat";
  pub_write_joint_data(mp, 4, MAT_FT_MAT5);
  const auto size = fs::file_size(mp);
  fs::resize_file(mp, size / 2);
  std::string e = pub_error_of([&] { read_nyu_joint_data(mp); });
  INFO(e);
  CHECK(e.find(mp) != std::string::npos);
  pub_write_text(mp, std::string(4096, 'x'));
  e = pub_error_of([&] { read_nyu_joint_data(mp); });
  CHECK(e.find(mp) != std::string::npos);
  pub_write_text(mp, "");
  CHECK(pub_error_of([&] { read_nyu_joint_data(mp); }).find(mp) != std::string::npos);
  // The right file type, the wrong shape.
  {
    std::size_t dims[2] = {3, 4};
    double d[12] = {};
    mat_t* mat = Mat_CreateVer(mp.c_str(), nullptr, MAT_FT_MAT5);
    matvar_t* v = Mat_VarCreate("joint_uvd", MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims, d, 0);
    Mat_VarWrite(mat, v, MAT_COMPRESSION_NONE);
    Mat_VarFree(v);
    Mat_Close(mat);
  }
  e = pub_error_of([&] { read_nyu_joint_data(mp); });
  CHECK(e.find(mp) != std::string::npos);
  CHECK(e.find("4-D") != std::string::npos);
  // No joint_uvd at all.
  {
    std::size_t dims[2] = {1, 1};
    double d[1] = {1};
    mat_t* mat = Mat_CreateVer(mp.c_str(), nullptr, MAT_FT_MAT5);
    matvar_t* v = Mat_VarCreate("something", MAT_C_DOUBLE, MAT_T_DOUBLE, 2, dims, d, 0);
    Mat_VarWrite(mat, v, MAT_COMPRESSION_NONE);
    Mat_VarFree(v);
    Mat_Close(mat);
  }
  CHECK(pub_error_of([&] { read_nyu_joint_data(mp); }).find("joint_uvd") != std::string::npos);
  CHECK(pub_error_of([&] { read_nyu_joint_data(t.str() + "/missing.mat"); }).find("no such file") !=
        std::string::npos);
}
#else
TEST_CASE("NYU joint_data.mat: a build without libmatio says so", "[datasets][nyu][mat]") {
  TempDir t("nyunomat");
  pub_write_text(t.str() + "/joint_data.mat", "MATLAB 5.0 MAT-file");
  CHECK_FALSE(nyu_mat_supported());
  const std::string e = pub_error_of([&] { read_nyu_joint_data(t.str() + "/joint_data.mat"); });
  CHECK(e.find("libmatio") != std::string::npos);
  CHECK(e.find("joint_data.mat") != std::string::npos);
}
#endif

// ---- Real + synthetic frames in one command -----------------------------------------------

TEST_CASE("train --dataset HANDS2017 --synth N: one model from both, and eval reads the folder",
          "[datasets][hands17][cli]") {
  TempDir t("mix");
  // Labels: the bundled model's estimate of the real HANDS2017 frame (a plausible hand).
  const auto joints = pub_estimate_joints("--intrinsics " + kPubHands17Camera);
  fs::create_directories(t.path / "images");
  std::string ann;
  for (int i = 1; i <= 2; ++i) {
    char name[32];
    std::snprintf(name, sizeof name, "image_D%08d.png", i);
    fs::copy_file(kPubHands17Frame, t.path / "images" / name);
    ann += pub_hands17_line(name, pub_to_bighand(joints));
  }
  pub_write_text(t.str() + "/Training_Annotation.txt", ann);
  const std::string model = t.str() + "/mix.ptpm";
  const CliRun r =
      run_cli("train --dataset " + t.str() + " --synth 10 --seed 5 --trees 1 --depth 4 " +
              "--candidates 10 --min-leaf 5 --wrist-samples 16 --mcp-samples 16 " +
              "--finger-samples 8 --threads 1 --dist-max 400 --out " + model);
  INFO(r.err);
  REQUIRE(r.rc == 0);
  CHECK(r.err.find("12 frames: 2 from " + t.str() + " (hands2017), 10 synthetic") !=
        std::string::npos);
  CHECK(fs::exists(model));
  const CliRun e = run_cli("eval --dataset " + t.str() + " --model " + model);
  INFO(e.err);
  CHECK(e.rc == 0);
  CHECK(e.err.find("2 frames: 2 from") != std::string::npos);
  // Repeated --dataset and --limit over the whole list.
  const CliRun two = run_cli("eval --dataset " + t.str() + " --dataset " + t.str() +
                             " --limit 3 --model " + model);
  CHECK(two.rc == 0);
  CHECK(two.err.find("3 frames: 2 from " + t.str() + " (hands2017), 1 from") != std::string::npos);
  // --intrinsics refused for an MSRA folder (its camera is its intrinsics.txt), with the reason.
  {
    MsraWriter w(t.str() + "/msra");
    Frame f;
    f.resize(Intrinsics::msra());
    f.has_joints = true;
    w.add(f);
  }
  const CliRun msra = run_cli("eval --dataset " + t.str() + "/msra --intrinsics " +
                              kPubHands17Camera + " --model " + model);
  CHECK(msra.rc != 0);
  CHECK(msra.err.find("intrinsics.txt") != std::string::npos);
}
