// Dataset readers and writers (DESIGN.md, "File formats"; user guide in docs/datasets.md).
// Every failure throws train::Error whose message names the file (and the frame/line/field)
// and what is wrong. Sizes read from files are validated before anything is allocated.
#pragma once

#include <palmtree/train/frame.h>

#include <array>
#include <atomic>
#include <cstddef>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace palmtree::train {

// Largest image side accepted from any file header (guards against hostile headers).
inline constexpr int kMaxImageSide = 4096;

// ---- MSRA-15 ------------------------------------------------------------------------------
// A folder holds joint.txt and NNNNNN_depth.bin; palmtree also writes NNNNNN_normals.bin
// (float32 H x W x 3, exact normals) and NNNNNN_labels.bin (uint8 H x W part labels) next to
// them when the frame has them. Readers pick those up when present. When the frames' intrinsics
// are not the MSRA camera the writer also writes intrinsics.txt ("fx fy cx cy width height"),
// which the reader then uses instead of ReadOptions::K.

// Writes frames into `dir` (created if missing) in MSRA-15 layout. Frames are numbered in the
// order they are added. joint.txt is written by finish() (and by the destructor if needed).
class MsraWriter {
 public:
  explicit MsraWriter(std::string dir);
  ~MsraWriter();
  MsraWriter(const MsraWriter&) = delete;
  MsraWriter& operator=(const MsraWriter&) = delete;
  // Adds frame number size(); the frame must have joints. Writes the depth (bounding box of the
  // non-zero pixels), and the normals/labels files when the frame has them. All frames of one
  // folder must share the same intrinsics.
  void add(const Frame& frame);
  // Writes joint.txt. Idempotent.
  void finish();
  std::size_t size() const { return joints_.size(); }

 private:
  std::string dir_;
  std::vector<Joints> joints_;
  bool finished_ = false;
  std::optional<Intrinsics> K_;
};

// Options for reading long sequences.
struct ReadOptions {
  bool skip_bad = false;  // skip unreadable frames (counted) instead of failing
  Intrinsics K = Intrinsics::msra();
};

// One MSRA gesture folder (joint.txt + NNNNNN_depth.bin ...). Frames are loaded lazily.
// Opening parses joint.txt and checks every depth file's header and size; with skip_bad the
// frames failing that check (or with a bad joint line) are dropped and counted in skipped(),
// and size() counts only the frames kept.
class MsraFolder {
 public:
  explicit MsraFolder(std::string dir, ReadOptions opts = {});
  MsraFolder(const MsraFolder& o);
  MsraFolder& operator=(const MsraFolder& o);
  std::size_t size() const;
  // Loads frame i (depth, joints and, when present, normals and labels). Throws Error naming
  // the file on a bad frame.
  Frame load(std::size_t i) const;
  // Like load(), but with skip_bad a bad frame returns false (and is counted in skipped());
  // without skip_bad it throws like load().
  bool try_load(std::size_t i, Frame& out) const;
  const std::string& dir() const { return dir_; }
  // Number of frames skipped so far (at open and by try_load).
  std::size_t skipped() const { return skipped_open_ + skipped_load_.load(); }
  // File number (NNNNNN) of frame i.
  std::size_t frame_number(std::size_t i) const;
  // The intrinsics the frames are read with.
  const Intrinsics& intrinsics() const { return opts_.K; }

 private:
  std::string dir_;
  ReadOptions opts_;
  std::vector<Joints> joints_;
  std::vector<std::size_t> numbers_;  // file number of each kept frame
  std::size_t skipped_open_ = 0;
  mutable std::atomic<std::size_t> skipped_load_{0};
};

// Reads one NNNNNN_depth.bin (depth only).
Frame read_msra_depth(const std::string& path, const Intrinsics& K = Intrinsics::msra());

