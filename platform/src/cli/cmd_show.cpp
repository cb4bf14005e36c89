// palmtree show: draw a depth frame colour-mapped, with its joints and bones, into a PNG.
#include <palmtree/platform/draw.h>
#include <palmtree/train/datasets.h>

#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <memory>
#include <sstream>

#include "command.h"

namespace palmtree::cli {
namespace {

struct ShowArgs {
  std::string input, format = "auto", intrinsics, joints, labels, out, normals_out;
  float unit = 0.0f;
  float near_mm = 0.0f, far_mm = 0.0f;
  bool no_joints = false;
};

int run_show(const ShowArgs& a) {
  train::LoadOptions lo;
  apply_intrinsics(a.intrinsics, lo);
  apply_depth_unit(a.unit, lo);
  lo.labels_path = a.labels;
  const train::Format fmt = train::parse_format(a.format);
  const train::LoadedFrame lf = train::load_frame_labelled(a.input, fmt, lo);
  warn_assumed_camera("show", lf);
  const train::Frame& f = lf.frame;
  platform::DepthColourOptions co;
  co.near_mm = a.near_mm;
  co.far_mm = a.far_mm;
  std::array<float, 2> range{};
  platform::RgbImage img = platform::colour_depth(f.view(), co, &range);
  std::string drawn = "no joints";
  if (!a.no_joints) {
    if (!a.joints.empty()) {
      platform::draw_joints(img, f.K, train::read_joints_file(a.joints));
      drawn = "21 joints from " + a.joints;
    } else if (f.has_joints) {
      platform::draw_joints(img, f.K, f.joints);
      drawn = "21 joints";
    } else if (lf.keypoints) {
      platform::draw_keypoints(img, f.K, *lf.keypoints);
      drawn = std::to_string(lf.keypoints->size()) + " " + lf.keypoints->dataset + " labels";
    }
  }
  platform::write_png(a.out, img);
  if (!a.normals_out.empty()) {
    if (f.normals.empty())
      throw train::Error(a.input + ": --normals-out: the frame has no normals (MSRA " +
                         "NNNNNN_normals.bin written by palmtree synth)");
    platform::write_png(a.normals_out, platform::draw_normals(f.normals, f.width(), f.height()));
  }
  std::size_t valid = 0;
  for (float d : f.depth) valid += d > 0.0f;
  std::printf("%s: %s frame %dx%d, %zu valid pixels, colour range %.0f-%.0f mm, %s -> %s\n",
              a.input.c_str(), train::format_name(lf.format), f.width(), f.height(), valid,
              static_cast<double>(range[0]), static_cast<double>(range[1]), drawn.c_str(),
              a.out.c_str());
  return 0;
}

const Registrar reg_show(
    "show", "Draw a depth frame (colour-mapped) with its joints and bones into a PNG",
    [](CLI::App& sub) -> std::function<int()> {
      auto a = std::make_shared<ShowArgs>();
      sub.add_option("--input", a->input,
                     "Depth frame: MSRA NNNNNN_depth.bin, ICVL/generic 16-bit PNG, NYU RGB PNG")
          ->required();
      sub.add_option("--format", a->format, "Frame format: auto|msra|icvl|nyu|png")
          ->check(CLI::IsMember({"auto", "msra", "icvl", "nyu", "png"}))
          ->capture_default_str();
      sub.add_option("--intrinsics", a->intrinsics,
                     "Camera as fx,fy,cx,cy (the frame's size) or fx,fy,cx,cy,w,h (default: "
                     "the format's own; a generic PNG: the MSRA camera scaled to the frame, with "
                     "a warning)");
      sub.add_option("--unit", a->unit, "Depth unit of a generic 16-bit PNG in mm (default 1)");
      sub.add_option("--joints", a->joints,
                     "21 camera-frame joints (text of 63 numbers, or JSON {\"joints\": [[x,y,z],"
                     "...]}) drawn instead of the frame's own");
      sub.add_option("--labels", a->labels,
                     "ICVL or NYU label file for the frame (NYU labels next to the image are "
                     "found automatically)");
      sub.add_option("--near", a->near_mm, "Colour range start in mm (default: 2nd percentile)");
      sub.add_option("--far", a->far_mm, "Colour range end in mm (default: 98th percentile)");
      sub.add_flag("--no-joints", a->no_joints, "Draw the depth only");
      sub.add_option("--out", a->out, "Output PNG")->required();
      sub.add_option("--normals-out", a->normals_out,
                     "Also write the frame's exact normals as RGB (n+1)/2 (MSRA frames with "
                     "NNNNNN_normals.bin)");
      return [a] { return run_show(*a); };
    });

}  // namespace
}  // namespace palmtree::cli
