// The hierarchical FCRF pipeline (paper sections 4-5): segment -> normals -> wrist -> mcp ->
// palm -> pip -> dip -> tip. See docs/pipeline.md.
//
// Every stage is a free function over a list of hand points (3D point, normal, pixel), so the
// trainer (train/pose_train.cpp) runs exactly the code the device runs, on the same inputs.
// PosePipeline strings them together with buffers sized once at init(); estimate() never
// allocates.
#pragma once

#include <palmtree/arena.h>
#include <palmtree/depth_repair.h>
#include <palmtree/features.h>
#include <palmtree/forest.h>
#include <palmtree/frames.h>
#include <palmtree/meanshift.h>
#include <palmtree/normal_tree.h>
#include <palmtree/normals.h>
#include <palmtree/segment.h>
#include <palmtree/types.h>

#include <Eigen/Core>
#include <array>
#include <cstdint>

namespace palmtree {

enum class NormalMethod : std::uint8_t { kPca = 0, kTree = 1 };
// progressive: PIP, DIP, TIP each by its own forest in its own frame (paper 5.3-5.4);
// whole: one forest per finger regresses PIP, DIP and TIP together given the palm pose
// (the paper's MSRA variant); classify: no finger forests: the gesture forest classifies the
// normalised hand among the 17 MSRA gestures and the fingers are that gesture's template pose
// moved to the palm (paper section 6's pose-classification variant; needs
// PoseModelView::gesture).
enum class FingerMode : std::uint8_t { kProgressive = 0, kWhole = 1, kClassify = 2 };

// The gesture forest's vote for its class (x, in the classes' joints; see
// PoseModelView::gesture).
inline constexpr float kGestureUnit = 100.f;
// Per gesture, the 15 finger joints of its template (PoseModelView::gesture_template).
using GestureTemplates = std::array<std::array<Eigen::Vector3f, 15>, kNumGestures>;
// Eigen vectors are not zeroed by value-initialisation: the defined start of the templates.
inline GestureTemplates zero_gesture_templates() {
  GestureTemplates t;
  for (auto& g : t)
    for (auto& v : g) v.setZero();
  return t;
}

struct StageSettings {
  int max_points = 256;       // input budget: points are sub-sampled to at most this many
  float bandwidth_mm = 15.f;  // mean-shift bandwidth (Gaussian sigma) of the votes
  float radius_mm = 0.f;      // input points within this distance of the parent joint (0: all)
};

// A hand point: camera-frame position, unit normal toward the camera (silhouette points carry
// their in-plane silhouette normal), pixel index, silhouette flag.
struct HandPoint {
  Eigen::Vector3f p;
  Eigen::Vector3f n;
  std::int32_t pixel;
  std::uint8_t edge;
};

// A second wrist hypothesis (a runtime setting: not stored in the model file; an application
// may change it on the view before init). The wrist stage's votes are often bimodal: the wrist,
// and a mode on the thumb's side of the palm that turns the whole hand in the image plane when
// it wins. When the pose built from the wrist stage's mode has a mean confidence (over the 21
// joints) below `retry_below`, the MCP, palm and finger stages run again from the strongest mode
// of the wrist votes farther than `separation` wrist bandwidths from the first mode, and that
// pose is reported when its mean confidence is higher by more than `margin`. A frame then costs
// up to about twice its stages after the wrist; `enabled = false` bounds it to one chain.
struct WristRetry {
  bool enabled = true;
  float retry_below = 0.5f;
  // Since 24 Dec 2026 0.05 (0.02 before), with the palm refinement's second pass. On the
  // tuning seeds (cross 777 / 778, random 777, cross + clutter 777, default 777) margins of
  // 0.02, 0.03 and 0.05 tie (65.20, 65.18 and 65.41 mm summed); at 0.02 and 0.03 the HANDS2017
  // real frame, as read and with its principal point 20 px to the right, took a second chain
  // whose palm lies on the fingers (by 0.022 and 0.036). The real frame chose within the tie.
  float margin = 0.05f;
  float separation = 3.f;
  // The second chain stops after the palm (its fingers not run, the first pose kept) when its
  // palm's mean confidence (the wrist and the five MCPs) is below the first chain's by more
  // than this. Since 25 Dec 2026: on 1,500 tuning frames (cross 777-779, random 777, cross +
  // clutter 777) 395 second chains ran, 49 won; 137 palms were 0.1 below, none of them won
  // (0.05: 203, one won). A negative value: always to the end, as before.
  float palm_stop = 0.1f;
  bool wants(float first_confidence) const { return enabled && first_confidence < retry_below; }
  bool prefers(float first_confidence, float second_confidence) const {
    return second_confidence > first_confidence + margin;
  }
};

// The palm's direction check (a runtime setting, not in the model file; needs the learned hand
// localisation): a palm whose MCPs point from the wrist along the forearm, the hand read
// backwards, leaves the hand's pixels behind the wrist. The hand classifier scores the pose's
// MCPs and PIPs, and the same points mirrored through the wrist (each in hand_class_frame of
// its side's direction); when the mirrored points read as more hand by more than try_margin,
// the stages after the wrist run again with the MCP stage's points on the mirrored side only,
// and that pose is kept when its own MCPs and PIPs read as more hand by keep_margin and its
// mean joint confidence is higher.
struct PalmFlip {
  bool enabled = true;
  float try_margin = 0.1f;
  float keep_margin = 0.1f;
};

// The free-space check of the finger stages: a depth camera sees through empty space, so a
// bone that would lie in front of the observed surface, where the camera sees farther, is wrong
// (the true joints of the training sets never are; about a third of the fingers whose tip is
// off by more than 40 mm are). After each PIP, DIP and TIP stage (progressive fingers), when the
// bone from the parent joint to the estimate crosses free space, the estimate becomes the
// mean-shift mode of that stage's votes whose own bones do not; it is kept when no vote is
// clear, or when that mode is no better. A runtime setting, not in the model file.
struct FingerCheck {
  bool enabled = true;
  // A bone point is in free space when the nearest observed depth around its pixel (the pixel
  // and four more, radius_mm away on the image axes, about a finger's half-width; missing depth
  // off the hand counts as nothing there) lies beyond it by more than tolerance_mm.
  float tolerance_mm = 15.f;
  float radius_mm = 12.f;
  float cap_mm = 60.f;       // a point's excess is clipped here before the sum
  int samples_per_bone = 4;  // points along each bone, its parent end excluded

