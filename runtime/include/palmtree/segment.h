// Hand segmentation: the nearest sizeable depth-continuous blob within a depth band, forearm
// trimmed along the blob's main axis.
//
// Algorithm (all in fixed scratch memory given at init, no heap per frame):
//  1. Connected components (4-connected) over pixels with depth in [min_depth, max_depth];
//     neighbours join when their depths differ by less than max_jump; a flying pixel (its depth
//     between its two neighbours' along a row or a column, more than flying_step from each)
//     joins nothing. A component is sizeable
//     when it has at least min_pixels pixels and a metric area (each pixel counting
//     z^2 / (fx fy) mm^2) of at least min_area; z_near is its nearest depth. The sizeable
//     component with the smallest z_near is the hand's surface. When none is sizeable, the
//     component with the largest area of those with min_pixels and at least
//     small_area_fraction x min_area is (a hand pointing at the camera). Without a tracking
//     region, the largest such small blob whose nearest depth lies more than front_margin in
//     front of the sizeable one's is taken instead (a hand close in front of a scene).
//  2. Depth band: its pixels with depth <= z_near + band are labelled again; the component
//     holding the nearest pixel is kept (or the largest band component if that one is not
//     sizeable). The flying pixels within the band beside it are added to it.
//  3. Forearm trim (if trim_forearm): PCA of the blob's 3D points gives the main axis a;
//     the ends are the 1st and 99th percentiles of t = (P - centroid) . a. If the extent
//     exceeds hand_length, the end whose last end_slice mm leave the view (and the other
//     end's do not) is the arm; otherwise the end whose last end_slice mm are farther from
//     the camera (larger mean depth) is the arm. An end leaves the view where it touches the
//     image border or where the band of step 2 cut it (the surface goes on more than band
//     behind the nearest point: a forearm reaching away; fingertips often touch the border
//     of a close hand, but never reach that far). Points farther than hand_length along a
//     from the other (fingertip) end are dropped.
// Output: mask (1 = hand, 0 = not), centroid of the kept points, their count and bounding box.
// An empty or all-zero frame, or no sizeable blob, yields an all-zero mask and found = false.
#pragma once

#include <palmtree/types.h>

#include <Eigen/Core>
#include <cstddef>
#include <cstdint>

namespace palmtree {

struct SegmentParams {
  float min_depth = 100.0f;   // mm, nearer measurements are ignored
  float max_depth = 2500.0f;  // mm, farther measurements are ignored
  float max_jump = 90.0f;     // mm, neighbour depth step that still connects
  float band = 250.0f;        // mm behind the nearest point of the chosen blob
  float min_area = 2500.0f;   // mm^2 of fronto-parallel surface for a sizeable blob
  int min_pixels = 40;        // and at least this many pixels
  // When no blob is sizeable: the blob with the largest area of those with at least min_pixels
  // pixels and small_area_fraction x min_area (a hand pointing at the camera shows less than
  // min_area; 0: none). A runtime setting, not in the model file.
  float small_area_fraction = 0.5f;
  // A blob of that kind lying more than front_margin mm in front of the sizeable blob is taken
  // instead of it (a hand close in front of a scene; 0: never). A runtime setting.
  float front_margin = 250.0f;
  // A pixel whose depth lies more than flying_step mm from both of its neighbours along a row
  // or a column, between them, joins no component (a flying pixel at a depth edge; those beside
  // the kept blob are added to its mask; 0: no such test). A runtime setting.
  float flying_step = 25.0f;
  bool trim_forearm = true;
  float hand_length = 170.0f;  // mm kept from the fingertip end along the main axis
  float end_slice = 40.0f;     // mm at each end examined by the arm-end heuristic
  int border_margin = 2;       // px: a pixel this close to the image edge touches the border
};

struct SegmentResult {
  bool found = false;
  int pixels = 0;                                      // mask pixels
  Eigen::Vector3f centroid = Eigen::Vector3f::Zero();  // mm, camera frame, of the mask
  float near_depth = 0.0f;                             // mm, nearest depth of the blob
  int u_min = 0, v_min = 0, u_max = -1, v_max = -1;    // mask bounding box (inclusive)
  bool trimmed = false;                                // forearm points were dropped
  Eigen::Vector3f axis = Eigen::Vector3f::Zero();      // unit main axis, toward the fingertips
  int blob_pixels = 0;                                 // band blob size before trimming
};

// SegmentRoi (types.h): the tracking region Segmenter::run takes.

class Segmenter {
 public:
  // Bytes of scratch memory needed for images up to max_width x max_height.
  static std::size_t scratch_bytes(int max_width, int max_height);
  // scratch must stay valid while the segmenter is used; alignment 4 is enough. False if too
  // small or sizes are not positive.
  bool init(void* scratch, std::size_t bytes, int max_width, int max_height,
            const SegmentParams& params = {});
  const SegmentParams& params() const { return params_; }
  void set_params(const SegmentParams& p) { params_ = p; }

  // mask_out: width * height bytes of the view. A view larger than max size, a null pointer or
  // a failed init gives found = false (and a zeroed mask when mask_out is given and fits).
  // flip_end: when the blob is trimmed, keep the other end than the arm-end rule chooses (the
  // learned hand localisation's second guess, pipeline.h FramePrep).
  // roi: prefer the blob in this region (tracking). component_out (optional, width * height
  // bytes): 1 on every pixel of the chosen step-1 component (the hand with all that joins it:
  // what a second-hand search must not take again).
  // exclude (optional, width * height bytes): pixels that are not 0 are ignored (another
  // tracked hand's, stream.h).
  SegmentResult run(const DepthView& depth, std::uint8_t* mask_out, bool flip_end = false,
                    const SegmentRoi* roi = nullptr, std::uint8_t* component_out = nullptr,
                    const std::uint8_t* exclude = nullptr);
  // The last run's blob again from step 3 on, with this flip_end: what run would give for the
  // same frame and settings (steps 1 and 2 are not repeated). `depth` must be the last run's
  // view (the same depth buffer, unchanged, and size); otherwise, or before a run that found a
  // blob, found = false (with a zeroed mask when mask_out is given and fits).
  SegmentResult rerun(const DepthView& depth, std::uint8_t* mask_out, bool flip_end);

 private:
  // Steps 3 and 4 on the blob of the last run (last_).
  SegmentResult finish(const DepthView& depth, std::uint8_t* mask_out, bool flip_end);
  struct Kept {
    const float* depth = nullptr;  // the view it was found in (nullptr: none)
    int w = 0, h = 0;
    std::int32_t label = -1;  // its label in labels_, within the box
    int u0 = 0, u1 = -1, v0 = 0, v1 = -1;
    float zmax = 0.f, near = 0.f;
    int size = 0;
  };
  Kept last_{};
  static constexpr int kAxisBins = 400;  // 5 mm bins over [-1000, 1000) mm
  SegmentParams params_{};
  std::int32_t* labels_ = nullptr;  // max_w * max_h
  std::int32_t* queue_ = nullptr;   // max_w * max_h
  std::int32_t* hist_ = nullptr;    // kAxisBins
  int max_w_ = 0, max_h_ = 0;
};

}  // namespace palmtree