// What was wrong in a joint.txt read leniently (see read_msra_joints).
struct JointFileIssues {
  std::vector<std::size_t> bad;  // frames whose line is malformed (ascending)
  std::size_t missing = 0;       // frames announced by the count but without a line
  std::size_t extra = 0;         // lines beyond the count (ignored)
  std::string first_error;       // message for the first bad line
};

// Reads an MSRA joint.txt: the frame count, then that many lines of 21 x (x y z) (file
// convention y up, z negative), returned in the camera frame. Without `issues` any problem
// throws; with it, bad lines are recorded there (their joints are left zero), missing lines
// shorten the result and extra lines are ignored.
std::vector<Joints> read_msra_joints(const std::string& path, JointFileIssues* issues = nullptr);

// Path of frame `number` of an MSRA folder: dir/NNNNNN_<kind>.bin, kind = depth|normals|labels.
std::string msra_frame_path(const std::string& dir, std::size_t number, const char* kind);

// ---- Whole MSRA trees and datasets -----------------------------------------------------------

// The gesture folders under an MSRA root (P0..P8/<gesture>/, sorted by subject then gesture).
// A folder that itself holds joint.txt is returned alone. Throws if nothing is found.
std::vector<std::string> list_msra_folders(const std::string& root);

// Subject id of a gesture folder: k for a folder whose parent is named "P<k>", else -1.
int msra_subject(const std::string& folder);

// Several MSRA folders behind one global frame index, with the subject of every frame.
class Dataset {
 public:
  // `root` is an MSRA root or a single gesture folder (see list_msra_folders).
  explicit Dataset(const std::string& root, ReadOptions opts = {});
  Dataset(const std::vector<std::string>& folders, ReadOptions opts);
  std::size_t size() const { return total_; }
  Frame load(std::size_t i) const;
  bool try_load(std::size_t i, Frame& out) const;  // see MsraFolder::try_load
  int subject(std::size_t i) const;
  // The distinct subject ids, ascending.
  std::vector<int> subjects() const;
  std::size_t skipped() const;
  std::size_t num_folders() const { return folders_.size(); }
  const MsraFolder& folder(std::size_t k) const { return folders_[k]; }
  // (folder index, frame index inside that folder) of global frame i.
  std::pair<std::size_t, std::size_t> locate(std::size_t i) const;

 private:
  std::vector<MsraFolder> folders_;
  std::vector<int> subject_;        // per folder
  std::vector<std::size_t> start_;  // global index of each folder's first frame
  std::size_t total_ = 0;
};

// Leave-one-subject-out split: train = frames of every subject but `subject`, test = its frames.
struct Split {
  std::vector<std::size_t> train;
  std::vector<std::size_t> test;
};
Split leave_one_subject_out(const Dataset& ds, int subject);

// ---- Dataset keypoints other than MSRA's 21 ---------------------------------------------------
// A dataset's own labelled joints (ICVL's 16, NYU's 14) in the camera frame, with the bone
// structure for drawing and the nearest MSRA joint of each.
struct Keypoints {
  std::string dataset;               // "icvl" or "nyu"
  std::vector<Eigen::Vector3f> uvd;  // as labelled: pixel u, v and depth in mm
  std::vector<Eigen::Vector3f> xyz;  // camera frame (x right, y down, z forward), mm
  std::vector<int> parent;           // bone to this joint's parent, -1 for none
  std::vector<int> finger;           // MSRA finger order (0 index .. 4 thumb), -1 palm
  std::vector<int> to_msra;          // nearest MSRA joint index, -1 when none
  std::vector<const char*> names;
  std::size_t size() const { return uvd.size(); }
};