  // The second PIP hypothesis (also under `enabled`): when the PIP votes have a second mode
  // (second_mode) farther than second_separation_mm from the first, with at least
  // second_min_support of the votes' weight, the finger's DIP and TIP stages run from it too,
  // and its chain replaces the first when it explains more of the hand (finger_explained) by
  // second_margin.
  bool second_pip = true;
  float second_separation_mm = 15.f;
  float second_min_support = 0.08f;  // 0.10 until 18 Dec 2026 (session 17, the direction model)
  float second_margin = 0.04f;       // in finger_explained's units: a fraction of the hand
  float explain_radius_mm = 12.f;    // a hand point within this of a bone is explained by it
  float violation_weight = 1e-4f;    // per mm of free_space_violation, subtracted
  int explain_points = 1024;         // hand points finger_explained samples, at most
};

// What the finger check changed in a pose: joints that keep_in_view moved, and fingers whose
// second PIP hypothesis won (its three joints replaced).
struct FingerTally {
  int moved = 0;
  int switched = 0;
};

// The learned hand localisation's use (a runtime setting, not in the model file; see
// PoseModelView::hand_class). FramePrep's hand score is the mean hand probability of up to
// `points` mask pixels on an even stride. When the segmentation trimmed a forearm and the kept
// end scores below flip_below, the blob's other end is segmented and scored too, and kept when
// it scores higher by more than flip_margin; when the kept one scores below no_hand_below the
// frame has no hand.
inline constexpr int kWristCutPoints = 256;
inline constexpr float kWristCutMinMm = 60.f;   // the wrist is never nearer the fingertip end
inline constexpr float kWristCutMinGain = 4.f;  // pixels' worth of "not hand" past the cut
struct HandCheck {
  bool enabled = true;
  float flip_below = 0.5f;
  float flip_margin = 0.0f;
  float no_hand_below = 0.2f;
  int points = 128;
};
// The gesture from both the forest and the estimated fingers (a runtime setting, not in the
// model file; see fuse_gesture): with progressive or whole fingers, each gesture's score is
// the log of the forest's probability (at least 1e-4) less the mean distance of the 15 finger
// joints from its template (in the palm's frame and units of its scale, so in mm of the palm
// template's hand) over tau_mm; the probabilities are the scores' softmax. On the randomised
// family's tuning set (seed 7000, not reported) it took the accuracy from 75 to 86 %.
struct GestureFusion {
  bool enabled = true;
  float tau_mm = 12.f;
};
inline constexpr float kHandClassUnit = 100.f;  // hand_class's vote for a hand pixel (x, mm)
// The hand classifier's frame for a blob whose main axis points `axis` (camera frame, toward
// the candidate hand end): the rotation about the camera's z axis that turns the image's up
// (-y) onto the axis' image direction, so that the classifier sees every candidate end
// upright (in-plane rotations of the hand do not change its scores); the identity when the
// axis points along the view (its image direction shorter than 0.2).
Eigen::Matrix3f hand_class_frame(const Eigen::Vector3f& axis);

struct FlatForestView;  // flat_forest.h: the flattened runtime layout of a .ptm model

// A stage's forest: the training-side layout (ForestView: the trainer's forests and .ptpm
// files) or the flattened runtime layout (FlatForestView: codegen's .ptm files and generated
// arrays). `flat` wins when set.
struct StageForest {
  ForestView tree{};
  const FlatForestView* flat = nullptr;

  StageForest() = default;
  StageForest(const ForestView& t) : tree(t) {}  // NOLINT(google-explicit-constructor)
  explicit StageForest(const FlatForestView* f) : flat(f) {}

  std::uint32_t num_trees() const;
  std::uint32_t num_joints() const;
  bool empty() const { return flat == nullptr && tree.nodes == nullptr; }
  // Every split node of its trees is of this kind (true for an empty forest).
  bool only_kind(FeatureKind kind) const;
  // Set, validating, with `joints` joints and at least one tree.
  bool validate(std::uint32_t joints) const;
};

// Non-owning view of a trained pose model (the forests of every stage and the palm template).
struct PoseModelView {
  SplitFeatures feature = SplitFeatures::kNormal;
  NormalMethod normal_method = NormalMethod::kPca;
  PcaNormalParams pca{};
  // The .ptn image of the normal tree when normal_method == kTree (4-byte aligned; each
  // FramePrep loads its own NormalTree over it, so pipelines never share scratch).
  const std::uint8_t* normal_tree = nullptr;
  std::size_t normal_tree_bytes = 0;
  SegmentParams segment{};
  FingerMode finger_mode = FingerMode::kProgressive;

