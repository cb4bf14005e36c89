// Dataset readers and writers (DESIGN.md, "File formats"). Every failure throws train::Error
// whose message names the file (and the frame/field) and what is wrong.
#pragma once

#include <palmtree/train/frame.h>

#include <cstddef>
#include <string>
#include <vector>

namespace palmtree::train {

// ---- MSRA-15 ------------------------------------------------------------------------------
// A folder holds joint.txt and NNNNNN_depth.bin; palmtree also writes NNNNNN_normals.bin
// (float32 H x W x 3, exact normals) and NNNNNN_labels.bin (uint8 H x W part labels) next to
// them when the frame has them. Readers pick those up when present.

// Writes frames into `dir` (created if missing) in MSRA-15 layout. Frames are numbered in the
// order they are added. joint.txt is written by finish() (and by the destructor if needed).
class MsraWriter {
 public:
  explicit MsraWriter(std::string dir);
  ~MsraWriter();
  MsraWriter(const MsraWriter&) = delete;
  MsraWriter& operator=(const MsraWriter&) = delete;
  // Adds frame number size(); the frame must have joints. Writes the depth (bounding box of the
  // non-zero pixels), and the normals/labels files when the frame has them.
  void add(const Frame& frame);
  // Writes joint.txt. Idempotent.
  void finish();
  std::size_t size() const { return joints_.size(); }

 private:
  std::string dir_;
  std::vector<Joints> joints_;
  bool finished_ = false;
};

// Options for reading long sequences.
struct ReadOptions {
  bool skip_bad = false;  // skip unreadable frames (counted) instead of failing
  Intrinsics K = Intrinsics::msra();
};

// One MSRA gesture folder (joint.txt + NNNNNN_depth.bin ...). Frames are loaded lazily.
class MsraFolder {
 public:
  explicit MsraFolder(std::string dir, ReadOptions opts = {});
  std::size_t size() const;
  // Loads frame i (depth, joints and, when present, normals and labels). Throws Error naming
  // the file on a bad frame.
  Frame load(std::size_t i) const;
  const std::string& dir() const { return dir_; }

 private:
  std::string dir_;
  ReadOptions opts_;
  std::vector<Joints> joints_;
};

// Reads one NNNNNN_depth.bin (depth only).
Frame read_msra_depth(const std::string& path, const Intrinsics& K = Intrinsics::msra());

}  // namespace palmtree::train
