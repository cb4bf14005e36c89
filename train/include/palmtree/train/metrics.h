// Pose evaluation metrics (paper section 6): mean joint error, per-joint error, the success
// rate (fraction of frames whose worst joint is within D mm) and the error by viewpoint.
#pragma once

#include <palmtree/types.h>

#include <array>
#include <string>
#include <vector>

namespace palmtree {
struct PoseModelView;  // pipeline.h
}  // namespace palmtree

namespace palmtree::train {

// Palm orientation of a ground-truth pose, relative to the camera, in degrees, in the
// renderer's convention (docs/renderer.md: camera_from_hand = Rz(roll) Rx(pitch) Ry(yaw)
// diag(1, -1, -1)), so synthetic sets are binned by the yaw and pitch they were drawn with:
// both 0 when the palm faces the camera with the fingers up; yaw > 0 brings the thumb side
// toward the camera, pitch > 0 tips the fingers toward it; independent of the in-plane roll.
// Computed from the wrist and the MCP joints, so it works for any labelled frame.
struct PalmAngles {
  float yaw_deg = 0;
  float pitch_deg = 0;
};
PalmAngles palm_viewpoint(const Joints& gt);

// The hand's length from its 21 joints: wrist to middle MCP plus the middle finger's three
// bones (wrist to the middle fingertip with the hand flat, as HandShape::hand_length()), mm.
float hand_length(const Joints& j);

class PoseMetrics {
 public:
  static constexpr int kMaxThreshold = 80;  // success rate for D = 0 .. 80 mm

  // Adds one frame's estimate against its ground truth; ms = the estimate's latency.
  void add(const Joints& estimate, const Joints& gt, double ms);

  int frames() const { return static_cast<int>(worst_.size()); }
  double mean_error_mm() const;  // mean over frames and joints
  std::array<double, kNumJoints> per_joint_mm() const;
  double success_rate(double threshold_mm) const;  // fraction of frames with worst joint <= D
  double median_ms() const;
  // Frame i's worst joint (index in DESIGN.md order) and its error, mm.
  int worst_joint(int i) const { return worst_joint_[static_cast<std::size_t>(i)]; }
  double worst_mm(int i) const { return worst_[static_cast<std::size_t>(i)]; }
  // Over the frames whose worst joint is beyond `threshold_mm`: how often each joint is the
  // worst one (which joints decide the failures of the success rate).
  std::array<int, kNumJoints> failures_by_joint(double threshold_mm) const;
  // Mean error per viewpoint bin of `bin_deg` degrees: (bin centre, mean error, frames).
  struct Bin {
    float centre_deg;
    double mean_mm;
    int frames;
  };
  std::vector<Bin> error_by_yaw(float bin_deg = 10) const;
  std::vector<Bin> error_by_pitch(float bin_deg = 10) const;
  // The frames by the true hand's length (hand_length(gt)) in bins of 20 mm from 140 mm (the
  // first and last bins also take the shorter and longer hands): per bin its lower edge, the
  // mean joint error, the frames within 40 mm and the frame count (empty bins left out).
  struct LengthBin {
    float from_mm;
    double mean_mm;
    double within40;
    int frames;
  };
  std::vector<LengthBin> error_by_hand_length() const;
  // Fraction of frames with a joint more than `mm` off.
  double beyond_rate(double mm) const { return 1.0 - success_rate(mm); }
  // Frames on the wrong blob: the estimated palm centre (the mean of the wrist and the five
  // MCPs) more than kWrongBlobMm from the true one (a skeleton on a hand's own blob, however
  // wrong its fingers, is nearer). A frame without a hand counts too (its joints are not on it).
  static constexpr double kWrongBlobMm = 100.0;
  double wrong_blob_rate() const;
  // Gestures (PoseModelView::gesture): a frame with a true gesture label (Frame::gesture) and
  // the estimate's (-1: none). The accuracy is over the labelled frames added (0 without).
  void add_gesture(int truth, int estimate);
  int gesture_frames() const { return gesture_frames_; }
  double gesture_accuracy() const {
    return gesture_frames_ ? static_cast<double>(gesture_correct_) / gesture_frames_ : 0.0;
  }
  // confusion[truth][estimate + 1] (column 0: no gesture), frames.
  const std::array<std::array<int, 18>, 17>& gesture_confusion() const { return confusion_; }

  // JSON with frames, mean_error_mm, per_joint_mm (21), success_rate {"0","10",...,"80"},
  // ms_per_frame, error_by_yaw, error_by_pitch, failures_40mm (per joint: frames beyond
  // 40 mm whose worst joint it is), wrong_blob (the fraction) and per_frame ([{mean_mm,
  // worst_mm, worst_joint, joint_mm (21), palm_mm, yaw_deg, pitch_deg}], the viewpoint of the
  // true palm; palm_mm the palm centre's error).
  std::string to_json() const;
  // Human-readable summary.
  std::string to_text() const;
  // Writes the success-rate curve, the per-joint errors and the error by viewpoint as SVG
  // pictures into `dir` (the paper's figures 5 and 6): success_rate.svg, per_joint.svg,
  // error_by_yaw.svg, error_by_pitch.svg.
  void write_plots(const std::string& dir) const;

 private:
  std::vector<double> worst_, mean_, ms_;
  std::vector<int> worst_joint_;
  std::vector<std::array<float, kNumJoints>> joint_err_;
  std::vector<PalmAngles> view_;
  std::vector<float> length_;
  std::vector<float> palm_off_;  // mm, the palm centre's error
  std::array<double, kNumJoints> joint_sum_{};
  std::vector<Bin> bins(bool yaw, float bin_deg) const;
  int gesture_frames_ = 0, gesture_correct_ = 0;
  std::array<std::array<int, 18>, 17> confusion_{};
};

// Frames 0..frames-1 of `gen` through a PosePipeline on `view` (initialised again whenever the
// frame size changes: per-frame cameras), into `metrics`; returns the frames without a found
// hand (counted with their error). Throws Error when the pipeline cannot be initialised.
class SynthGenerator;
int evaluate_synthetic(const PoseModelView& view, const SynthGenerator& gen, int frames,
                       PoseMetrics& metrics);

// --- minimal SVG charts (host only) ---------------------------------------------------------
struct Series {
  std::string label;
  std::vector<double> x, y;
};
// A line chart of one or more series with axes, ticks, labels and a legend.
std::string svg_line_chart(const std::string& title, const std::string& xlabel,
                           const std::string& ylabel, const std::vector<Series>& series);
// A bar chart (one bar per category).
std::string svg_bar_chart(const std::string& title, const std::string& ylabel,
                          const std::vector<std::string>& categories,
                          const std::vector<double>& values);
void write_text_file(const std::string& path, const std::string& text);

}  // namespace palmtree::train