  StageForest wrist;                         // 1 joint
  StageForest mcp;                           // 5 joints (index, middle, ring, little, thumb)
  std::array<StageForest, 5> pip, dip, tip;  // progressive: 1 joint each
  std::array<StageForest, 5> finger;         // whole: 3 joints each (PIP, DIP, TIP)

  // Palm template: wrist then the 5 MCPs in palm-frame coordinates (wrist at the origin,
  // +y toward the middle MCP, +z out of the palm), mm.
  std::array<Eigen::Vector3f, 6> palm_template{};
  // Per finger, the in-plane angle of the PIP frame (frames.h pip_frame / finger_angle).
  std::array<float, 5> finger_angle{};
  // Per finger and level (PIP, DIP, TIP), the mean offset from the parent joint in that
  // stage's frame: the estimate when a stage has no input point near its parent.
  std::array<std::array<Eigen::Vector3f, 3>, 5> fallback{};
  // Lateral limit of a PIP about its MCP in the finger's frame: |x| <= limit * |(y, z)|
  // (paper 5.3: the offsets are kept along the finger's direction).
  float pip_lateral_limit = 0.45f;

  StageSettings wrist_s{256, 15.f, 0.f}, mcp_s{384, 15.f, 0.f}, pip_s{96, 10.f, 30.f},
      dip_s{64, 8.f, 22.f}, tip_s{64, 8.f, 22.f}, finger_s{128, 10.f, 45.f};

  // Palm refinement (optional: all six empty, as in models trained before 14 Dec 2026, skips
  // it). After the template fit, the wrist and each MCP are regressed again from the points
  // near their fitted positions, in the palm frame (the wrist) or the palm frame turned to the
  // finger (finger k's MCP), and the template is fitted again to the refined joints.
  // refine[0]: the wrist, refine[1 + k]: finger k's MCP; 1 joint each.
  std::array<StageForest, 6> refine;
  // Fingertip refinement (optional: all five empty, as in models trained before 17 Dec 2026,
  // skips it). After a finger's TIP estimate (either finger mode), the TIP is regressed again
  // from the points near it, in the frame of eq. (12) along the estimated DIP -> TIP direction
  // (tip_refine_input). tip_refine[k]: finger k's TIP; 1 joint each. Both refinements use
  // refine_s.
  std::array<StageForest, 5> tip_refine;
  StageSettings refine_s{96, 10.f, 30.f};
  // Scale normalisation (added 23 Dec 2026; false in older files): every stage works in units
  // of the hand's scale (FeatureContext::scale), the ratio of the hand's palm to the palm
  // template's. The wrist and MCP stages run at hand_scale()'s estimate, the refinement and the
  // fingers at their palm fit's scale; training normalises every stage's samples by the same
  // estimates on its frames, as the runtime sees them (the hand-scale forest itself learns the
  // ground truth's palm scale).
  bool scale_norm = false;
  StageForest scale;  // the hand-scale forest (hand_scale), 1 joint; required by scale_norm
  // Learned hand localisation (optional, added 23 Dec 2026): a per-pixel hand / not-hand
  // forest on depth differences (Shotton et al.) in hand_class_frame of the blob's axis, 1 joint
  // whose vote's x is kHandClassUnit for a hand pixel and 0 for any other (forearm, sleeve, body,
  // table, wall): a leaf's weight is the share of its class. FramePrep scores the segmented hand
  // with it, keeps the blob's other end when that scores better, and reports no hand when neither
  // does (HandCheck).
  StageForest hand_class;
  bool has_hand_class() const { return !hand_class.empty(); }
  // The learned wrist cut (optional, added 24 Dec 2026; 0, off, in older files). With
  // hand_class, after the hand check: FramePrep scores up to kWristCutPoints of the mask's
  // pixels with the hand classifier, orders them by their distance from the fingertip end along
  // the blob's axis, takes the wrist where the hand gives way to the arm (the distance that best
  // splits them into hand before and not hand past it: the largest sum of p - 0.5 over the
  // pixels before it, at least kWristCutMinMm from the end and kWristCutMinGain pixels' worth
  // above no cut), and drops the mask's pixels more than wrist_cut_mm past it. The forearm trim
  // (SegmentParams::hand_length) is then only a bound: one length does not fit hands of 140 and
  // 235 mm.
  float wrist_cut_mm = 0.f;
  // Gestures (optional, added 23 Dec 2026): a classification forest over the hand's points in
  // the palm frame at the palm fit's scale (palm_context), kNumGestures joints, one per gesture
  // class, each of whose votes has x kGestureUnit for a point of that class and 0 for any other
  // (as hand_class): a leaf's weight is the share of the class of its mode.
  // classify_gesture sums a point's class shares over the trees and points. gesture_template:
  // per gesture, the 15 finger joints (PIP, DIP, TIP of the five fingers, finger-major) in the
  // palm frame of the ground truth's fitted palm, in units of its scale (the mean over the
  // training frames of that gesture): FingerMode::kClassify's fingers.
  StageForest gesture;
  GestureTemplates gesture_template = zero_gesture_templates();
  StageSettings gesture_s{128, 10.f, 160.f};  // points, (unused), radius about the palm centre
  bool has_gesture() const { return !gesture.empty(); }
  GestureFusion gesture_fusion{};  // runtime setting (see GestureFusion), not in the model file
  HandCheck hand_check{};          // runtime setting (see HandCheck), not read from the model file
  WristRetry wrist_retry{};        // runtime setting (see WristRetry), not read from the model file
  PalmFlip palm_flip{};            // runtime setting (see PalmFlip), not read from the model file
  FingerCheck finger_check{};  // runtime setting (see FingerCheck), not read from the model file
  // Runtime setting (depth_repair.h), not read from the model file: flying pixels and projector
  // shadows undone on a copy of the frame before segmentation (PosePipeline, Estimator, the
  // trainers).
  DepthRepair depth_repair{};
  // Passes of the palm refinement (a runtime setting, not in the model file; 1-4). Each pass
  // after the first runs the six refine forests again from the palm the last one fitted, in the
  // context of its scale. Measured on the tuning seeds with the bundled model (24 Dec 2026), a
  // second pass took the cross-model error from 14.86 / 13.80 mm to 13.33 / 12.85; a third
  // gained nothing. Training fits the finger stages' palms with the same passes.
  int refine_passes = 2;
  static constexpr int kMaxRefinePasses = 4;
  // The MCP stage's mean-shift bandwidth is mcp_s.bandwidth_mm times this (a runtime setting,
  // not in the model file; 0.5-4, default 1). 1.5 won on the tuning seeds and then split the
  // report sets (docs/pipeline.md, "The MCP stage's bandwidth"), so the default stays 1; a
  // diagnostic (eval --mcp-bandwidth). Training's palms use it too (mcp_run_settings).
  float mcp_bandwidth_factor = 1.f;
  static constexpr float kMinMcpBandwidthFactor = 0.5f, kMaxMcpBandwidthFactor = 4.f;
  // mcp_s with the bandwidth the MCP stage runs with (the factor clamped to its range).
  StageSettings mcp_run_settings() const;
  bool has_refine() const { return !refine[0].empty(); }
  bool has_tip_refine() const { return !tip_refine[0].empty(); }

