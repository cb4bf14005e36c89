// A family of depth-sensor models applied as post-processing to an exactly rendered frame
// (SynthConfig::sensor_family, docs/renderer.md). Each frame of the family draws one member.
// Every member keeps label != kNone <=> depth > 0: a pixel that loses its depth loses its label
// and normal; pixels that gain a depth off the hand (flying pixels) get part::kClutter and no
// normal.
#pragma once

#include <palmtree/train/frame.h>
#include <palmtree/train/hand_model.h>

#include <cstdint>
#include <string_view>

namespace palmtree::train {

enum class SensorKind : int {
  kGaussian,         // Gaussian depth noise, sd 0.05-2 mm at 500 mm, growing with z^2
  kKinectV1,         // depth quantised in disparity: step z^2 / disparity_const
  kToF,              // flying pixels at depth edges, 1-px silhouette erosion
  kStructuredLight,  // projector shadows: pixels beside near edges, on one side, missing
  kHoles,            // small blobs of missing pixels
  kSmoothing,        // RealSense-like edge-preserving blur of the depth
};
inline constexpr int kNumSensorKinds = 6;
std::string_view sensor_kind_name(SensorKind k);  // "gaussian", "kinect1", "tof", ...

struct SensorFamilyModel {
  SensorKind kind = SensorKind::kGaussian;
  // All members: Gaussian noise sd(z) = sigma * (0.5 + 0.5 (z / 500 mm)^2) mm first (kKinectV1:
  // none, its noise is in disparity), and the grazing-angle losses of SensorModel (c = |n . ray|
  // / |ray| below grazing_lo always, linearly less likely up to grazing_hi; 0 0 = none).
  float sigma = 0.3f;
  float grazing_lo = 0.07f, grazing_hi = 0.20f;
  // kKinectV1: disparity d = disparity_const / z, d + N(0, disparity_sd) rounded to an integer,
  // z = disparity_const / d. The depth step is z^2 / disparity_const: 0.71 mm at 500 mm, 1.82 mm
  // at 800 mm (disparity_const = 1 / 2.85e-6 mm^-1).
  float disparity_const = 1.0f / 2.85e-6f;
  float disparity_sd = 0.1f;
  // kToF: an edge pixel has a 4-neighbour farther by more than edge_jump mm (or empty). It
  // becomes a flying pixel (depth between its own and the far side's, label kClutter) with
  // probability fly_prob, else with `erode` it is dropped (1-px erosion of the silhouette).
  // Empty pixels beside an edge fly too, with probability fly_prob / 2.
  float edge_jump = 25.0f;
  float fly_prob = 0.4f;
  bool erode = true;
  // kStructuredLight: projector at +x baseline mm from the camera: behind a near edge the
  // surface farther away is not lit over f baseline (1/z_near - 1/z_far) pixels to the right
  // (capped at 24 px): those pixels are missing.
  float baseline = 75.0f;
  // kHoles: this many blobs of radius up to hole_radius px (each pixel of the disc missing with
  // probability 0.8), half of them centred on the hand.
  int holes = 8;
  float hole_radius = 3.5f;
  // kSmoothing: (2 smooth_radius + 1)^2 window, neighbours within smooth_range mm averaged with
  // Gaussian spatial weights (sd smooth_radius / 1.5 px); then quantised to `quantum` (0: none).
  int smooth_radius = 2;
  float smooth_range = 6.0f;
  float quantum = 0.0f;
};

// One member of the family with its parameters (uniform kind). forced_kind 0..5 (a SensorKind)
// takes that member instead of the drawn one, with the same draws from rng otherwise: the frame
// is the same but for its sensor.
SensorFamilyModel sample_sensor_family(Rng& rng, int forced_kind = -1);
// The kind named by sensor_kind_name, or -1.
int sensor_kind_from_name(std::string_view name);

// Applies the model to a frame rendered without noise (normals needed for the grazing losses).
// Deterministic in seed.
void apply_sensor_family(Frame& frame, const SensorFamilyModel& model, std::uint64_t seed);

}  // namespace palmtree::train
