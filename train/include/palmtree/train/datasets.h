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

}  // namespace palmtree::train