  bool validate() const;            // every forest it needs validates and has the right joint count
  std::uint32_t max_trees() const;  // the most trees of any stage's forest
  int max_points() const;           // the largest input budget of any stage (>= 1)
};

// ---- stage building blocks (shared by runtime and training) ---------------------------------

// Deterministic sub-sampling: indices (into pts) of at most `budget` points, evenly strided,
// optionally restricted to edge / non-edge points and to a ball around `centre`.
// rows (optional): the full-image context the points were back-projected in (FramePrep's: its
// K and width; the points in raster order, HandPoint::p = K.backproject(u, v, z)). With it, a
// ball is searched only over the points of the image rows it can reach (found by bisection on
// the pixel index), and an unfiltered whole-list choice is computed without a pass: the same
// indices as without it, at a fraction of the cost.
enum class PointFilter : std::uint8_t { kAll, kEdge, kInterior };
// half (optional): only points p with half.head<3>() . p + half.w() <= 0.
// scratch (optional, scratch_cap ints): the eligible points' indices are kept there as they are
// counted, and the choice is read from them instead of a second pass over the points (when they
// fit; the same indices either way).
int select_points(const HandPoint* pts, int n, PointFilter filter, const Eigen::Vector3f& centre,
                  float radius, int budget, int* out, const FeatureContext* rows = nullptr,
                  const Eigen::Vector4f* half = nullptr, int* scratch = nullptr,
                  int scratch_cap = 0);

// Per-thread scratch for running stages: vote storage for up to `joints` x `capacity` votes
// and an index list. Sized once.
struct StageScratch {
  Buffer<Vote> votes;
  Buffer<VoteBuffer> buffers;
  Buffer<int> indices;
  Buffer<Eigen::Vector3f> p;  // the selected points and their frames (max_points each)
  Buffer<Eigen::Matrix3f> R;
  Buffer<float> values;  // max_points: hand_scale's per-point scales
  Buffer<int> eligible;  // kEligibleScratch: select_points' scratch
  static constexpr int kEligibleScratch = 2048;
  void reserve(int joints, int capacity, int max_points);
  // select_points with this scratch's index list (out) and eligible-point scratch.
  int select(const HandPoint* pts, int n, PointFilter filter, const Eigen::Vector3f& centre,
             float radius, int budget, const FeatureContext* rows,
             const Eigen::Vector4f* half = nullptr) {
    return select_points(pts, n, filter, centre, radius, budget, indices.data(), rows, half,
                         eligible.data(), static_cast<int>(eligible.size()));
  }
};

// Scale normalisation (FeatureContext::scale): a point in units of the hand's scale, the
// points p[0..n) in place (nothing when scale is 1), and the votes of `joints` buffers back to
// millimetres. The trainer normalises its samples with the same scaled_point.
inline Eigen::Vector3f scaled_point(const Eigen::Vector3f& p, float scale) {
  return p * (1.f / scale);
}
void scale_points(Eigen::Vector3f* p, int n, float scale);
void unscale_votes(VoteBuffer* buffers, std::uint32_t joints, float scale);

// The votes of n points (p[i], frame R[i * r_stride]; r_stride 0: one shared frame) into
// buffers (one per joint of f): flat forests go through add_votes_batch (lock-step, SIMD over
// ctx.texels when set), training-side ones one point at a time; the same votes, in the same
// order, either way.
void cast_votes(const StageForest& f, const FeatureContext& ctx, const Eigen::Vector3f* p,
                const Eigen::Matrix3f* R, int r_stride, int n, VoteBuffer* buffers);

struct JointEstimate {
  Eigen::Vector3f pos = Eigen::Vector3f::Zero();
  float confidence = 0.f;
  bool valid = false;
};

// The frame of a point for a stage. wrist: eq. (9) from the silhouette normal; mcp: eq. (10).
LocalFrame wrist_point_frame(const HandPoint& h);
LocalFrame mcp_point_frame(const HandPoint& h, const Eigen::Vector3f& wrist);
// The points pts[idx[i]], i in [lo, hi), that have a valid MCP frame, with their frames, into
// p[0..k) and R[0..k); returns k.
int mcp_frames(const HandPoint* pts, const int* idx, int lo, int hi, const Eigen::Vector3f& wrist,
               Eigen::Vector3f* p, Eigen::Matrix3f* R);

// Runs one forest over the selected points with per-point frames (frame_of(point) -> R) or one
// shared frame, and mean-shifts each joint's votes. out: forest.num_joints estimates.
// Returns the number of points used.
int run_wrist_stage(const StageForest& f, const FeatureContext& ctx, const HandPoint* pts, int n,
                    const StageSettings& s, StageScratch& scratch, JointEstimate* out);
// half (optional): the points select_points keeps with it (PalmFlip).
int run_mcp_stage(const StageForest& f, const FeatureContext& ctx, const HandPoint* pts, int n,
                  const Eigen::Vector3f& wrist, const StageSettings& s, StageScratch& scratch,
                  JointEstimate* out, const Eigen::Vector4f* half = nullptr);
// The hand probability of the point p: hand_class's votes in frame R (buf holds them; at
// least one per tree); -1 when none votes.
float hand_probability(const PoseModelView& m, const FeatureContext& ctx, const Eigen::Vector3f& p,
                       const Eigen::Matrix3f& R, VoteBuffer& buf);
// Points near `centre` (s.radius_mm), all with frame R.
int run_shared_frame_stage(const StageForest& f, const FeatureContext& ctx, const HandPoint* pts,
                           int n, const Eigen::Vector3f& centre, const Eigen::Matrix3f& R,
                           const StageSettings& s, StageScratch& scratch, JointEstimate* out);

// The alternative wrist of WristRetry: the weighted mean-shift mode (bandwidth s.bandwidth_mm)
// of the votes farther than separation * s.bandwidth_mm from `first`; its confidence is its
// support over the weight of all the votes. The far votes are moved to the front of `votes`
// (the order changes: call it after the wrist's own mean shift). Invalid when no vote is that
// far. Never allocates.
JointEstimate alternative_wrist(VoteBuffer& votes, const Eigen::Vector3f& first,
                                const StageSettings& s, float separation);
// The same for any stage: the mode (bandwidth_mm) of the votes farther than separation_mm from
// `first` (alternative_wrist is second_mode(votes, first, b, separation * b)). Invalid without
// running the mean shift when those votes weigh less than min_support of all of them (no mode
// of theirs could have that support).
JointEstimate second_mode(VoteBuffer& votes, const Eigen::Vector3f& first, float bandwidth_mm,
                          float separation_mm, float min_support = 0.f);

// FingerCheck's measure of the bone a -> b: the sum over its samples of the clipped depth beyond
// tolerance (0: the bone is consistent with the frame, visible or hidden). Reads ctx.depth
// (0 without it) and ctx.mask; points behind the camera or off the buffers are skipped.
float free_space_violation(const FeatureContext& ctx, const Eigen::Vector3f& a,
                           const Eigen::Vector3f& b, const FingerCheck& fc);

// FingerCheck's step, after a stage's mean shift: when the bone parent -> est crosses free space
// and fc.enabled, est becomes the mode (bandwidth s.bandwidth_mm) of the votes whose bones do
// not, with their support over the weight of all the votes as its confidence; est is kept when
// no vote is clear or that mode violates as much. Reorders `votes`. Never allocates. Returns
// whether est moved.
bool keep_in_view(const FeatureContext& ctx, const Eigen::Vector3f& parent, VoteBuffer& votes,
                  const StageSettings& s, const FingerCheck& fc, JointEstimate& est);

// The votes' mode nearest `seed`: a Gaussian mean shift (bandwidth_mm) climbing from the seed
// over every vote (the votes are not reordered). confidence: its support over the total weight.
// Invalid when no vote has a positive weight. For tracking (stream.h): the last wrist's mode.
JointEstimate mode_near(const VoteBuffer& votes, const Eigen::Vector3f& seed, float bandwidth_mm,
                        int max_iterations = 30);

// The mean of 21 joint confidences (PoseResult::mean_confidence, WristRetry's score).
float mean_confidence(const std::array<float, kNumJoints>& confidence);

// Palm: fits the template to the wrist and MCP estimates (weighted Umeyama with scale clamped
// to [0.8, 1.25]); replaces the MCPs by the fitted template and returns the palm frame.
struct PalmPose {
  LocalFrame frame;                                 // y: wrist -> middle MCP, z: palm normal
  std::array<Eigen::Vector3f, 5> mcp;               // fitted MCPs
  Eigen::Vector3f wrist = Eigen::Vector3f::Zero();  // fitted wrist
  float scale = 1.f;
  float rms = 0.f;
};
PalmPose fit_palm(const PoseModelView& m, const Eigen::Vector3f& wrist,
                  const JointEstimate* mcp /*5*/);
// The fit's scale bounds of a scale-normalised model (PoseModelView::scale_norm): hands of
// 0.7-1.4 times the template's size (about 130-260 mm); other models keep 0.8-1.25.
inline constexpr float kHandScaleMin = 0.7f, kHandScaleMax = 1.4f;

// The hand's scale for a scale-normalised model (1 without m.scale_norm): the hand-scale
// forest (m.scale) on up to kScalePoints silhouette points, each in its wrist frame (eq. 9),
// votes for kScaleUnit times the scale along its frame's x; the median of the points'
// weighted means, clamped to [kHandScaleMin, kHandScaleMax] (1 when no point votes). The
// wrist and MCP stages then run at it (FeatureContext::scale). Never allocates.
inline constexpr int kScalePoints = 128;
inline constexpr float kScaleUnit = 100.f;  // the forest's vote: (kScaleUnit * scale, 0, 0)
float hand_scale(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                 StageScratch& scratch);
// The context of the stages after the palm fit (the refinement and the fingers): ctx at the
// fit's scale for a scale-normalised model, ctx itself otherwise.
FeatureContext palm_context(const PoseModelView& m, const FeatureContext& ctx,
                            const PalmPose& palm);

// The gesture of a hand (PoseModelView::gesture): the class with the largest summed share over
// up to m.gesture_s.max_points hand points within m.gesture_s.radius_mm (times the palm's
// scale) of the palm's centre (the midpoint of the wrist and the middle MCP), each in the palm
// frame, and that sum over the sums of every class (its probability). Invalid (gesture -1)
// without the forest or when no point votes. `ctx` is the palm's context (palm_context).
// Never allocates.
struct GestureEstimate {
  int gesture = -1;
  float p = 0.f;
  std::array<float, kNumGestures> probs{};  // every class's probability (sum 1 when valid)
  bool valid() const { return gesture >= 0; }
};
GestureEstimate classify_gesture(const PoseModelView& m, const FeatureContext& ctx,
                                 const HandPoint* pts, int n, const PalmPose& palm,
                                 StageScratch& scratch);
// Applies m.gesture_fusion to g (a valid classify_gesture result) given the pose's joints and
// the palm they were estimated on; nothing when it is off, in FingerMode::kClassify (the
// fingers are the template) or for an invalid g.
void fuse_gesture(const PoseModelView& m, const PalmPose& palm, const Joints& joints,
                  GestureEstimate& g);

// FingerMode::kClassify's fingers: gesture g's template moved to the palm (palm.wrist + scale *
// frame * template); their confidences the gesture's probability. Gesture -1 (or a model
// without templates) gives the template of gesture "5", the open hand, with confidence 0.
void template_fingers(const PoseModelView& m, const PalmPose& palm, const GestureEstimate& g,
                      Joints& joints, float* confidence /*21*/);

// Palm refinement (PoseModelView::refine; call only when m.has_refine()): runs the six refine
// forests from `palm` (wrist near palm.wrist in the palm frame, MCP k near palm.mcp[k] in
// pip_frame of finger k), replaces `wrist` and `mcp` by the estimates that are valid (the others
// keep their values), and returns the template fitted to them; m.refine_passes times, each pass
// after the first from the last fit in its context (refine_context). `ctx` is the first pass's:
// palm_context of `palm`.
PalmPose refine_palm(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                     const PalmPose& palm, StageScratch& scratch, JointEstimate& wrist,
                     JointEstimate* mcp /*5*/);
// refine_palm in two parts, for callers that run the six forests on several threads (each with
// its own scratch): one forest (j = 0 the wrist, 1 + k finger k's MCP) into *out, then the
// valid estimates of all six into `wrist` and `mcp` and the template fitted to them.
// Where refinement forest j looks: the fitted joint it starts from and the shared frame of its
// points (the palm frame for the wrist, pip_frame of the finger for an MCP). Training samples
// its points the same way.
struct RefineInput {
  Eigen::Vector3f centre;
  Eigen::Matrix3f R;
};
RefineInput refine_input(const PoseModelView& m, const PalmPose& palm, int j);
void refine_palm_joint(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts,
                       int n, const PalmPose& palm, int j, StageScratch& scratch,
                       JointEstimate* out);
PalmPose refit_palm(const PoseModelView& m, const JointEstimate* refined /*6*/,
                    JointEstimate& wrist, JointEstimate* mcp /*5*/);
// The passes refine_palm runs (m.refine_passes clamped to [1, kMaxRefinePasses]) and pass p's
// context (p >= 1: palm_context of the palm pass p - 1 fitted; pass 0 uses the caller's).
int refine_passes(const PoseModelView& m);

// Where finger k's fingertip refinement looks (PoseModelView::tip_refine): the TIP estimate and
// the chain frame of eq. (12) along dip -> tip with the palm normal. Training samples its points
// the same way.
RefineInput tip_refine_input(const PalmPose& palm, const Eigen::Vector3f& dip,
                             const Eigen::Vector3f& tip);

// The second PIP hypothesis' score of finger chain mcp -> j[0] (PIP) -> j[1] (DIP) -> j[2]
// (TIP): the fraction of the hand points (an even sample of at most fc.explain_points of them)
// within fc.explain_radius_mm of one of its three bones and not of the palm (the segments from
// palm.wrist to each palm.mcp), less fc.violation_weight times the chain's free_space_violation.
// A finger that lies on the hand's points, and not in front of them, scores high.
// With `others` (a pose) the points within that radius of another finger's bones (finger k
// excluded: MCP -> PIP -> DIP -> TIP of the other four) do not count either.
float finger_explained(const FeatureContext& ctx, const HandPoint* pts, int n, const PalmPose& palm,
                       const Eigen::Vector3f& mcp, const Eigen::Vector3f* j /*3*/,
                       const FingerCheck& fc, const Joints* others = nullptr, int finger = -1);

// A finger's PIP, DIP and TIP with their confidences, and the joints keep_in_view moved there.
struct FingerChain {
  Eigen::Vector3f j[3];
  float c[3] = {0.f, 0.f, 0.f};
  int moved = 0;
};
// A finger's second PIP hypothesis, from run_finger: its chain, and the first chain's moves.
struct FingerAlternative {
  FingerChain chain;
  int first_moved = 0;
  bool valid = false;
};
// The second step of the finger stages, after every finger's run_finger with an alternative
// (sequential; its result does not depend on the threads that ran run_finger): in finger order,
// a finger's alternative replaces its chain when it explains more of the hand than the chain
// in joints by fc.second_margin, the palm's and the other fingers' points (as they stand in
// joints) left out of both scores; then the fingertip refinement of every finger. Adds to
// *tally the switches and the moves of the chains kept. prior (tracking, stream.h): the last
// frame's joints carried to this frame; each chain's score then loses second_margin per
// prior_mm of its joints' mean distance from them, so a finger keeps the hypothesis it had.
void resolve_fingers(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                     const PalmPose& palm, const FingerAlternative* alt /*5*/,
                     StageScratch& scratch, Joints& joints, float* confidence /*21*/,
                     float* stage_us /*pip, dip, tip*/, FingerTally* tally,
                     const Joints* prior = nullptr, float prior_mm = 20.f);

// The finger stages after the palm: fills joints (PIP, DIP, TIP of every finger) from the palm
// pose and the hand points. Uses m.finger_mode. Adds to *tally (when not null) what the finger
// check changed (FingerCheck).
void run_finger_stages(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts,
                       int n, const PalmPose& palm, StageScratch& scratch, Joints& joints,
                       float* confidence /*21*/, float* stage_us /*pip, dip, tip*/,
                       FingerTally* tally = nullptr, const Joints* prior = nullptr,
                       float prior_mm = 20.f);

// One finger k of run_finger_stages (fingers are independent given the palm: a caller may run
// them on different threads, each with its own scratch; the results do not depend on it).
// With `alt`, it writes the first chain, stores the second PIP hypothesis' chain in *alt and
// leaves the choice and the fingertip refinement to resolve_fingers (tally then counts nothing;
// run_finger_stages does both steps). Without it, no second hypothesis is tried.
void run_finger(const PoseModelView& m, const FeatureContext& ctx, const HandPoint* pts, int n,
                const PalmPose& palm, int finger, StageScratch& scratch, Joints& joints,
                float* confidence /*21*/, float* stage_us /*pip, dip, tip*/,
                FingerTally* tally = nullptr, FingerAlternative* alt = nullptr,
                const Joints* prior = nullptr, float prior_mm = 20.f);
// (prior, tracking: the last frame's joints carried to this one. With alt, the PIP votes' mode
// nearest the prior's PIP, when it is a distinct mode, is the finger's second hypothesis.)

// The palm-frame constraint of a PIP (see PoseModelView::pip_lateral_limit).
Eigen::Vector3f constrain_pip(const PoseModelView& m, int finger, const PalmPose& palm,
                              const Eigen::Vector3f& mcp, const Eigen::Vector3f& pip);

// ---- preprocessing: segmentation, normals, hand points ---------------------------------------
class FramePrep {
 public:
  bool init(int max_w, int max_h, const PoseModelView& m);
  // Segments (unless `mask` is given: then it is the hand mask), computes normals and the hand
  // point list. False when the frame is larger than init's or there is no hand. roi and
  // component: Segmenter::run's (tracking; the chosen blob's whole component).
  bool run(const DepthView& depth, const std::uint8_t* mask = nullptr,
           const SegmentRoi* roi = nullptr, std::uint8_t* component = nullptr,
           const std::uint8_t* exclude = nullptr);

