#include <palmtree/meanshift.h>
#include <palmtree/train/forest_train.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <condition_variable>
#include <cstring>
#include <fstream>
#include <iterator>
#include <limits>
#include <memory>
#include <mutex>
#include <thread>

#include "splitmix.h"

namespace palmtree::train {
namespace {

// --- deterministic RNG (splitmix64) ------------------------------------------------------------
std::uint64_t split_mix(std::uint64_t x) { return detail::splitmix64(x); }
std::uint64_t split_mix2(std::uint64_t a, std::uint64_t b) {
  return split_mix(a ^ split_mix(b + 0x1234567ull));
}

struct SplitRng {
  std::uint64_t s;
  explicit SplitRng(std::uint64_t seed) : s(seed) {}
  std::uint64_t next() { return detail::splitmix64(s); }
  // Uniform in [0, 1).
  float uniform() { return static_cast<float>(next() >> 40) * (1.0f / 16777216.0f); }
  float uniform(float a, float b) { return a + (b - a) * uniform(); }
  // Uniform integer in [0, n).
  std::uint32_t below(std::uint32_t n) {
    return static_cast<std::uint32_t>(((next() >> 32) * static_cast<std::uint64_t>(n)) >> 32);
  }
};

// --- temporary tree --------------------------------------------------------------------------
struct TmpNode {
  bool leaf = true;
  ForestNode split{};
  std::int32_t left = -1, right = -1;
  std::vector<LeafVote> votes;  // leaves: num_joints entries
};

struct TreeBuild {
  std::mutex mu;
  std::vector<TmpNode> nodes;
  std::vector<std::uint32_t> index;  // sample indices; each task owns a contiguous range
};

struct Task {
  std::uint32_t tree;
  std::int32_t node;
  std::uint32_t begin, end;
  int depth;
  std::uint64_t seed;
};

struct Scratch {
  std::vector<float> targets;  // m * D
  std::vector<float> sq;       // m
  std::vector<float> values;   // max(n)
  std::vector<double> bins;    // (T + 1) * (D + 2)
  std::vector<float> thr;
  std::vector<Vote> votes;
};

class Trainer {
 public:
  Trainer(const ForestTrainSet& set, SplitFeatures kind, const ForestTrainParams& p,
          const ForestProgress& progress)
      : set_(set),
        kind_(kind),
        P_(p),
        progress_(progress),
        K_(set.num_joints),
        D_(3 * set.num_joints) {}

  Forest run(ForestTrainStats* stats) {
    const auto t0 = std::chrono::steady_clock::now();
    const std::size_t N = set_.samples.size();
    trees_.clear();
    for (int t = 0; t < P_.num_trees; ++t) trees_.push_back(std::make_unique<TreeBuild>());
    for (int t = 0; t < P_.num_trees; ++t) {
      TreeBuild& tb = *trees_[t];
      std::vector<std::uint32_t> idx(N);
      for (std::size_t i = 0; i < N; ++i) idx[i] = static_cast<std::uint32_t>(i);
      std::size_t keep = N;
      if (P_.bootstrap) {
        keep = std::max<std::size_t>(
            1, static_cast<std::size_t>(std::min(P_.sample_fraction, 1.0f) * N));
        SplitRng rng(split_mix2(P_.seed, 0xBA66ull + t));
        idx.resize(keep);
        for (std::size_t i = 0; i < keep; ++i) idx[i] = rng.below(static_cast<std::uint32_t>(N));
        std::sort(idx.begin(), idx.end());
      } else if (P_.sample_fraction < 1.0f) {
        keep = std::max<std::size_t>(1, static_cast<std::size_t>(P_.sample_fraction * N));
        SplitRng rng(split_mix2(P_.seed, 0xABCDull + t));
        for (std::size_t i = 0; i < keep; ++i) {
          const std::size_t j = i + rng.below(static_cast<std::uint32_t>(N - i));
          std::swap(idx[i], idx[j]);
        }
        idx.resize(keep);
        std::sort(idx.begin(), idx.end());
      }
      tb.index = std::move(idx);
      tb.nodes.emplace_back();
      total_ += keep;
      stack_.push_back(Task{static_cast<std::uint32_t>(t), 0, 0, static_cast<std::uint32_t>(keep),
                            0, split_mix2(P_.seed, 1000003ull * (t + 1))});
    }
    // Reverse so that tree 0 is processed first (cosmetic; the result does not depend on it).
    std::reverse(stack_.begin(), stack_.end());

    int threads =
        P_.num_threads > 0 ? P_.num_threads : static_cast<int>(std::thread::hardware_concurrency());
    threads = std::max(1, threads);
    std::vector<std::thread> pool;
    for (int i = 1; i < threads; ++i) pool.emplace_back([this] { worker(); });
    worker();
    for (auto& th : pool) th.join();
    if (error_) std::rethrow_exception(error_);

    Forest f = assemble();
    if (stats) {
      stats->nodes = f.nodes.size();
      stats->leaves = f.num_leaves();
      stats->depth_reached = depth_reached_.load();
      stats->feature_evaluations = static_cast<double>(evals_.load());
      stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      stats->threads = threads;
    }
    return f;
  }