// An estimate against a dataset's keypoints: per label the distance (mm; -1 for a label without
// an MSRA counterpart), the mean over the fingertips (the labels both sets place alike) and over
// every mapped label. joint_of(i) gives the estimate of label i.
struct KeypointErrors {
  std::vector<double> per_label_mm;
  double fingertips_mm = 0, mapped_mm = 0;
};
template <class JointOf>
KeypointErrors keypoint_errors(const Keypoints& k, JointOf joint_of) {
  KeypointErrors e;
  e.per_label_mm.assign(k.size(), -1.0);
  double tips = 0, all = 0;
  int n_tips = 0, n_all = 0;
  for (std::size_t i = 0; i < k.size(); ++i) {
    const int m = k.to_msra[i];
    if (m < 0) continue;
    const double d = (Eigen::Vector3f(joint_of(i)) - k.xyz[i]).norm();
    e.per_label_mm[i] = d;
    all += d;
    ++n_all;
    if (m > 0 && (m - 1) % 4 == 3) {  // a fingertip (finger_joint(f, 3))
      tips += d;
      ++n_tips;
    }
  }
  e.fingertips_mm = n_tips ? tips / n_tips : 0.0;
  e.mapped_mm = n_all ? all / n_all : 0.0;
  return e;
}
// MSRA joints (e.g. a PoseResult's) through each label's nearest MSRA joint.
inline KeypointErrors keypoint_errors(const Keypoints& k, const Joints& joints) {
  return keypoint_errors(
      k, [&](std::size_t i) { return joints[static_cast<std::size_t>(k.to_msra[i])]; });
}

// ---- ICVL -------------------------------------------------------------------------------------
// 320 x 240 16-bit PNG depth in mm; labels.txt lines `name u1 v1 d1 ... u16 v16 d16`.
inline constexpr int kIcvlNumJoints = 16;
inline constexpr std::array<const char*, kIcvlNumJoints> kIcvlJointNames = {
    "palm",      "thumb_root",  "thumb_mid",  "thumb_tip",  "index_root", "index_mid",
    "index_tip", "middle_root", "middle_mid", "middle_tip", "ring_root",  "ring_mid",
    "ring_tip",  "pinky_root",  "pinky_mid",  "pinky_tip"};
// Nearest MSRA joint of each ICVL joint: finger root -> MCP, mid -> PIP, tip -> TIP; thumb root
// -> thumb_mcp (17), thumb mid -> thumb_pip (18), thumb tip -> 20; the palm centre has none.
inline constexpr std::array<int, kIcvlNumJoints> kIcvlToMsra = {
    -1,         kThumbMcp,  kThumbPip, kThumbTip, kIndexMcp, kIndexPip,  kIndexTip,  kMiddleMcp,
    kMiddlePip, kMiddleTip, kRingMcp,  kRingPip,  kRingTip,  kLittleMcp, kLittlePip, kLittleTip};

struct IcvlLabel {
  std::string name;  // image path as written in the label file (relative to the Depth folder)
  std::array<Eigen::Vector3f, kIcvlNumJoints> uvd{};
  std::array<Eigen::Vector3f, kIcvlNumJoints> xyz{};  // camera frame, backprojected with K
};

// Reads a 16-bit single-channel PNG in mm of the ICVL size (K.width x K.height).
Frame read_icvl_depth(const std::string& path, const Intrinsics& K = Intrinsics::icvl());
// Reads an ICVL label file. With skip_bad, malformed lines are skipped and counted in *skipped.
std::vector<IcvlLabel> read_icvl_labels(const std::string& path, bool skip_bad = false,
                                        std::size_t* skipped = nullptr,
                                        const Intrinsics& K = Intrinsics::icvl());
Keypoints icvl_keypoints(const IcvlLabel& label);

// An ICVL sequence: a label file plus the folder its image names are relative to (by default
// <label file's folder>/Depth, as in the ICVL release).
class IcvlSequence {
 public:
  explicit IcvlSequence(const std::string& labels_file, std::string depth_dir = "",
                        ReadOptions opts = {false, Intrinsics::icvl()});
  std::size_t size() const { return labels_.size(); }
  Frame load(std::size_t i) const;  // depth only (has_joints false: ICVL has 16 joints)
  bool try_load(std::size_t i, Frame& out) const;  // see MsraFolder::try_load
  const IcvlLabel& label(std::size_t i) const { return labels_.at(i); }
  std::size_t skipped() const { return skipped_open_ + skipped_load_.load(); }