  const std::uint8_t* mask() const { return mask_.data(); }
  // The frame's probe texels (features.h probe_texel), 4 floats a pixel {nx, ny, nz, d}: the
  // normals are written straight into them (no separate normal image), zero off the mask.
  const float* texels() const { return texels_.data(); }
  // The normals of the texels' first `pixels` pixels as 3 floats a pixel (for tests and
  // benchmarks that keep a frame's normals).
  void copy_normals(float* out, std::size_t pixels) const;
  // Hand points at most (a fifth of the largest frame's pixels): a hand with more pixels with
  // a normal is sampled on an even stride of them.
  int max_hand_points() const { return max_hand_points_; }
  const std::uint8_t* edges() const { return edge_.data(); }
  const HandPoint* points() const { return points_.data(); }
  int num_points() const { return num_points_; }
  const SegmentResult& segment() const { return seg_; }
  FeatureContext context(const DepthView& depth) const;
  float segment_us() const { return seg_us_; }
  float normals_us() const { return normals_us_; }
  // The learned hand localisation on the last frame (PoseModelView::hand_class): the kept
  // mask's hand score (-1 without the forest or HandCheck), whether the blob's other end was
  // kept, and whether the frame was refused as no hand.
  float hand_score() const { return hand_score_; }
  bool end_flipped() const { return end_flipped_; }
  bool no_hand() const { return no_hand_; }
  // The mean hand probability (hand_class) of up to `points` pixels of `mask` (the mask's
  // pixels in [u_min, u_max] x [v_min, v_max] of `seg`, on an even stride), in the frame
  // hand_class_frame(axis); -1 when none votes.
  float score_hand(const DepthView& depth, const std::uint8_t* mask, const SegmentResult& seg,
                   const Eigen::Vector3f& axis);
  // The last frame's learned wrist cut (PoseModelView::wrist_cut_mm): the wrist's distance from
  // the fingertip end along segment().axis (mm), -1 when no cut was made; and the wrist's
  // position along that axis (p . axis of the wrist's plane, mm).
  float wrist_depth_mm() const { return wrist_depth_mm_; }
  float wrist_plane_mm() const { return wrist_plane_mm_; }