 private:
  void worker() {
    Scratch sc;
    std::unique_lock<std::mutex> lk(mu_);
    for (;;) {
      cv_.wait(lk, [this] { return !stack_.empty() || active_ == 0 || error_; });
      if (error_ || (stack_.empty() && active_ == 0)) {
        cv_.notify_all();
        return;
      }
      Task task = stack_.back();
      stack_.pop_back();
      ++active_;
      lk.unlock();
      Task children[2];
      int nchild = 0;
      std::size_t settled = 0;
      try {
        nchild = process(task, sc, children, settled);
      } catch (...) {
        lk.lock();
        if (!error_) error_ = std::current_exception();
        --active_;
        cv_.notify_all();
        return;
      }
      lk.lock();
      --active_;
      for (int c = nchild - 1; c >= 0; --c) stack_.push_back(children[c]);
      if (settled) {
        done_ += settled;
        if (progress_) progress_(done_, total_);
      }
      cv_.notify_all();
    }
  }

  const float* target(std::uint32_t s) const {
    return set_.targets.data() + static_cast<std::size_t>(s) * D_;
  }
  float feature(std::uint32_t s, const ForestNode& n) const {
    const ForestSample& x = set_.samples[s];
    return evaluate_feature(set_.contexts[x.context], static_cast<FeatureKind>(n.kind), x.p, x.R,
                            n.delta1, n.delta2);
  }