 private:
  std::string depth_dir_;
  ReadOptions opts_;
  std::vector<IcvlLabel> labels_;
  std::size_t skipped_open_ = 0;
  mutable std::atomic<std::size_t> skipped_load_{0};
};

// ---- NYU --------------------------------------------------------------------------------------
// 640 x 480 8-bit RGB PNG, depth mm = (G << 8) | B, 0 = none. Labels: 14 (u, v, d) in the
// evaluation order below. NYU's own 3-D convention has y up (v = cy - fy y / z); the xyz here are
// in OUR camera frame (y down), i.e. Intrinsics::backproject(u, v, d), so y_ours = -y_nyu.
inline constexpr int kNyuNumJoints = 14;
inline constexpr std::array<const char*, kNyuNumJoints> kNyuJointNames = {
    "pinky_tip", "pinky_mid", "ring_tip",  "ring_mid",   "middle_tip", "middle_mid", "index_tip",
    "index_mid", "thumb_tip", "thumb_mid", "thumb_root", "palm_1",     "palm_2",     "palm_centre"};
// MSRA joint of each NYU joint: TIP -> TIP and "mid" (PIP) -> PIP; thumb root -> thumb_mcp is
// only approximate (see kNyuDirect); the palm points have no MSRA counterpart.
inline constexpr std::array<int, kNyuNumJoints> kNyuToMsra = {
    kLittleTip, kLittlePip, kRingTip,  kRingPip,  kMiddleTip, kMiddlePip, kIndexTip,
    kIndexPip,  kThumbTip,  kThumbPip, kThumbMcp, -1,         -1,         -1};
// True where the mapping is direct (the 10 TIP and PIP joints), false where only nearest.
inline constexpr std::array<bool, kNyuNumJoints> kNyuDirect = {
    true, true, true, true, true, true, true, true, true, true, false, false, false, false};

struct NyuLabels {
  std::string name;  // leading non-numeric token of the line, if any (e.g. a method name)
  std::array<Eigen::Vector3f, kNyuNumJoints> uvd{};
  std::array<Eigen::Vector3f, kNyuNumJoints> xyz{};  // OUR camera frame (y down), mm
};

// Reads an NYU depth PNG. K must match the image size (default: Intrinsics::nyu()).
Frame read_nyu_depth(const std::string& path, const Intrinsics& K = Intrinsics::nyu());
// Reads a text file of NYU labels: one frame per line, 42 numbers (14 x u v d), optionally
// preceded by a name. With skip_bad, malformed lines are skipped and counted in *skipped.
std::vector<NyuLabels> read_nyu_labels(const std::string& path, bool skip_bad = false,
                                       std::size_t* skipped = nullptr,
                                       const Intrinsics& K = Intrinsics::nyu());
Keypoints nyu_keypoints(const NyuLabels& labels);

// ---- Generic 16-bit PNG depth ---------------------------------------------------------------
// A single-channel 16-bit PNG; depth mm = value * unit_mm (0.125 for the SR305, 1 for
// HANDS2017). The image size must match K exactly.
Frame read_png_depth(const std::string& path, const Intrinsics& K, float unit_mm);

// Known cameras of the real frames in tests/data/real.
Intrinsics sr305_intrinsics();    // 640 x 480, f 476.007, c (313.683, 242.755); unit 0.125 mm
Intrinsics hands17_intrinsics();  // 640 x 480, f 475.066, c (315.945, 245.287); unit 1 mm