 private:
  // The hand probability of the point p (hand_class's votes in frame R); -1 when none votes.
  float hand_probability(const FeatureContext& ctx, const Eigen::Vector3f& p,
                         const Eigen::Matrix3f& R);
  void cut_at_wrist(const DepthView& depth);

  const PoseModelView* m_ = nullptr;
  int max_w_ = 0, max_h_ = 0;
  Segmenter segmenter_;
  Buffer<std::uint8_t> seg_scratch_;
  PcaNormals pca_;
  NormalTree tree_;
  Buffer<std::uint8_t> mask_, edge_;
  Buffer<float> texels_;  // probe texels (features.h) with the normals: zero off the mask
  Buffer<HandPoint> points_;
  int max_hand_points_ = 0;
  // PCA: the rows of texels_ and edge_ the last frame wrote (the rest is zero), and its width.
  int dirty_v0_ = 0, dirty_v1_ = 0, dirty_u0_ = 0, dirty_u1_ = 0, dirty_w_ = 0;
  int num_points_ = 0;
  SegmentResult seg_{};
  float seg_us_ = 0, normals_us_ = 0;
  Buffer<std::uint8_t> alt_mask_;  // the other end's mask (with hand_class)
  Buffer<Vote> class_votes_;       // one point's hand_class votes
  Buffer<float> cut_s_, cut_p_;    // the wrist cut's scored pixels: position along the axis, p
  Buffer<int> cut_order_;          // and their order by distance from the fingertip end
  float wrist_depth_mm_ = -1.f, wrist_plane_mm_ = 0.f;
  float hand_score_ = -1.f;
  bool end_flipped_ = false, no_hand_ = false;
};

// ---- the whole pipeline ------------------------------------------------------------------------
struct PoseResult {
  bool found = false;  // a hand was segmented and every stage ran
  Joints joints{};
  std::array<float, kNumJoints> confidence{};
  std::array<float, kNumStages> stage_us{};  // wall time per stage, microseconds
  float total_us = 0;
  int hand_points = 0;
  // Chains of stages after the wrist that ran: 1, or 2 when WristRetry tried the alternative
  // wrist (the stage times then add both); wrist_alternative: the second chain's pose won;
  // wrist_stopped: the second chain stopped after its palm (WristRetry::palm_stop).
  int wrist_chains = 0;
  bool wrist_stopped = false;
  bool wrist_alternative = false;
  // The palm's direction check (PalmFlip): its second run ran; its pose was kept.
  bool palm_flip_tried = false, palm_flipped = false;
  // Finger joints of the reported pose that the free-space check moved (FingerCheck), 0-15, and
  // its fingers whose second PIP hypothesis won, 0-5.
  int finger_moves = 0;
  int finger_switches = 0;
  DepthRepairCount repaired{};  // what the depth repair changed (PoseModelView::depth_repair)
  // Scale normalisation (PoseModelView::scale_norm): hand_scale()'s estimate (1 without it).
  float hand_scale = 1.f;
  // The hand's gesture (PoseModelView::gesture; -1 and 0 without the forest): an index into
  // kGestureNames and its probability.
  int gesture = -1;
  float gesture_p = 0.f;
  std::array<float, kNumGestures> gesture_probs{};  // every class's (all 0 without a gesture)
  float mean_confidence() const;
};

class PosePipeline {
 public:
  // Sizes every buffer for frames up to max_w x max_h. False if the model does not validate.
  bool init(const PoseModelView& model, int max_w, int max_h);
  // Estimates the pose. mask: optional hand mask (skips segmentation). Never allocates.
  PoseResult estimate(const DepthView& depth, const std::uint8_t* mask = nullptr);
  // Diagnostic: the finger stages only, from a given wrist and MCPs (joints 0, 1, 5, 9, 13 and
  // 17 of `given`, e.g. the ground truth): the palm template is fitted to them as to the
  // stages' estimates (all weights 1) and the fingers follow. The wrist and MCP stages do not
  // run. Measures how much of the error is the fingers' own. Never allocates.
  PoseResult estimate_given_palm(const DepthView& depth, const Joints& given,
                                 const std::uint8_t* mask = nullptr);
  const FramePrep& prep() const { return prep_; }

 private:
  // Prepares the frame and runs the stages on it (detail::estimate_prepared, pose_chain.h: the
  // orchestration Estimator runs too).
  PoseResult run(const DepthView& depth, const std::uint8_t* mask, const Joints* given);
  const PoseModelView* m_ = nullptr;
  FramePrep prep_;
  StageScratch scratch_;
  Buffer<float> work_, rows_;  // the repaired copy of the frame (depth_repair) and its scratch
};

}  // namespace palmtree
