// Depth repair: two sensor artefacts undone in place before segmentation (FramePrep).
//
//  1. Flying pixels (ToF sensors): a measurement mixed from the two sides of a depth edge lies
//     between them. A pixel whose depth lies between its two neighbours along a row or a column,
//     more than fly_step from each, or that lies more than fly_empty_step behind its only
//     measured neighbour along a row or a column (the far side unmeasured), takes the depth of
//     the nearer neighbour: the near surface's edge, as a sensor without the artefact sees it.
//     The tests read the frame as it was given (every pixel against its original neighbours).
//  2. Projector shadows (structured-light sensors: Kinect v1, RealSense): behind a near edge the
//     projector does not light the farther surface over fx B (1/z_near - 1/z_far) pixels along
//     the baseline (a row). A run of missing pixels within a row, measured at both ends, whose
//     ends differ by more than shadow_min_step_mm and whose length fits that width for a
//     baseline of at most shadow_baseline_mm (plus one pixel), takes the farther end's depth,
//     when its near end lies on the side away from the projector (shadow_side). A gap between
//     two surfaces at about one depth (two fingers) is never filled.
// The frame's border pixels are never changed. Deterministic; no allocation.
#pragma once

#include <cstdint>

namespace palmtree {

struct DepthRepair {
  bool enabled = true;
  float fly_step = 25.f;             // mm (0: no flying pixel between two measured neighbours)
  float fly_empty_step = 50.f;       // mm (0: none beside an unmeasured neighbour)
  float shadow_baseline_mm = 100.f;  // mm (0: no shadow fill)
  float shadow_min_step_mm = 10.f;
  // The projector's side: +1 at +x of the camera (the shadow lies left of a near edge: a run's
  // near end on its right; the renderer's structured-light sensor), -1 at -x (a mirrored
  // frame), 0 unknown: no shadow fill, the default. On frames without shadows the fill also
  // fills other gaps beside near edges, which measured worse (docs/pipeline.md, "Depth
  // repair"); filling runs with the near end on either side fills gaps between fingers too.
  int shadow_side = 0;
};

// What repair_depth changed.
struct DepthRepairCount {
  int flying = 0;  // pixels moved to their nearer neighbour's depth
  int shadow = 0;  // missing pixels filled
};

// Scratch rows repair_depth needs (kRepairScratchRows x w floats).
inline constexpr int kRepairScratchRows = 2;

// Repairs the w x h depth frame d (mm, row-major; 0 or less, or not finite: missing) in place.
// rows: scratch of kRepairScratchRows x w floats. fx: the camera's horizontal focal length in
// pixels.
DepthRepairCount repair_depth(float* d, int w, int h, float fx, const DepthRepair& p, float* rows);

}  // namespace palmtree