  // Returns the number of child tasks written; `settled` = samples put into a leaf.
  int process(const Task& task, Scratch& sc, Task* children, std::size_t& settled) {
    TreeBuild& tb = *trees_[task.tree];
    std::uint32_t* idx = tb.index.data() + task.begin;
    const std::uint32_t n = task.end - task.begin;
    SplitRng rng(task.seed);
    {
      int d = depth_reached_.load();
      while (task.depth > d && !depth_reached_.compare_exchange_weak(d, task.depth)) {
      }
    }
    const auto make_leaf = [&]() {
      settled = n;
      std::vector<LeafVote> votes = leaf_votes(idx, n, rng, sc);
      std::lock_guard<std::mutex> g(tb.mu);
      TmpNode& node = tb.nodes[task.node];
      node.leaf = true;
      node.votes = std::move(votes);
      return 0;
    };
    const std::uint32_t min_leaf = static_cast<std::uint32_t>(std::max(1, P_.min_samples_leaf));
    if (task.depth >= P_.max_depth || n < 2 * min_leaf) return make_leaf();

    // --- subsample for the split search: a random m-subset moved to the range's front -------
    const std::uint32_t m = std::min<std::uint32_t>(
        n, static_cast<std::uint32_t>(std::max(2 * P_.min_samples_leaf, P_.max_split_samples)));
    if (m < n) {
      for (std::uint32_t i = 0; i < m; ++i) {
        const std::uint32_t j = i + rng.below(n - i);
        std::swap(idx[i], idx[j]);
      }
    }
    sc.targets.resize(static_cast<std::size_t>(m) * D_);
    sc.sq.resize(m);
    std::vector<double> parent_sum(D_, 0.0);
    double parent_sq = 0.0;
    for (std::uint32_t i = 0; i < m; ++i) {
      const float* t = target(idx[i]);
      float s = 0.0f;
      for (int k = 0; k < D_; ++k) {
        sc.targets[static_cast<std::size_t>(i) * D_ + k] = t[k];
        s += t[k] * t[k];
        parent_sum[k] += t[k];
      }
      sc.sq[i] = s;
      parent_sq += s;
    }
    double parent_sse = parent_sq;
    for (int k = 0; k < D_; ++k) parent_sse -= parent_sum[k] * parent_sum[k] / m;

    const std::uint32_t min_side = std::max<std::uint32_t>(
        1, static_cast<std::uint32_t>(static_cast<std::uint64_t>(min_leaf) * m / n));
    const int T = std::max(1, P_.thresholds_per_feature);
    const int stride = D_ + 2;  // count, sum of squares, sums
    sc.values.resize(std::max<std::size_t>(sc.values.size(), n));
    sc.bins.resize(static_cast<std::size_t>(T + 1) * stride);
    sc.thr.resize(T);

    double best_gain = 0.0;
    ForestNode best{};
    bool have = false;
    const float r = P_.offset_range;
    const float grid = P_.offset_grid;
    // The nearest grid point (q * grid, exact in float for a power-of-two grid).
    auto on_grid = [grid](float d) {
      return grid > 0.0f ? std::nearbyint(d / grid) * grid + 0.0f : d;  // + 0: no -0
    };
    for (int c = 0; c < P_.candidate_features; ++c) {
      ForestNode cand{};
      const bool two_kinds =
          kind_ == SplitFeatures::kMixed || kind_ == SplitFeatures::kDirectionDepth;
      FeatureKind fk =
          kind_ == SplitFeatures::kDepth ? FeatureKind::kDepthDifference
          : kind_ == SplitFeatures::kDirection || kind_ == SplitFeatures::kDirectionDepth
              ? FeatureKind::kNormalDirection
              : FeatureKind::kNormalDifference;
      if (two_kinds && rng.uniform() < P_.mixed_depth_fraction) fk = FeatureKind::kDepthDifference;
      cand.kind = static_cast<std::uint8_t>(fk);
      const bool zero1 = rng.uniform() < P_.zero_delta_fraction;
      for (int a = 0; a < 3; ++a) cand.delta1[a] = zero1 ? 0.0f : on_grid(rng.uniform(-r, r));
      for (int a = 0; a < 3; ++a) cand.delta2[a] = on_grid(rng.uniform(-r, r));
      float* v = sc.values.data();
      for (std::uint32_t i = 0; i < m; ++i) v[i] = feature(idx[i], cand);
      // Thresholds: values of random samples, sorted, distinct.
      for (int k = 0; k < T; ++k) sc.thr[k] = v[rng.below(m)];
      std::sort(sc.thr.begin(), sc.thr.end());
      const int nt = static_cast<int>(std::unique(sc.thr.begin(), sc.thr.end()) - sc.thr.begin());
      std::fill(sc.bins.begin(), sc.bins.begin() + static_cast<std::ptrdiff_t>(nt + 1) * stride,
                0.0);
      for (std::uint32_t i = 0; i < m; ++i) {
        int b = 0;
        for (int k = 0; k < nt; ++k) b += sc.thr[k] <= v[i];
        double* bin = sc.bins.data() + static_cast<std::size_t>(b) * stride;
        bin[0] += 1.0;
        bin[1] += sc.sq[i];
        const float* t = sc.targets.data() + static_cast<std::size_t>(i) * D_;
        for (int k = 0; k < D_; ++k) bin[2 + k] += t[k];
      }
      // Left of threshold k = bins 0..k (values < thr[k]).
      double ln = 0.0, lsq = 0.0;
      double lsum[3 * 64];
      std::fill(lsum, lsum + D_, 0.0);
      for (int k = 0; k < nt; ++k) {
        const double* bin = sc.bins.data() + static_cast<std::size_t>(k) * stride;
        ln += bin[0];
        lsq += bin[1];
        for (int d = 0; d < D_; ++d) lsum[d] += bin[2 + d];
        const double rn = m - ln;
        if (ln < min_side || rn < min_side) continue;
        double lss = 0.0, rss = 0.0;
        for (int d = 0; d < D_; ++d) {
          lss += lsum[d] * lsum[d];
          const double rs = parent_sum[d] - lsum[d];
          rss += rs * rs;
        }
        const double sse = (lsq - lss / ln) + ((parent_sq - lsq) - rss / rn);
        const double gain = parent_sse - sse;
        if (gain > best_gain) {
          best_gain = gain;
          best = cand;
          best.threshold = sc.thr[k];
          have = true;
        }
      }
    }
    evals_.fetch_add(static_cast<std::uint64_t>(P_.candidate_features) * m + n);
    if (!have || !(best_gain > 1e-9 * std::max(parent_sse, 1e-30))) return make_leaf();

    // --- partition the whole range: left (f < threshold) first ----------------------------
    float* v = sc.values.data();
    for (std::uint32_t i = 0; i < n; ++i) v[i] = feature(idx[i], best);
    std::uint32_t lo = 0;
    for (std::uint32_t i = 0; i < n; ++i) {
      if (v[i] < best.threshold) {
        std::swap(idx[lo], idx[i]);
        std::swap(v[lo], v[i]);
        ++lo;
      }
    }
    if (lo == 0 || lo == n) return make_leaf();

    std::int32_t left_id, right_id;
    {
      std::lock_guard<std::mutex> g(tb.mu);
      left_id = static_cast<std::int32_t>(tb.nodes.size());
      tb.nodes.emplace_back();
      right_id = static_cast<std::int32_t>(tb.nodes.size());
      tb.nodes.emplace_back();
      TmpNode& node = tb.nodes[task.node];
      node.leaf = false;
      node.split = best;
      node.left = left_id;
      node.right = right_id;
    }
    children[0] = Task{task.tree,       left_id,        task.begin,
                       task.begin + lo, task.depth + 1, split_mix2(task.seed, 1)};
    children[1] = Task{task.tree, right_id,       task.begin + lo,
                       task.end,  task.depth + 1, split_mix2(task.seed, 2)};
    return 2;
  }