// ---- NYU joint_data.mat (the release's labels) -------------------------------------------
// joint_data.mat holds joint_uvd and joint_xyz, MATLAB arrays of size [kinects (3)] x [frames]
// x [36 joints] x [3]. Per finger F1 (little), F2 (ring), F3 (middle), F4 (index), TH (thumb):
// KNU3_A, KNU3_B, KNU2_A, KNU2_B, KNU1_A, KNU1_B (from the tip toward the palm; A the distal
// and B the proximal end of each bone), then PALM_1 .. PALM_6.
inline constexpr int kNyuMatJoints = 36;
// NYU joint of each MSRA joint (-1: the wrist, interpolated as the mean of PALM_1 and PALM_2).
// Fingers: MCP = KNU1_B, PIP = KNU2_B, DIP = KNU3_B, TIP = KNU3_A. Thumb: 17 (CMC) = TH_KNU1_B,
// 18 (MCP) = TH_KNU2_B, 19 (IP) = TH_KNU3_B, 20 = TH_KNU3_A. See docs/datasets.md.
inline constexpr std::array<int, kNumJoints> kNyuMatToMsra = {
    -1, 23, 21, 19, 18, 17, 15, 13, 12, 11, 9, 7, 6, 5, 3, 1, 0, 29, 27, 25, 24};
inline constexpr int kNyuMatPalm1 = 30, kNyuMatPalm2 = 31;

// True when this build reads .mat files (libmatio found at configure time).
bool nyu_mat_supported();
// The uvd labels of one kinect (0-based) of an NYU joint_data.mat: per frame the 36 (u, v, d).
// Throws Error naming the file on a missing, corrupted or truncated file, a missing or
// ill-shaped joint_uvd, or a build without libmatio.
std::vector<std::array<Eigen::Vector3f, kNyuMatJoints>> read_nyu_joint_data(const std::string& path,
                                                                            int kinect = 0);
// 36 NYU uvd -> 21 MSRA-order joints in OUR camera frame (backprojected with K, y down).
Joints nyu_mat_to_msra(const std::array<Eigen::Vector3f, kNyuMatJoints>& uvd, const Intrinsics& K);

// An NYU release folder (train/ or test/): joint_data.mat + depth_1_NNNNNNN.png (kinect 1,
// NNNNNNN from 0000001). Frames carry the 21 mapped joints (has_joints).
class NyuDataset {
 public:
  explicit NyuDataset(const std::string& dir, const Intrinsics& K = Intrinsics::nyu());
  std::size_t size() const { return joints_.size(); }
  Frame load(std::size_t i) const;
  const std::string& dir() const { return dir_; }

 private:
  std::string dir_;
  Intrinsics K_;
  std::vector<Joints> joints_;
};

// ---- HANDS2017 / BigHand2.2M --------------------------------------------------------------
// Training_Annotation.txt: per line an image name (image_D00000001.png) and 21 x (x y z) in mm,
// camera frame (y down). BigHand order: wrist, the MCPs of thumb, index, middle, ring, little,
// then PIP, DIP, TIP of thumb, then of index, middle, ring, little.
// MSRA joint of each BigHand joint.
inline constexpr std::array<int, kNumJoints> kHands17ToMsra = {
    kWrist,     kThumbMcp, kIndexMcp, kMiddleMcp, kRingMcp,   kLittleMcp, kThumbPip,
    kThumbDip,  kThumbTip, kIndexPip, kIndexDip,  kIndexTip,  kMiddlePip, kMiddleDip,
    kMiddleTip, kRingPip,  kRingDip,  kRingTip,   kLittlePip, kLittleDip, kLittleTip};

struct Hands17Label {
  std::string name;  // image file name as written
  Joints joints{};   // MSRA order, camera frame, mm
};
// Reads an annotation file; bad lines throw Error naming the file and the line.
std::vector<Hands17Label> read_hands17_annotations(const std::string& path);

// A HANDS2017 folder: DIR/Training_Annotation.txt (or a given .txt) with the images in DIR/images/
// or DIR/. Frames: 16-bit PNG in mm, camera hands17_intrinsics() unless K is given.
class Hands17Dataset {
 public:
  explicit Hands17Dataset(const std::string& path, const Intrinsics& K = hands17_intrinsics());
  std::size_t size() const { return labels_.size(); }
  Frame load(std::size_t i) const;

