// The trained pose model on the host: every stage's forest, the palm template and the
// settings the runtime pipeline needs (runtime/include/palmtree/pipeline.h), with a binary
// file format (.ptpm) and the training of all stages (docs/pipeline.md).
#pragma once

#include <palmtree/model.h>
#include <palmtree/pipeline.h>
#include <palmtree/train/aligned.h>
#include <palmtree/train/forest_train.h>
#include <palmtree/train/frame.h>
#include <palmtree/train/normal_tree_train.h>

#include <array>
#include <cstdint>
#include <functional>
#include <memory>
#include <optional>
#include <string>
#include <vector>

namespace palmtree::train {

struct PoseModel {
  SplitFeatures feature = SplitFeatures::kNormal;
  NormalMethod normal_method = NormalMethod::kPca;
  PcaNormalParams pca{};
  SegmentParams segment{};
  FingerMode finger_mode = FingerMode::kProgressive;
  Forest wrist, mcp;
  std::array<Forest, 5> pip, dip, tip, finger;
  std::array<Eigen::Vector3f, 6> palm_template{};
  std::array<float, 5> finger_angle{};
  std::array<std::array<Eigen::Vector3f, 3>, 5> fallback{};
  float pip_lateral_limit = 0.45f;
  StageSettings wrist_s{256, 15.f, 0.f}, mcp_s{384, 15.f, 0.f}, pip_s{96, 10.f, 30.f},
      dip_s{64, 8.f, 22.f}, tip_s{64, 8.f, 22.f}, finger_s{128, 10.f, 45.f};
  std::array<Forest, 6> refine;      // palm refinement (PoseModelView::refine); all empty: none
  std::array<Forest, 5> tip_refine;  // fingertip refinement (PoseModelView::tip_refine); ditto
  StageSettings refine_s{96, 10.f, 30.f};
  // Scale normalisation (PoseModelView::scale_norm) and its hand-scale forest (1 joint).
  bool scale_norm = false;
  Forest scale;
  Forest hand_class;  // the learned hand localisation (PoseModelView::hand_class); empty: none
  float wrist_cut_mm = 0.f;  // the learned wrist cut (PoseModelView::wrist_cut_mm); 0: none
  // Gestures (PoseModelView::gesture, gesture_template); empty forest: none.
  Forest gesture;
  GestureTemplates gesture_template = zero_gesture_templates();
  StageSettings gesture_s{128, 10.f, 160.f};
  std::vector<std::uint8_t> normal_tree;  // .ptn image when normal_method == kTree
  std::string info;                       // training summary (JSON text)

  // File format .ptpm, little-endian: char[4] "PTPM", u32 version, u64 total length,
  // u32 CRC-32C of everything after this header (bytes 20..end), then the fields in the order
  // of serialize() (docs/pipeline.md). load() checks length, checksum, every count and the
  // forests (ForestView::validate) and throws Error naming the file and the field.
  std::vector<std::uint8_t> serialize() const;
  static PoseModel deserialize(const std::uint8_t* data, std::size_t size, const std::string& name);
  void save(const std::string& path) const;
  static PoseModel load(const std::string& path);
  std::size_t total_nodes() const;
  // A runtime view of this model (valid while the model lives and is not modified).
  PoseModelView view() const;
};

// A model ready for the runtime: owns the PoseModel, the normal tree (if any) and the view.
class LoadedPoseModel {
 public:
  explicit LoadedPoseModel(PoseModel m);
  explicit LoadedPoseModel(const std::string& path) : LoadedPoseModel(PoseModel::load(path)) {}
  LoadedPoseModel(const LoadedPoseModel&) = delete;
  LoadedPoseModel& operator=(const LoadedPoseModel&) = delete;
  const PoseModelView& view() const { return view_; }
  const PoseModel& model() const { return model_; }

 private:
  PoseModel model_;
  std::unique_ptr<NormalTreeHandle> tree_;
  PoseModelView view_;
};

// A pose model file for the host tools: a runtime .ptm (verified by palmtree::Model and used in
// place, as on the device) or a training-side .ptpm (LoadedPoseModel), by the file's extension.
// Throws Error naming the file and the reason.
class PoseModelFile {
 public:
  explicit PoseModelFile(const std::string& path);
  PoseModelFile(const PoseModelFile&) = delete;
  PoseModelFile& operator=(const PoseModelFile&) = delete;
  const PoseModelView& view() const { return model_ ? model_->view() : ptpm_->view(); }
  const std::string& path() const { return path_; }
  // The loaded form: exactly one is not null.
  const Model* runtime_model() const { return model_.get(); }
  const LoadedPoseModel* training_model() const { return ptpm_.get(); }

