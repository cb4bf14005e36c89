// bench_real: palmtree on the one labelled real frame (NYU test frame 1, Kinect v1, hand at
// ~750 mm), side by side with the published methods' predictions for the same frame
// (tests/data/real/pred_frame0000001_by_method_uvd.txt: 24 methods, all trained on NYU's own
// training frames; palmtree has seen synthetic frames only). The error of each is against the
// frame's labels, in mm: the five fingertips, and the 11 labels with an MSRA counterpart
// (palmtree's PIPs and thumb MCP stand in for NYU's "mid" and "thumb root" points, which lie
// near but not exactly on them, so only the fingertips compare exactly). One frame: a guard
// against gross failures (a turned hand), not an accuracy figure.
#include <palmtree/pipeline.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/pose_model.h>

#include <CLI/CLI.hpp>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <exception>
#include <memory>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

struct Row {
  std::string name;
  double tips = 0, mapped = 0, ms = -1;
  bool ours = false, retry = true;
};

void set_errors(const KeypointErrors& e, Row& row) {
  row.tips = e.fingertips_mm;
  row.mapped = e.mapped_mm;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"palmtree on the labelled real NYU frame, next to published methods"};
  std::string data = PALMTREE_TEST_DATA_DIR "/real";
  std::vector<std::string> models;
  int runs = 5;
  app.add_option("--data", data, "Folder with depth_1_0000001.png, its labels and predictions");
  app.add_option("--model", models, "Pose models (.ptpm; default: the bundled one)");
  app.add_option("--runs", runs, "Timed runs per palmtree row (median)")->check(CLI::Range(1, 100));
  CLI11_PARSE(app, argc, argv);
  if (models.empty()) models.push_back(PALMTREE_MODELS_DIR "/default.ptpm");
  try {
    const LoadedFrame lf = load_frame_labelled(data + "/depth_1_0000001.png");
    if (!lf.keypoints) throw Error(data + "/depth_1_0000001.png: no NYU labels found next to it");
    const Keypoints& gt = *lf.keypoints;
    const std::string pred_path = data + "/pred_frame0000001_by_method_uvd.txt";
    const std::vector<NyuLabels> preds = read_nyu_labels(pred_path);
    std::vector<Row> rows;
    for (const NyuLabels& p : preds) {
      Row row;
      row.name = p.name.empty() ? "(unnamed)" : p.name;
      set_errors(keypoint_errors(gt, [&](std::size_t i) { return p.xyz[i]; }), row);
      rows.push_back(row);
    }
    for (const std::string& path : models) {
      const LoadedPoseModel model(path);
      for (const bool retry : {true, false}) {
        PoseModelView view = model.view();
        view.wrist_retry.enabled = retry;
        PosePipeline pipe;
        if (!pipe.init(view, lf.frame.width(), lf.frame.height()))
          throw Error(path + ": cannot initialise the pipeline");
        std::vector<double> ms;
        PoseResult r;
        for (int k = 0; k < runs; ++k) {
          const auto t0 = std::chrono::steady_clock::now();
          r = pipe.estimate(lf.frame.view());
          ms.push_back(
              std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0)
                  .count());
        }
        std::sort(ms.begin(), ms.end());
        Row row;
        row.name = "palmtree " + path.substr(path.find_last_of('/') + 1) +
                   (retry ? "" : " (--no-wrist-retry)");
        row.ours = true;
        row.retry = retry;
        row.ms = ms[ms.size() / 2];
        if (!r.found) {
          row.tips = row.mapped = -1;
        } else {
          set_errors(keypoint_errors(gt, r.joints), row);
        }
        rows.push_back(row);
      }
    }
    std::stable_sort(rows.begin(), rows.end(), [](const Row& a, const Row& b) {
      return (a.tips < 0 ? 1e9 : a.tips) < (b.tips < 0 ? 1e9 : b.tips);
    });
    std::printf("NYU test frame 1 (%s), %zu published predictions (%s)\n",
                (data + "/depth_1_0000001.png").c_str(), preds.size(), pred_path.c_str());
    std::printf("%-4s %-52s %10s %12s %9s\n", "rank", "method", "tips mm", "mapped mm", "ms (med)");
    int rank = 0;
    for (const Row& r : rows) {
      ++rank;
      if (r.tips < 0) {
        std::printf("%-4d %-52s %10s %12s %9.2f\n", rank, r.name.c_str(), "no hand", "-", r.ms);
      } else if (r.ours) {
        std::printf("%-4d %-52s %10.1f %12.1f %9.2f\n", rank, r.name.c_str(), r.tips, r.mapped,
                    r.ms);
      } else {
        std::printf("%-4d %-52s %10.1f %12.1f %9s\n", rank, r.name.c_str(), r.tips, r.mapped, "-");
      }
    }
    std::vector<double> peer;
    for (const Row& r : rows)
      if (!r.ours) peer.push_back(r.tips);
    std::sort(peer.begin(), peer.end());
    if (!peer.empty())
      std::printf("published methods' fingertips: best %.1f, median %.1f, worst %.1f mm\n",
                  peer.front(), peer[peer.size() / 2], peer.back());
    for (const Row& r : rows)
      if (r.ours && r.retry && r.tips >= 0)
        std::printf("target: fingertips within 20 mm: %s %.1f mm, %s\n", r.name.c_str(), r.tips,
                    r.tips <= 20.0 ? "met" : "NOT met");
  } catch (const std::exception& e) {
    std::fprintf(stderr, "bench_real: %s\n", e.what());
    return 1;
  }
  return 0;
}