  std::vector<LeafVote> leaf_votes(std::uint32_t* idx, std::uint32_t n, SplitRng& rng,
                                   Scratch& sc) {
    std::vector<LeafVote> out(K_);
    const std::uint32_t m =
        std::min<std::uint32_t>(n, static_cast<std::uint32_t>(std::max(1, P_.max_leaf_samples)));
    if (m < n) {
      for (std::uint32_t i = 0; i < m; ++i) {
        const std::uint32_t j = i + rng.below(n - i);
        std::swap(idx[i], idx[j]);
      }
    }
    MeanShiftParams ms;
    ms.bandwidth = P_.leaf_bandwidth;
    ms.num_seeds = 8;
    ms.max_iterations = 30;
    ms.tolerance = 0.01f;
    sc.votes.resize(m);
    const float h2 = P_.leaf_bandwidth * P_.leaf_bandwidth;
    for (int k = 0; k < K_; ++k) {
      for (std::uint32_t i = 0; i < m; ++i) {
        const float* t = target(idx[i]) + 3 * k;
        sc.votes[i] = Vote{Eigen::Vector3f(t[0], t[1], t[2]), 1.0f};
      }
      const MeanShiftResult r = mean_shift(sc.votes.data(), static_cast<int>(m), ms);
      std::uint32_t near = 0;
      for (std::uint32_t i = 0; i < m; ++i) near += (sc.votes[i].pos - r.mode).squaredNorm() <= h2;
      out[k].offset[0] = r.mode.x();
      out[k].offset[1] = r.mode.y();
      out[k].offset[2] = r.mode.z();
      out[k].weight = m ? static_cast<float>(near) / static_cast<float>(m) : 0.0f;
    }
    return out;
  }

  Forest assemble() {
    Forest f;
    f.num_joints = static_cast<std::uint32_t>(K_);
    f.tree_begin.push_back(0);
    for (auto& tbp : trees_) {
      TreeBuild& tb = *tbp;
      // Iterative pre-order: the right child's index is patched once its subtree starts.
      struct Item {
        std::int32_t tmp;
        std::int64_t parent;  // node whose `right` points here, or -1
      };
      std::vector<Item> st{{0, -1}};
      while (!st.empty()) {
        const Item it = st.back();
        st.pop_back();
        const std::uint32_t here = static_cast<std::uint32_t>(f.nodes.size());
        if (it.parent >= 0) f.nodes[static_cast<std::size_t>(it.parent)].right = here;
        const TmpNode& t = tb.nodes[it.tmp];
        if (t.leaf) {
          ForestNode leaf{};
          leaf.kind = kLeafNode;
          leaf.right = f.num_leaves();
          f.nodes.push_back(leaf);
          f.leaves.insert(f.leaves.end(), t.votes.begin(), t.votes.end());
        } else {
          ForestNode s = t.split;
          s.pad[0] = s.pad[1] = s.pad[2] = 0;
          f.nodes.push_back(s);
          st.push_back({t.right, here});
          st.push_back({t.left, -1});
        }
      }
      f.tree_begin.push_back(static_cast<std::uint32_t>(f.nodes.size()));
      tb.nodes.clear();
      tb.nodes.shrink_to_fit();
    }
    return f;
  }