 private:
  std::string path_;
  AlignedVector<std::uint8_t> bytes_;
  std::unique_ptr<Model> model_;
  std::unique_ptr<LoadedPoseModel> ptpm_;
};

// ---- training --------------------------------------------------------------------------------
struct PoseTrainConfig {
  SplitFeatures feature = SplitFeatures::kNormal;
  NormalMethod normal_method = NormalMethod::kPca;
  std::string normal_tree_path;  // .ptn used when normal_method == kTree
  FingerMode finger_mode = FingerMode::kProgressive;
  ForestTrainParams forest{};  // trees, depth, ... shared by every stage
  int wrist_samples = 48;      // sampled input points per frame and stage
  int mcp_samples = 64;
  int finger_samples = 24;
  // Palm refinement (PoseModelView::refine): six more forests after the palm fit, trained on
  // the fitted palms of the training frames, finger_samples points per frame each.
  bool refine_palm = true;
  // Fingertip refinement (PoseModelView::tip_refine): five more forests after the fingers,
  // trained on the TIP estimates of the training frames, finger_samples points per frame each.
  // Off by default: on 5k frames it gained 0.1 mm for 5 more forests (docs/pipeline.md).
  bool refine_tips = false;
  // Scale normalisation (PoseModelView::scale_norm): a hand-scale forest first, regressing the
  // palm scale of the ground truth (the template fitted to it) from silhouette points; the
  // wrist and MCP samples then in units of its estimate, the later stages' in units of their
  // palm fit's scale, as the runtime runs them (docs/pipeline.md).
  bool scale_norm = false;
  // Learned hand localisation (PoseModelView::hand_class): a hand / not-hand pixel forest on
  // depth differences, trained first on class_samples pixels per frame of the segmentation's
  // untrimmed blob (labelled by the frames' part labels, so the frames need them); the pose
  // stages then train on the masks it chooses, as the runtime's. Frames without part labels
  // (real datasets) are skipped by it.
  bool hand_class = false;
  int class_samples = 32;
  // The forearm trim's length (SegmentParams::hand_length, mm) and, with hand_class, the learned
  // wrist cut (PoseModelView::wrist_cut_mm; 0: none).
  float trim_length = SegmentParams{}.hand_length;
  float wrist_cut_mm = 0.f;
  // The runtime's depth repair (PoseModelView::depth_repair, a runtime setting) on every
  // training frame before segmentation, as PosePipeline and Estimator run it (true), or the
  // frames as given (false: a model for callers that turn the repair off).
  bool depth_repair = true;
  int threads = 2;
  std::uint64_t seed = 1;
  std::string work_dir;  // per-stage checkpoints; empty: none
  bool resume = false;   // stages with a checkpoint in work_dir are loaded, not trained
  // Data-parallel training (docs/training.md): every rank of the group calls
  // train_pose_model with the same config and frame source, trains on its shard (frame i on
  // rank i mod size) and returns the same model. Null: one rank.
  Comm* comm = nullptr;
  // Parent joints as the runtime sees them: each stage is trained on the previous stages' own
  // estimates on the training frames (true), or on ground truth (false; only for tests).
  bool use_estimated_parents = true;
};

// Frames to train on: frame(i) for i in [0, count). Called from several threads.
struct FrameSource {
  std::size_t count = 0;
  std::function<Frame(std::size_t)> frame;
};

using TrainLog = std::function<void(const std::string&)>;
// (stage name, done, total) for a progress bar.
using TrainProgress = std::function<void(const std::string&, std::size_t, std::size_t)>;

PoseModel train_pose_model(const PoseTrainConfig& cfg, const FrameSource& frames,
                           const TrainLog& log = {}, const TrainProgress& progress = {});

// ---- gestures (paper section 6: the pose-classification variant) ------------------------------
struct GestureTrainConfig {
  ForestTrainParams forest{};  // trees, depth, ...; forest.seed and num_threads are set from below
  // The split features (the model's when not set).
  std::optional<SplitFeatures> feature;
  int samples = 64;  // hand points sampled per frame (within gesture_s.radius_mm of the palm)
  int threads = 2;
  std::uint64_t seed = 1;
  Comm* comm = nullptr;  // data parallel as PoseTrainConfig::comm; null: one rank
};
struct GestureTrainStats {
  std::size_t frames = 0;    // frames seen
  std::size_t labelled = 0;  // with a gesture label and joints
  std::size_t used = 0;      // of those, segmented: the forest's frames
  std::size_t samples = 0;   // its training points
  std::size_t nodes = 0;     // its nodes
  double seconds = 0;
};
// Trains m's gesture forest (PoseModelView::gesture) and its templates from the frames with a
// gesture label (Frame::gesture) and joints, replacing any it had. Each frame goes through m's
// own preprocessing, hand scale, wrist, MCP, palm fit and refinement, as the runtime runs them
// (the first wrist hypothesis; WristRetry's second chain is not tried), and the points near the
// palm are the forest's samples in that palm's frame and scale. The templates are the mean of
// each gesture's ground-truth finger joints in the frame of the palm template fitted to its
// ground truth. Usable on a model with any finger mode (kClassify: its only finger stage).
// Throws Error when no frame is usable or a gesture has no frame. Records itself in m.info.
GestureTrainStats train_gestures(PoseModel& m, const GestureTrainConfig& cfg,
                                 const FrameSource& frames, const TrainLog& log = {},
                                 const TrainProgress& progress = {});

}  // namespace palmtree::train