 private:
  std::string image_dir_;
  Intrinsics K_;
  std::vector<Hands17Label> labels_;
};

// ---- Any labelled dataset folder --------------------------------------------------------
// A folder of labelled frames in any supported layout: NYU (joint_data.mat), HANDS2017
// (Training_Annotation.txt, or that file itself) or MSRA (see Dataset).
enum class DatasetKind { kMsra, kNyu, kHands17 };
DatasetKind detect_dataset(const std::string& path);
const char* dataset_kind_name(DatasetKind k);

class AnyDataset {
 public:
  // camera: fx, fy, cx, cy replacing the NYU / HANDS2017 camera (Error for MSRA folders, which
  // carry their own intrinsics.txt).
  explicit AnyDataset(const std::string& path,
                      const std::optional<std::array<float, 4>>& camera = std::nullopt);
  std::size_t size() const;
  Frame load(std::size_t i) const;
  DatasetKind kind() const { return kind_; }

 private:
  DatasetKind kind_;
  std::unique_ptr<Dataset> msra_;
  std::unique_ptr<NyuDataset> nyu_;
  std::unique_ptr<Hands17Dataset> hands17_;
};

// ---- One frame from any supported file ------------------------------------------------------
enum class Format { kAuto, kMsra, kIcvl, kNyu, kPng };
// "auto", "msra", "icvl", "nyu", "png" (throws Error otherwise).
Format parse_format(const std::string& s);
const char* format_name(Format f);

struct LoadOptions {
  // Intrinsics to use. MSRA: default the folder's intrinsics.txt, else the MSRA camera. PNG:
  // default fx = fy = 241.42 * width / 320, principal point at the image centre. ICVL and NYU:
  // default their own cameras. Given intrinsics must match the image size.
  std::optional<Intrinsics> K;
  // fx, fy, cx, cy for a camera whose image size is the frame's (--intrinsics fx,fy,cx,cy):
  // used when K is not given; any format.
  std::optional<std::array<float, 4>> camera;
  std::optional<float> unit_mm;  // generic PNG depth unit (default 1 mm)
  bool joints = true;            // MSRA: take the frame's joints from the folder's joint.txt
  // ICVL or NYU label file for the frame. Empty: NYU labels are looked for next to the image
  // (gt_test_frame<N>_uvd_14joints.txt or gt_train_... for depth_<k>_<N>.png).
  std::string labels_path;
};

struct LoadedFrame {
  Frame frame;
  Format format = Format::kAuto;       // the format actually read
  std::optional<Keypoints> keypoints;  // ICVL/NYU labels when found
  // True for a generic PNG read without K or camera: the MSRA camera scaled to the frame size
  // was assumed (the commands warn about it).
  bool camera_assumed = false;
};

// The intrinsics of `camera` (fx, fy, cx, cy) for a width x height image.
Intrinsics camera_intrinsics(const std::array<float, 4>& camera, int width, int height);

// Loads one frame. kAuto: *.bin -> MSRA (joints from joint.txt next to it when present);
// 8-bit RGB PNG -> NYU; 16-bit grey PNG -> ICVL if 320 x 240 and neither K nor unit_mm is
// given, else generic PNG. Used by every command taking --input FRAME.
Frame load_frame(const std::string& path, Format fmt = Format::kAuto, const LoadOptions& opts = {});
LoadedFrame load_frame_labelled(const std::string& path, Format fmt = Format::kAuto,
                                const LoadOptions& opts = {});

// Reads 21 joints in camera-frame mm from a text file of 63 numbers (21 x "x y z", any
// whitespace or commas) or a JSON object {"joints": [[x, y, z], ... 21 entries]}.
Joints read_joints_file(const std::string& path);

}  // namespace palmtree::train