  const ForestTrainSet& set_;
  SplitFeatures kind_;
  ForestTrainParams P_;
  const ForestProgress& progress_;
  int K_, D_;
  std::vector<std::unique_ptr<TreeBuild>> trees_;
  std::mutex mu_;
  std::condition_variable cv_;
  std::vector<Task> stack_;
  int active_ = 0;
  std::size_t done_ = 0, total_ = 0;
  std::exception_ptr error_;
  std::atomic<std::uint64_t> evals_{0};
  std::atomic<int> depth_reached_{0};
};

// --- little-endian blob helpers ----------------------------------------------------------------
void put_u32(std::vector<std::uint8_t>& b, std::uint32_t v) {
  for (int i = 0; i < 4; ++i) b.push_back(static_cast<std::uint8_t>(v >> (8 * i)));
}
void put_i16(std::vector<std::uint8_t>& b, std::int16_t v) {
  const auto u = static_cast<std::uint16_t>(v);
  b.push_back(static_cast<std::uint8_t>(u & 0xFF));
  b.push_back(static_cast<std::uint8_t>(u >> 8));
}
void put_f32(std::vector<std::uint8_t>& b, float f) {
  std::uint32_t v;
  std::memcpy(&v, &f, 4);
  put_u32(b, v);
}
struct Reader {
  const std::uint8_t* p;
  std::size_t left;
  std::uint32_t u32() {
    if (left < 4) throw Error("forest blob: truncated");
    const std::uint32_t v =
        static_cast<std::uint32_t>(p[0]) | (static_cast<std::uint32_t>(p[1]) << 8) |
        (static_cast<std::uint32_t>(p[2]) << 16) | (static_cast<std::uint32_t>(p[3]) << 24);
    p += 4;
    left -= 4;
    return v;
  }
  float f32() {
    const std::uint32_t v = u32();
    float f;
    std::memcpy(&f, &v, 4);
    return f;
  }
  std::uint8_t u8() {
    if (left < 1) throw Error("forest blob: truncated");
    --left;
    return *p++;
  }
  std::int16_t i16() {
    const std::uint8_t lo = u8(), hi = u8();
    return static_cast<std::int16_t>(static_cast<std::uint16_t>(lo | (hi << 8)));
  }
};

// Version 1 stored every node as 36 bytes; version 2 (written since 14 Dec 2026) stores a
// leaf as its kind byte and leaf index (5 bytes) and a split as its kind byte, 7 f32 and the
// right child (33 bytes): about 40 % less for a forest, the same nodes once read back.
// Version 3: a split node whose six offsets lie on the kOffsetGridMm grid (|q| <= 32767) is
// stored with its kind byte's bit 7 set and the offsets as int16 steps (21 bytes instead of
// 33); any other split as in version 2. Versions 1 and 2 still load.
constexpr std::uint32_t kBlobVersion = 3;
constexpr std::uint8_t kGridBit = 0x80;
}  // namespace

bool offsets_on_grid(const ForestNode& n, std::int16_t q[6]) {
  if (n.is_leaf()) return false;
  const float d[6] = {n.delta1[0], n.delta1[1], n.delta1[2], n.delta2[0], n.delta2[1], n.delta2[2]};
  for (int c = 0; c < 6; ++c) {
    const float x = d[c] / kOffsetGridMm;
    if (!(std::fabs(x) <= 32767.0f) || std::nearbyint(x) != x) return false;
    // Bit for bit (a -0 offset is not stored as a step: it would read back as +0).
    const float back = static_cast<float>(static_cast<int>(x)) * kOffsetGridMm;
    if (std::memcmp(&back, &d[c], sizeof(float)) != 0) return false;
    q[c] = static_cast<std::int16_t>(x);
  }
  return true;
}

void ForestTrainSet::add(std::uint32_t context, const Eigen::Vector3f& p, const Eigen::Matrix3f& R,
                         const Eigen::Vector3f* joints) {
  samples.push_back(ForestSample{context, p, R});
  for (int k = 0; k < num_joints; ++k) {
    const Eigen::Vector3f o = R.transpose() * (joints[k] - p);
    targets.insert(targets.end(), {o.x(), o.y(), o.z()});
  }
}

void ForestTrainSet::add_local(std::uint32_t context, const Eigen::Vector3f& p,
                               const Eigen::Matrix3f& R, const float* local_offsets) {
  samples.push_back(ForestSample{context, p, R});
  targets.insert(targets.end(), local_offsets, local_offsets + 3 * num_joints);
}

ForestView Forest::view() const {
  ForestView v;
  v.nodes = nodes.data();
  v.num_nodes = static_cast<std::uint32_t>(nodes.size());
  v.tree_begin = tree_begin.data();
  v.num_trees = num_trees();
  v.leaves = leaves.data();
  v.num_leaves = num_leaves();
  v.num_joints = num_joints;
  return v;
}

std::vector<std::uint8_t> Forest::serialize() const {
  std::vector<std::uint8_t> b;
  b.reserve(24 + 4 * tree_begin.size() + 33 * nodes.size() + 16 * leaves.size());
  for (char c : {'P', 'T', 'F', 'R'}) b.push_back(static_cast<std::uint8_t>(c));
  put_u32(b, kBlobVersion);
  put_u32(b, num_trees());
  put_u32(b, static_cast<std::uint32_t>(nodes.size()));
  put_u32(b, num_leaves());
  put_u32(b, num_joints);
  for (std::uint32_t t : tree_begin) put_u32(b, t);
  for (const ForestNode& n : nodes) {
    std::int16_t q[6];
    const bool grid = offsets_on_grid(n, q);
    b.push_back(grid ? static_cast<std::uint8_t>(n.kind | kGridBit) : n.kind);
    if (grid) {
      for (std::int16_t x : q) put_i16(b, x);
      put_f32(b, n.threshold);
    } else if (!n.is_leaf()) {
      for (float f : n.delta1) put_f32(b, f);
      for (float f : n.delta2) put_f32(b, f);
      put_f32(b, n.threshold);
    }
    put_u32(b, n.right);
  }
  for (const LeafVote& l : leaves) {
    for (float f : l.offset) put_f32(b, f);
    put_f32(b, l.weight);
  }
  return b;
}

Forest Forest::deserialize(const std::uint8_t* data, std::size_t size) {
  if (data == nullptr || size < 28 || std::memcmp(data, "PTFR", 4) != 0) {
    throw Error("forest blob: bad magic or too short");
  }
  Reader r{data + 4, size - 4};
  const std::uint32_t version = r.u32();
  if (version < 1 || version > kBlobVersion)
    throw Error("forest blob: unsupported version " + std::to_string(version));
  const std::uint32_t nt = r.u32(), nn = r.u32(), nl = r.u32(), nj = r.u32();
  if (nt == 0 || nj == 0 || nj > 64) throw Error("forest blob: bad tree or joint count");
  const std::uint64_t votes = 16ull * nl * nj;
  const std::uint64_t fixed = 4ull * (nt + 1) + votes;
  if (version == 1 ? fixed + 36ull * nn != r.left
                   : fixed + 5ull * nn > r.left || fixed + 33ull * nn < r.left)
    throw Error("forest blob: size does not match its header");
  Forest f;
  f.num_joints = nj;
  f.tree_begin.resize(nt + 1);
  for (auto& t : f.tree_begin) t = r.u32();
  f.nodes.resize(nn);
  for (ForestNode& n : f.nodes) {
    n = ForestNode{};
    if (version == 1) {
      for (float& x : n.delta1) x = r.f32();
      for (float& x : n.delta2) x = r.f32();
      n.threshold = r.f32();
      n.right = r.u32();
      n.kind = static_cast<std::uint8_t>(r.u32() & 0xFF);
      continue;
    }
    n.kind = r.u8();
    if (version >= 3 && !n.is_leaf() && (n.kind & kGridBit) != 0) {
      n.kind = static_cast<std::uint8_t>(n.kind & ~kGridBit);
      float* d[6] = {&n.delta1[0], &n.delta1[1], &n.delta1[2],
                     &n.delta2[0], &n.delta2[1], &n.delta2[2]};
      for (float* x : d) *x = static_cast<float>(r.i16()) * kOffsetGridMm;
      n.threshold = r.f32();
    } else if (!n.is_leaf()) {
      for (float& x : n.delta1) x = r.f32();
      for (float& x : n.delta2) x = r.f32();
      n.threshold = r.f32();
    }
    n.right = r.u32();
  }
  if (r.left != votes) throw Error("forest blob: size does not match its nodes");
  f.leaves.resize(static_cast<std::size_t>(nl) * nj);
  for (LeafVote& l : f.leaves) {
    for (float& x : l.offset) x = r.f32();
    l.weight = r.f32();
  }
  if (!f.view().validate()) throw Error("forest blob: structure fails validation");
  return f;
}

void Forest::save(const std::string& path) const {
  const std::vector<std::uint8_t> b = serialize();
  std::ofstream out(path, std::ios::binary);
  if (!out) throw Error(path + ": cannot open for writing");
  out.write(reinterpret_cast<const char*>(b.data()), static_cast<std::streamsize>(b.size()));
  if (!out) throw Error(path + ": write failed");
}

Forest Forest::load(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  if (!in) throw Error(path + ": cannot open");
  const std::vector<std::uint8_t> b((std::istreambuf_iterator<char>(in)),
                                    std::istreambuf_iterator<char>());
  try {
    return deserialize(b.data(), b.size());
  } catch (const Error& e) {
    throw Error(path + ": " + e.what());
  }
}

Forest train_forest(const ForestTrainSet& set, SplitFeatures kind, const ForestTrainParams& params,
                    const ForestProgress& progress, ForestTrainStats* stats) {
  if (kind != SplitFeatures::kNormal && kind != SplitFeatures::kDepth &&
      kind != SplitFeatures::kMixed && kind != SplitFeatures::kDirection &&
      kind != SplitFeatures::kDirectionDepth)
    throw Error("train_forest: unknown split features");
  if (!(params.mixed_depth_fraction >= 0.0f && params.mixed_depth_fraction <= 1.0f))
    throw Error("train_forest: mixed_depth_fraction must be in [0, 1]");
  if (!(params.offset_grid >= 0.0f && params.offset_grid <= params.offset_range))
    throw Error("train_forest: offset_grid must be in [0, offset_range]");
  if (set.samples.empty()) throw Error("train_forest: no samples");
  if (set.num_joints < 1 || set.num_joints > 64)
    throw Error("train_forest: num_joints out of [1, 64]");
  if (set.targets.size() != set.samples.size() * 3 * static_cast<std::size_t>(set.num_joints)) {
    throw Error("train_forest: targets must hold samples * num_joints * 3 floats");
  }
  if (set.samples.size() > std::numeric_limits<std::uint32_t>::max() / 2) {
    throw Error("train_forest: too many samples");
  }
  if (params.num_trees < 1) throw Error("train_forest: num_trees must be >= 1");
  if (params.candidate_features < 1) throw Error("train_forest: candidate_features must be >= 1");
  if (!(params.leaf_bandwidth > 0.0f)) throw Error("train_forest: leaf_bandwidth must be > 0");
  for (std::size_t c = 0; c < set.contexts.size(); ++c) {
    const bool normal_ok =
        kind == SplitFeatures::kDepth || set.contexts[c].ok(FeatureKind::kNormalDifference);
    const bool depth_ok = kind == SplitFeatures::kNormal || kind == SplitFeatures::kDirection ||
                          set.contexts[c].ok(FeatureKind::kDepthDifference);
    if (!normal_ok || !depth_ok) {
      throw Error("train_forest: context " + std::to_string(c) + " unusable for the " +
                  split_features_name(kind) + " features");
    }
  }
  for (std::size_t i = 0; i < set.samples.size(); ++i) {
    const ForestSample& s = set.samples[i];
    if (s.context >= set.contexts.size()) {
      throw Error("train_forest: sample " + std::to_string(i) + " names a missing context");
    }
    if (!s.p.allFinite() || !s.R.allFinite()) {
      throw Error("train_forest: sample " + std::to_string(i) + " has a non-finite point or frame");
    }
  }
  for (float t : set.targets) {
    if (!std::isfinite(t)) throw Error("train_forest: non-finite target offset");
  }
  Trainer tr(set, kind, params, progress);
  return tr.run(stats);
}

}  // namespace palmtree::train
