// Training of the von Mises normal regression tree (paper 3.4) and host-side .ptn model I/O.
// The runtime side (feature definition, file format, verification, evaluation) is
// palmtree/normal_tree.h; docs/normal_tree.md describes both.
#pragma once

#include <palmtree/normal_tree.h>
#include <palmtree/train/frame.h>

#include <cstdint>
#include <functional>
#include <string>
#include <vector>

namespace palmtree::train {

// ---- The model on the host ----------------------------------------------------------------

// What a .ptn file holds, as plain vectors.
struct NormalTreeModel {
  float radius_mm = 10.0f;
  float background_mm = 10000.0f;
  std::uint32_t max_depth = 20;
  std::uint32_t theta_levels = 10;
  std::vector<std::uint32_t> tree_sizes;  // node count of each tree, in file order
  std::vector<NormalTreeNode> nodes;      // all trees' nodes, concatenated, each pre-order
  std::vector<float> leaves;              // 3 floats (unit normal) per leaf

  std::size_t leaf_count() const { return leaves.size() / 3; }
  // Longest root-to-leaf path (number of splits) over all trees.
  std::uint32_t actual_depth() const;
};

// The .ptn bytes of `m` (header, CRC-32C). Throws Error if they would not pass
// verify_normal_tree (message = the verifier's).
std::vector<std::uint8_t> serialize_normal_tree(const NormalTreeModel& m);
// Verifies and parses a .ptn image; throws Error("<name>: <verifier message> (index i)").
NormalTreeModel parse_normal_tree(const void* data, std::size_t size, const std::string& name);
// File helpers; errors name the file.
void save_normal_tree(const std::string& path, const NormalTreeModel& m);
NormalTreeModel load_normal_tree(const std::string& path);
std::vector<std::uint8_t> read_file_bytes(const std::string& path);

// A ready runtime NormalTree over an owned, 4-byte aligned copy of the model bytes.
class NormalTreeHandle {
 public:
  explicit NormalTreeHandle(const std::string& path);  // throws Error naming the file
  explicit NormalTreeHandle(const NormalTreeModel& m);
  NormalTreeHandle(const void* data, std::size_t size, const std::string& name);
  NormalTreeHandle(const NormalTreeHandle&) = delete;
  NormalTreeHandle& operator=(const NormalTreeHandle&) = delete;

  NormalTree& tree() { return tree_; }
  const NormalTree& tree() const { return tree_; }
  std::size_t bytes() const { return size_; }

 private:
  void adopt(const void* data, std::size_t size, const std::string& name);
  std::vector<std::uint32_t> words_;
  std::size_t size_ = 0;
  NormalTree tree_;
};

// ---- Training --------------------------------------------------------------------------------

struct NormalTreeTrainOptions {
  int trees = 1;                   // the paper uses 1
  int max_depth = 20;              // split levels
  int theta_levels = 10;           // levels 0 .. theta_levels-1 split on theta, later ones on phi
  int features = 100;              // candidate offset pairs drawn per split node
  int min_samples_leaf = 5;        // no split leaves fewer samples on a side
  int max_split_samples = 20000;   // bigger nodes search their split on an even subsample
  float radius_mm = 10.0f;         // probe offsets within this metric radius (PCA's, paper 3.3)
  float background_mm = 10000.0f;  // probe value off the image / mask / valid depth
  float centre_fraction = 0.25f;   // fraction of candidates with u = 0: d(x) - d(x + v)
  std::uint64_t seed = 1;
  int threads = 2;
};

// Mask of a training frame (what the probes see, like eval-normals' mask): a measured depth
// and, when the frame has part labels, hand or forearm labels; without labels, a non-zero
// exact normal.
std::vector<std::uint8_t> training_hand_mask(const Frame& f);

// Training samples: frames (cropped to their hand's bounding box, which changes no feature
// value) and chosen interior hand pixels with their exact normals.
class NormalTreeTrainSet {
 public:
  // Adds up to `samples` interior (non-silhouette) mask pixels of `frame` with a non-zero exact
  // normal (hand labels only, when the frame has labels), chosen at random with `seed`. Needs
  // frame.normals; throws Error otherwise. Returns the number of samples added.
  int add_frame(const Frame& frame, int samples, std::uint64_t seed);
  std::size_t frames() const { return crops_.size(); }
  std::size_t samples() const { return samples_.size(); }

  struct Crop {
    float fx = 0, fy = 0;
    int width = 0, height = 0;
    std::vector<float> depth;
    std::vector<std::uint8_t> mask;
  };
  struct Sample {
    std::uint32_t frame;
    std::int16_t u, v;  // in the crop
    float nx, ny, nz;   // exact unit normal
  };
  const std::vector<Crop>& crops() const { return crops_; }
  const std::vector<Sample>& sample_list() const { return samples_; }

 private:
  std::vector<Crop> crops_;
  std::vector<Sample> samples_;
};

// Progress: called with (increment, total) from worker threads; the increments add up to
// total (trees * max_depth * samples) by the end.
using NormalTreeProgress = std::function<void(std::uint64_t increment, std::uint64_t total)>;

// Grows the forest. Deterministic for a seed (independent of `threads`). Throws Error on bad
// options or an empty set.
NormalTreeModel train_normal_tree(const NormalTreeTrainSet& set, const NormalTreeTrainOptions& o,
                                  const NormalTreeProgress& progress = {});

// Split criterion pieces, exposed for the tests.
namespace ntrain {
// Spherical angles of a unit normal (docs/normal_tree.md): theta from -z, phi = atan2(y, x).
void normal_to_angles(const float n[3], double* theta, double* phi);
void angles_to_normal(double theta, double phi, float n[3]);
// Best split of `values` (one per angle) into value < t / value >= t under the von Mises
// information gain on `angles`; at least min_leaf per side. Returns false if no split has a
// positive gain. Writes the threshold and the gain (nats).
bool best_threshold(const std::vector<float>& values, const std::vector<double>& angles,
                    int min_leaf, float* threshold, double* gain);
}  // namespace ntrain

// ---- Evaluation ------------------------------------------------------------------------------

// Angular error of predicted normals against a frame's exact ones.
class NormalErrorStats {
 public:
  // Adds the pixels with a measured depth and an exact normal (hand labels only, when the frame
  // has labels, as eval-normals counts) where `pred` (3 per pixel) is non-zero; `edge` (optional)
  // marks silhouette pixels, counted separately. Pixels with an exact normal but no prediction
  // count as missing.
  void add(const Frame& f, const float* pred, const std::uint8_t* edge = nullptr);
  std::size_t pixels() const { return all_.size(); }
  std::size_t interior_pixels() const { return interior_.size(); }
  std::size_t missing() const { return missing_; }
  double mean_deg() const;           // all predicted pixels
  double interior_mean_deg() const;  // non-silhouette pixels
  double median_deg() const;

 private:
  std::vector<float> all_, interior_;
  std::size_t missing_ = 0;
};

}  // namespace palmtree::train
