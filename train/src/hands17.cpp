// HANDS2017 / BigHand2.2M: Training_Annotation.txt (21 camera-frame joints in mm per image) and
// 16-bit PNG depth in mm; plus AnyDataset, the folder of any labelled layout.
#include <palmtree/train/datasets.h>

#include <filesystem>

#include "ds_util.h"

namespace palmtree::train {
namespace fs = std::filesystem;

namespace {
constexpr long long kMaxAnnotationBytes = 1ll << 30;  // the full 957k-frame file is ~0.6 GB
}

std::vector<Hands17Label> read_hands17_annotations(const std::string& path) {
  const auto lines = ds::read_lines(path, kMaxAnnotationBytes);
  std::vector<Hands17Label> out;
  std::vector<float> v;
  std::string what;
  for (std::size_t ln = 0; ln < lines.size(); ++ln) {
    const std::string& l = lines[ln];
    if (ds::is_blank(l)) continue;
    auto bad = [&](const std::string& why) {
      return Error(path + ": line " + std::to_string(ln + 1) + ": " + why);
    };
    const std::size_t b = l.find_first_not_of(" \t");
    const std::size_t e = l.find_first_of(" \t", b);
    Hands17Label lab;
    lab.name = l.substr(b, e == std::string::npos ? std::string::npos : e - b);
    if (lab.name.size() < 5 || lab.name.compare(lab.name.size() - 4, 4, ".png") != 0)
      throw bad("expected an image name (image_D00000001.png) first, got '" + lab.name + "'");
    if (!ds::parse_floats(e == std::string::npos ? "" : l.c_str() + e, v, &what)) throw bad(what);
    if (v.size() != 3 * kNumJoints)
      throw bad("expected 63 values (21 joints x y z) after the name, got " +
                std::to_string(v.size()));
    for (int k = 0; k < kNumJoints; ++k) {
      const Eigen::Vector3f p(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
      if (!(p.z() > 0.0f))
        throw bad("joint " + std::to_string(k + 1) + " has z <= 0 (behind the camera)");
      lab.joints[kHands17ToMsra[static_cast<std::size_t>(k)]] = p;
    }
    out.push_back(std::move(lab));
  }
  if (out.empty()) throw Error(path + ": no annotation lines");
  return out;
}

Hands17Dataset::Hands17Dataset(const std::string& path, const Intrinsics& K) : K_(K) {
  ds::check_intrinsics(K_, path);
  std::error_code ec;
  std::string file = path;
  if (fs::is_directory(path, ec)) file = path + "/Training_Annotation.txt";
  if (!fs::exists(file, ec)) throw Error(file + ": no such file");
  const fs::path dir =
      fs::path(file).parent_path().empty() ? fs::path(".") : fs::path(file).parent_path();
  labels_ = read_hands17_annotations(file);
  image_dir_ = dir.string();
  if (!fs::exists(dir / labels_[0].name, ec) && fs::is_directory(dir / "images", ec))
    image_dir_ = (dir / "images").string();
}

Frame Hands17Dataset::load(std::size_t i) const {
  if (i >= labels_.size())
    throw Error(image_dir_ + ": frame " + std::to_string(i) + " out of range (" +
                std::to_string(labels_.size()) + " frames)");
  Frame f = read_png_depth(image_dir_ + "/" + labels_[i].name, K_, 1.0f);
  f.has_joints = true;
  f.joints = labels_[i].joints;
  return f;
}

DatasetKind detect_dataset(const std::string& path) {
  std::error_code ec;
  if (!fs::exists(path, ec)) throw Error(path + ": no such file or folder");
  if (!fs::is_directory(path, ec)) {
    if (fs::path(path).filename() == "joint_data.mat")
      throw Error(path + ": give the NYU folder that holds joint_data.mat, not the file");
    return DatasetKind::kHands17;  // an annotation file
  }
  if (fs::exists(fs::path(path) / "joint_data.mat", ec)) return DatasetKind::kNyu;
  if (fs::exists(fs::path(path) / "Training_Annotation.txt", ec)) return DatasetKind::kHands17;
  return DatasetKind::kMsra;
}

const char* dataset_kind_name(DatasetKind k) {
  switch (k) {
    case DatasetKind::kMsra:
      return "msra";
    case DatasetKind::kNyu:
      return "nyu";
    case DatasetKind::kHands17:
      return "hands2017";
  }
  return "?";
}

AnyDataset::AnyDataset(const std::string& path, const std::optional<std::array<float, 4>>& camera)
    : kind_(detect_dataset(path)) {
  switch (kind_) {
    case DatasetKind::kMsra:
      if (camera)
        throw Error(path + ": --intrinsics is for NYU and HANDS2017 folders; an MSRA folder " +
                    "takes its camera from intrinsics.txt");
      msra_ = std::make_unique<Dataset>(path);
      break;
    case DatasetKind::kNyu:
      nyu_ = std::make_unique<NyuDataset>(
          path, camera ? camera_intrinsics(*camera, 640, 480) : Intrinsics::nyu());
      break;
    case DatasetKind::kHands17:
      hands17_ = std::make_unique<Hands17Dataset>(
          path, camera ? camera_intrinsics(*camera, 640, 480) : hands17_intrinsics());
      break;
  }
}

std::size_t AnyDataset::size() const {
  return msra_ ? msra_->size() : nyu_ ? nyu_->size() : hands17_->size();
}

Frame AnyDataset::load(std::size_t i) const {
  return msra_ ? msra_->load(i) : nyu_ ? nyu_->load(i) : hands17_->load(i);
}

}  // namespace palmtree::train
