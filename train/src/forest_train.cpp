#include <palmtree/flat_forest.h>
#include <palmtree/meanshift.h>
#include <palmtree/train/comm.h>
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
#include "train_util.h"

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

// A sample of one tree: its index in the set and its key, a hash of its global id (and of its
// copy number under bagging). Every random choice about samples is made on keys, never on
// positions, so it is the same for any split of the samples into ranks and any order.
struct Item {
  std::uint32_t s;
  std::uint64_t key;
};

// A node of the level being built.
struct Open {
  std::uint32_t tree;
  std::int32_t node;
  std::uint32_t begin, end;  // this rank's items, in the tree's item array
  int depth;
  std::uint64_t seed;
  std::int64_t n = 0;  // samples over every rank
};

// A split node's search, the same on every rank.
struct Search {
  std::size_t open;              // index into the level's open nodes
  std::vector<ForestNode> cand;  // C candidate features
  std::vector<float> thr;        // C * T thresholds (sorted, distinct; tail unused)
  std::vector<std::uint8_t> nt;  // per candidate: thresholds in use
  double p = 1.0;                // subsample probability
  std::size_t stats_at = 0;      // offset into the batch's statistics (reduced nodes)
  // Gathered, not reduced: each rank sends its subsample's bins and offsets to the owner rank,
  // which sums them into the same integers and shares its decision (cheaper for small nodes).
  bool gather = false;
  int owner = 0;
};

// Split statistics are integers: offsets in steps of 1/64 mm, so that their sums over any
// partition of the samples, in any order, are exactly the same.
constexpr float kStatScale = 64.0f;
constexpr float kMaxTargetMm = 4096.0f;
// A batch of split nodes reduces at most this many statistics at once (512 KiB; a node with
// more is a batch of its own): more would
// cost memory on every rank (the batch and MPI's own buffers of its size) for no speed.
constexpr std::size_t kBatchStats = std::size_t{1} << 16;
// Leaves are made in batches whose samples (over every rank) take at most this many bytes.
constexpr std::size_t kBatchLeafBytes = std::size_t{1} << 20;
// Gathered split searches are batched up to about this many bytes sent per rank (512 KiB).
constexpr std::size_t kBatchGatherBytes = std::size_t{1} << 19;

double unit(std::uint64_t k) { return static_cast<double>(k >> 11) * 0x1p-53; }

// Bytes of the wire formats (host order: every rank runs the same build on one architecture).
template <typename T>
void put(std::vector<std::uint8_t>& b, const T& v) {
  const auto* p = reinterpret_cast<const std::uint8_t*>(&v);
  b.insert(b.end(), p, p + sizeof(T));
}
template <typename T>
T get(const std::uint8_t*& p) {
  T v;
  std::memcpy(&v, p, sizeof(T));
  p += sizeof(T);
  return v;
}

class Trainer {
 public:
  Trainer(const ForestTrainSet& set, SplitFeatures kind, const ForestTrainParams& p,
          const ForestProgress& progress, Comm& comm)
      : set_(set),
        kind_(kind),
        P_(p),
        progress_(progress),
        comm_(comm),
        K_(set.num_joints),
        D_(3 * set.num_joints),
        T_(std::max(1, p.thresholds_per_feature)),
        C_(p.candidate_features) {
    threads_ =
        P_.num_threads > 0 ? P_.num_threads : static_cast<int>(std::thread::hardware_concurrency());
    threads_ = std::max(1, threads_);
  }

  Forest run(ForestTrainStats* stats) {
    const auto t0 = std::chrono::steady_clock::now();
    std::vector<Open> open;
    for (int t = 0; t < P_.num_trees; ++t) {
      trees_.emplace_back();
      items_.emplace_back(tree_items(t));
      trees_.back().emplace_back();
      open.push_back(Open{static_cast<std::uint32_t>(t), 0, 0,
                          static_cast<std::uint32_t>(items_.back().size()), 0,
                          split_mix2(P_.seed, 1000003ull * (t + 1))});
    }
    {
      std::int64_t n = 0;
      for (const auto& it : items_) n += static_cast<std::int64_t>(it.size());
      comm_.allreduce_sum(&n, 1);
      total_ = static_cast<std::size_t>(n);
    }
    while (!open.empty()) open = level(open);
    std::int64_t ev = static_cast<std::int64_t>(evals_);
    comm_.allreduce_sum(&ev, 1);
    Forest f = assemble();
    if (stats) {
      stats->nodes = f.nodes.size();
      stats->leaves = f.num_leaves();
      stats->depth_reached = depth_reached_;
      stats->feature_evaluations = static_cast<double>(ev);
      stats->seconds = std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
      stats->threads = threads_;
      stats->ranks = comm_.size();
      stats->allreduce_calls = comm_.stats().allreduce_calls;
      stats->allreduce_bytes = comm_.stats().allreduce_bytes;
    }
    return f;
  }

 private:
  std::uint64_t id(std::size_t s) const { return set_.ids.empty() ? s : set_.ids[s]; }

  // The tree's items: every sample, a subset (sample_fraction), or a Poisson bootstrap (each
  // sample's copies drawn from its id: the same replicate however the samples are sharded).
  std::vector<Item> tree_items(int t) const {
    const std::uint64_t ts = split_mix2(P_.seed, 0x7EE5ull + static_cast<std::uint64_t>(t));
    const double frac = std::min(P_.sample_fraction, 1.0f);
    std::vector<Item> out;
    out.reserve(set_.samples.size());
    for (std::size_t s = 0; s < set_.samples.size(); ++s) {
      const std::uint64_t key = split_mix2(id(s), ts);
      if (P_.bootstrap) {
        // Poisson(frac) copies by inversion of its distribution function.
        double u = unit(split_mix2(key, 0xB007ull)), pk = std::exp(-frac), cdf = pk;
        int copies = 0;
        while (u > cdf && copies < 16) {
          ++copies;
          pk *= frac / copies;
          cdf += pk;
        }
        for (int c = 0; c < copies; ++c)
          out.push_back(Item{static_cast<std::uint32_t>(s), split_mix2(key, c + 1)});
      } else if (frac >= 1.0 || unit(split_mix2(key, 0xF4ACull)) < frac) {
        out.push_back(Item{static_cast<std::uint32_t>(s), key});
      }
    }
    return out;
  }

  const float* target(std::uint32_t s) const {
    return set_.targets.data() + static_cast<std::size_t>(s) * D_;
  }
  float feature(std::uint32_t s, const ForestNode& n) const {
    const ForestSample& x = set_.samples[s];
    return evaluate_feature(set_.contexts[x.context], static_cast<FeatureKind>(n.kind), x.p, x.R,
                            n.delta1, n.delta2);
  }

  // The node's candidate features, drawn from its seed.
  std::vector<ForestNode> candidates(std::uint64_t seed) const {
    SplitRng rng(seed);
    const float r = P_.offset_range;
    const float grid = P_.offset_grid;
    // The nearest grid point (q * grid, exact in float for a power-of-two grid).
    auto on_grid = [grid](float d) {
      return grid > 0.0f ? std::nearbyint(d / grid) * grid + 0.0f : d;  // + 0: no -0
    };
    std::vector<ForestNode> out(static_cast<std::size_t>(C_));
    for (ForestNode& cand : out) {
      cand = ForestNode{};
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
    }
    return out;
  }

  std::uint32_t min_leaf() const {
    return static_cast<std::uint32_t>(std::max(1, P_.min_samples_leaf));
  }
  std::size_t stats_per_node() const {
    return static_cast<std::size_t>(C_) * (T_ + 1) * (D_ + 1) + 1;
  }

  // One level of every tree: returns the next level's nodes.
  std::vector<Open> level(std::vector<Open>& open) {
    // --- the nodes' sizes over every rank ------------------------------------------------
    {
      std::vector<std::int64_t> n(open.size());
      for (std::size_t i = 0; i < open.size(); ++i) n[i] = open[i].end - open[i].begin;
      comm_.allreduce_sum(n.data(), n.size());
      for (std::size_t i = 0; i < open.size(); ++i) open[i].n = n[i];
    }
    for (const Open& o : open) depth_reached_ = std::max(depth_reached_, o.depth);
    std::vector<std::size_t> leaves, splits;
    for (std::size_t i = 0; i < open.size(); ++i) {
      const Open& o = open[i];
      if (o.depth >= P_.max_depth || o.n < 2 * static_cast<std::int64_t>(min_leaf()))
        leaves.push_back(i);
      else
        splits.push_back(i);
    }
    // --- split search, in batches of nodes --------------------------------------------------
    std::vector<char> is_split(open.size(), 0);
    std::vector<ForestNode> best(open.size());
    const std::size_t per = stats_per_node();
    const int R = comm_.size();
    const std::size_t rec = static_cast<std::size_t>(C_) + 4 * static_cast<std::size_t>(D_);
    std::size_t b0 = 0;
    while (b0 < splits.size()) {
      std::vector<Search> sr;
      std::size_t reduced = 0, gathered = 0;  // bytes per rank
      while (b0 < splits.size() &&
             (sr.empty() || (reduced < 8 * kBatchStats && gathered < kBatchGatherBytes))) {
        Search s;
        s.open = splits[b0++];
        const double m = std::min<double>(
            static_cast<double>(open[s.open].n),
            static_cast<double>(std::max(2 * P_.min_samples_leaf, P_.max_split_samples)));
        // Per rank: a gathered node sends about m / R records; a reduced one moves its
        // statistics about twice (an allreduce).
        const double g = m * static_cast<double>(rec) / R;
        s.gather = R > 1 && g < 2.0 * 8.0 * static_cast<double>(per);
        if (s.gather) {
          s.owner = static_cast<int>(gather_count_++ % static_cast<std::uint64_t>(R));
          gathered += static_cast<std::size_t>(g);
        } else {
          s.stats_at = reduced / 8;
          reduced += 8 * per;
        }
        sr.push_back(std::move(s));
      }
      search(open, sr, is_split, best);
    }
    for (std::size_t i : splits)
      if (!is_split[i]) leaves.push_back(i);
    std::sort(leaves.begin(), leaves.end());
    // In batches of at most kBatchLeafBytes of gathered samples (every rank knows the sizes).
    {
      const std::size_t L = static_cast<std::size_t>(std::max(1, P_.max_leaf_samples));
      const std::size_t rec = 8 + 4 * static_cast<std::size_t>(D_);
      std::size_t b0 = 0;
      while (b0 < leaves.size()) {
        std::size_t b1 = b0, bytes = 0;
        while (b1 < leaves.size() && (b1 == b0 || bytes < kBatchLeafBytes)) {
          bytes += std::min(static_cast<std::size_t>(open[leaves[b1]].n), L) * rec;
          ++b1;
        }
        make_leaves(open,
                    std::vector<std::size_t>(leaves.begin() + static_cast<std::ptrdiff_t>(b0),
                                             leaves.begin() + static_cast<std::ptrdiff_t>(b1)));
        b0 = b1;
      }
    }
    // --- partition this rank's items and open the children --------------------------------
    std::vector<std::uint32_t> lo(open.size(), 0);
    detail::parallel_for(splits.size(), threads_, [&](std::size_t j, int) {
      const std::size_t i = splits[j];
      if (!is_split[i]) return;
      const Open& o = open[i];
      Item* it = items_[o.tree].data() + o.begin;
      const std::uint32_t n = o.end - o.begin;
      std::uint32_t l = 0;
      for (std::uint32_t k = 0; k < n; ++k)
        if (feature(it[k].s, best[i]) < best[i].threshold) std::swap(it[l++], it[k]);
      lo[i] = l;
    });
    std::vector<Open> next;
    for (std::size_t i : splits) {
      if (!is_split[i]) continue;
      const Open& o = open[i];
      auto& nodes = trees_[o.tree];
      const auto left_id = static_cast<std::int32_t>(nodes.size());
      nodes.emplace_back();
      const auto right_id = static_cast<std::int32_t>(nodes.size());
      nodes.emplace_back();
      TmpNode& node = nodes[static_cast<std::size_t>(o.node)];
      node.leaf = false;
      node.split = best[i];
      node.left = left_id;
      node.right = right_id;
      next.push_back(
          Open{o.tree, left_id, o.begin, o.begin + lo[i], o.depth + 1, split_mix2(o.seed, 1)});
      next.push_back(
          Open{o.tree, right_id, o.begin + lo[i], o.end, o.depth + 1, split_mix2(o.seed, 2)});
    }
    return next;
  }

  // The split search of a batch of nodes: thresholds from pivot samples (the T smallest node
  // keys over every rank among those below 2T / n), then integer statistics per candidate and
  // threshold bin, summed over the ranks (reduced nodes) or on the node's owner (gathered
  // ones); every rank gets the same best split.
  void search(const std::vector<Open>& open, std::vector<Search>& sr, std::vector<char>& is_split,
              std::vector<ForestNode>& best) {
    const int T = T_, C = C_, D = D_;
    // Local pivot candidates: this rank's (up to T) smallest node keys below 2T / n, with their
    // C feature values.
    std::vector<std::vector<std::uint8_t>> piv(sr.size());
    detail::parallel_for(sr.size(), threads_, [&](std::size_t j, int) {
      Search& s = sr[j];
      const Open& o = open[s.open];
      s.cand = candidates(o.seed);
      const Item* it = items_[o.tree].data() + o.begin;
      const std::uint32_t n = o.end - o.begin;
      // Candidates: node keys below 2 T / n (about 2 T over every rank, however many ranks),
      // of which the T smallest over every rank become the pivots.
      const double tau =
          std::min(1.0, 2.0 * T / static_cast<double>(std::max<std::int64_t>(1, o.n)));
      std::vector<std::pair<std::uint64_t, std::uint32_t>> keys;
      for (std::uint32_t k = 0; k < n; ++k) {
        const std::uint64_t nk = split_mix2(it[k].key, o.seed);
        if (tau >= 1.0 || unit(nk) < tau) keys.emplace_back(nk, it[k].s);
      }
      const std::size_t np = std::min<std::size_t>(keys.size(), static_cast<std::size_t>(T));
      std::partial_sort(keys.begin(), keys.begin() + static_cast<std::ptrdiff_t>(np), keys.end());
      auto& b = piv[j];
      put(b, static_cast<std::uint32_t>(np));
      for (std::size_t k = 0; k < np; ++k) {
        put(b, keys[k].first);
        for (const ForestNode& c : s.cand) put(b, feature(keys[k].second, c));
      }
    });
    std::vector<std::uint8_t> mine;
    for (const auto& b : piv) mine.insert(mine.end(), b.begin(), b.end());
    std::vector<std::size_t> off;
    const std::vector<std::uint8_t> all = comm_.allgather(mine, off);
    // Merge: per node, the global T smallest keys; thresholds: their values, sorted, distinct.
    {
      std::vector<const std::uint8_t*> at(off.size() - 1);
      for (std::size_t r = 0; r + 1 < off.size(); ++r) at[r] = all.data() + off[r];
      const std::size_t rec = 8 + 4 * static_cast<std::size_t>(C);
      for (Search& s : sr) {
        std::vector<std::pair<std::uint64_t, const std::uint8_t*>> cands;
        for (auto& p : at) {
          const std::uint32_t np = get<std::uint32_t>(p);
          for (std::uint32_t k = 0; k < np; ++k) {
            const std::uint8_t* q = p;
            cands.emplace_back(get<std::uint64_t>(q), q);
            p += rec;
          }
        }
        std::sort(cands.begin(), cands.end(),
                  [](const auto& a, const auto& b) { return a.first < b.first; });
        const std::size_t np = std::min<std::size_t>(cands.size(), static_cast<std::size_t>(T));
        s.thr.assign(static_cast<std::size_t>(C) * T, 0.0f);
        s.nt.assign(static_cast<std::size_t>(C), 0);
        for (int c = 0; c < C; ++c) {
          float* t = s.thr.data() + static_cast<std::size_t>(c) * T;
          for (std::size_t k = 0; k < np; ++k)
            std::memcpy(&t[k], cands[k].second + 4 * static_cast<std::size_t>(c), 4);
          if (P_.compact_grid) {
            // On the compact grid before the statistics, so the split the stats choose is the
            // one the partition and the model file apply.
            const float g = s.cand[static_cast<std::size_t>(c)].kind ==
                                    static_cast<std::uint8_t>(FeatureKind::kDepthDifference)
                                ? kDepthThresholdGridMm
                                : kNormalThresholdGrid;
            for (std::size_t k = 0; k < np; ++k) t[k] = snap_to_grid(t[k], g);
          }
          std::sort(t, t + np);
          s.nt[static_cast<std::size_t>(c)] = static_cast<std::uint8_t>(std::unique(t, t + np) - t);
        }
        const Open& o = open[s.open];
        const double m = std::min<double>(
            static_cast<double>(o.n),
            static_cast<double>(std::max(2 * P_.min_samples_leaf, P_.max_split_samples)));
        s.p = m / static_cast<double>(o.n);
      }
    }
    // Local statistics of the subsample: node keys below p.
    const std::size_t per = stats_per_node();
    std::size_t nreduce = 0;
    for (const Search& s : sr) nreduce += s.gather ? 0 : 1;
    std::vector<std::int64_t> stats(nreduce * per, 0);
    struct Sub {
      std::vector<std::uint32_t> s;
      std::vector<std::int64_t> q;     // D per sample
      std::vector<std::uint8_t> bins;  // gathered nodes: C per sample
      std::int64_t sq = 0;
    };
    std::vector<Sub> sub(sr.size());
    detail::parallel_for(sr.size(), threads_, [&](std::size_t j, int) {
      const Search& s = sr[j];
      const Open& o = open[s.open];
      const Item* it = items_[o.tree].data() + o.begin;
      Sub& u = sub[j];
      std::int64_t sq = 0;
      for (std::uint32_t k = 0; k < o.end - o.begin; ++k) {
        if (s.p < 1.0 && !(unit(split_mix2(it[k].key, o.seed)) < s.p)) continue;
        u.s.push_back(it[k].s);
        const float* t = target(it[k].s);
        for (int d = 0; d < D; ++d) {
          const std::int64_t q = static_cast<std::int64_t>(std::llround(t[d] * kStatScale));
          u.q.push_back(q);
          sq += q * q;
        }
      }
      u.sq = sq;
      if (s.gather)
        u.bins.resize(u.s.size() * static_cast<std::size_t>(C));
      else
        stats[s.stats_at + per - 1] = sq;
    });
    // Work units: (node, candidate).
    const std::size_t units = sr.size() * static_cast<std::size_t>(C);
    std::atomic<std::uint64_t> ev{0};
    detail::parallel_for(units, threads_, [&](std::size_t w, int) {
      const std::size_t j = w / static_cast<std::size_t>(C);
      const int c = static_cast<int>(w % static_cast<std::size_t>(C));
      const Search& s = sr[j];
      const Sub& u = sub[j];
      const ForestNode& cand = s.cand[static_cast<std::size_t>(c)];
      const float* thr = s.thr.data() + static_cast<std::size_t>(c) * T;
      const int nt = s.nt[static_cast<std::size_t>(c)];
      if (s.gather) {
        std::uint8_t* out = sub[j].bins.data() + c;
        for (std::size_t k = 0; k < u.s.size(); ++k) {
          const float v = feature(u.s[k], cand);
          int b = 0;
          for (int i = 0; i < nt; ++i) b += thr[i] <= v;
          out[k * static_cast<std::size_t>(C)] = static_cast<std::uint8_t>(b);
        }
        ev += u.s.size();
        return;
      }
      std::int64_t* bins =
          stats.data() + s.stats_at + static_cast<std::size_t>(c) * (T + 1) * (D + 1);
      for (std::size_t k = 0; k < u.s.size(); ++k) {
        const float v = feature(u.s[k], cand);
        int b = 0;
        for (int i = 0; i < nt; ++i) b += thr[i] <= v;
        std::int64_t* bin = bins + static_cast<std::size_t>(b) * (D + 1);
        bin[0] += 1;
        const std::int64_t* q = u.q.data() + k * static_cast<std::size_t>(D);
        for (int d = 0; d < D; ++d) bin[1 + d] += q[d];
      }
      ev += u.s.size();
    });
    evals_ += ev.load();
    // Gathered nodes: every rank's subsample records to the node's owner.
    const int R = comm_.size();
    if (nreduce < sr.size()) {
      std::vector<std::vector<std::uint8_t>> send(static_cast<std::size_t>(R));
      for (std::size_t j = 0; j < sr.size(); ++j) {
        if (!sr[j].gather) continue;
        const Sub& u = sub[j];
        auto& b = send[static_cast<std::size_t>(sr[j].owner)];
        put(b, static_cast<std::uint32_t>(j));
        put(b, static_cast<std::uint32_t>(u.s.size()));
        put(b, u.sq);
        for (std::size_t k = 0; k < u.s.size(); ++k) {
          b.insert(b.end(), u.bins.begin() + static_cast<std::ptrdiff_t>(k * C),
                   u.bins.begin() + static_cast<std::ptrdiff_t>((k + 1) * C));
          for (int d = 0; d < D; ++d)
            put(b, static_cast<std::int32_t>(u.q[k * static_cast<std::size_t>(D) + d]));
        }
      }
      sub.clear();
      const std::vector<std::vector<std::uint8_t>> recv = comm_.alltoall(send);
      send.clear();
      // Per owned node, its records from each rank (parsed in place).
      struct Part {
        const std::uint8_t* p;
        std::uint32_t n;
        std::int64_t sq;
      };
      std::vector<std::vector<Part>> parts(sr.size());
      for (const auto& b : recv) {
        const std::uint8_t* p = b.data();
        const std::uint8_t* end = p + b.size();
        const std::size_t rec = static_cast<std::size_t>(C) + 4 * static_cast<std::size_t>(D);
        while (p < end) {
          const std::uint32_t j = get<std::uint32_t>(p);
          const std::uint32_t n = get<std::uint32_t>(p);
          const std::int64_t sq = get<std::int64_t>(p);
          parts[j].push_back(Part{p, n, sq});
          p += n * rec;
        }
      }
      std::vector<std::size_t> mine;
      for (std::size_t j = 0; j < sr.size(); ++j)
        if (sr[j].gather && sr[j].owner == comm_.rank()) mine.push_back(j);
      // Each owned node: its statistics in a per-thread scratch, then its decision.
      std::vector<std::vector<std::int64_t>> scratch(static_cast<std::size_t>(threads_));
      detail::parallel_for(mine.size(), threads_, [&](std::size_t x, int th) {
        const std::size_t j = mine[x];
        auto& st = scratch[static_cast<std::size_t>(th)];
        st.assign(per, 0);
        for (const Part& pt : parts[j]) {
          st[per - 1] += pt.sq;
          const std::uint8_t* p = pt.p;
          for (std::uint32_t k = 0; k < pt.n; ++k) {
            const std::uint8_t* bins = p;
            p += C;
            std::int64_t q[3 * 64];
            for (int d = 0; d < D; ++d) q[d] = get<std::int32_t>(p);
            for (int c = 0; c < C; ++c) {
              std::int64_t* bin =
                  st.data() + (static_cast<std::size_t>(c) * (T + 1) + bins[c]) * (D + 1);
              bin[0] += 1;
              for (int d = 0; d < D; ++d) bin[1 + d] += q[d];
            }
          }
        }
        decide(sr[j], open[sr[j].open], st.data(), is_split, best);
      });
    }
    sub.clear();
    if (nreduce) comm_.allreduce_sum(stats.data(), stats.size());
    // The best split of each reduced node, on every rank (the same integers, the same order:
    // the same decision; a gathered node's is its owner's, above).
    detail::parallel_for(sr.size(), threads_, [&](std::size_t j, int) {
      if (sr[j].gather) return;
      decide(sr[j], open[sr[j].open], stats.data() + sr[j].stats_at, is_split, best);
    });
    if (nreduce == sr.size()) return;
    // The owners' decisions on their gathered nodes, to every rank.
    std::vector<std::uint8_t> dec;
    for (std::size_t j = 0; j < sr.size(); ++j) {
      if (!sr[j].gather || sr[j].owner != comm_.rank()) continue;
      put(dec, static_cast<std::uint32_t>(j));
      put(dec, static_cast<std::uint8_t>(is_split[sr[j].open]));
      put(dec, best[sr[j].open]);
    }
    std::vector<std::size_t> doff;
    const std::vector<std::uint8_t> dall = comm_.allgather(dec, doff);
    const std::uint8_t* p = dall.data();
    const std::uint8_t* end = p + dall.size();
    while (p < end) {
      const std::uint32_t j = get<std::uint32_t>(p);
      is_split[sr[j].open] = static_cast<char>(get<std::uint8_t>(p));
      best[sr[j].open] = get<ForestNode>(p);
    }
  }

  // The best split of a node from its statistics st (stats_per_node() integers).
  void decide(const Search& s, const Open& o, const std::int64_t* st, std::vector<char>& is_split,
              std::vector<ForestNode>& best) const {
    const int T = T_, C = C_, D = D_;
    const std::size_t per = stats_per_node();
    std::vector<double> psum(static_cast<std::size_t>(D), 0.0), lsum(psum.size());
    std::int64_t m = 0;
    {
      // Parent totals from candidate 0's bins.
      for (int b = 0; b <= T; ++b) {
        const std::int64_t* bin = st + static_cast<std::size_t>(b) * (D + 1);
        m += bin[0];
        for (int d = 0; d < D; ++d) psum[static_cast<std::size_t>(d)] += bin[1 + d];
      }
    }
    if (m < 2) return;
    double pss = 0.0;
    for (double x : psum) pss += x * x;
    const double parent_sse = static_cast<double>(st[per - 1]) - pss / m;
    const std::int64_t min_side =
        std::max<std::int64_t>(1, static_cast<std::int64_t>(min_leaf()) * m / o.n);
    double best_gain = 0.0;
    bool have = false;
    for (int c = 0; c < C; ++c) {
      const std::int64_t* bins = st + static_cast<std::size_t>(c) * (T + 1) * (D + 1);
      const int nt = s.nt[static_cast<std::size_t>(c)];
      std::int64_t ln = 0;
      std::fill(lsum.begin(), lsum.end(), 0.0);
      for (int k = 0; k < nt; ++k) {
        const std::int64_t* bin = bins + static_cast<std::size_t>(k) * (D + 1);
        ln += bin[0];
        for (int d = 0; d < D; ++d) lsum[static_cast<std::size_t>(d)] += bin[1 + d];
        const std::int64_t rn = m - ln;
        if (ln < min_side || rn < min_side) continue;
        double lss = 0.0, rss = 0.0;
        for (int d = 0; d < D; ++d) {
          const double l = lsum[static_cast<std::size_t>(d)];
          lss += l * l;
          const double r = psum[static_cast<std::size_t>(d)] - l;
          rss += r * r;
        }
        const double gain = lss / ln + rss / rn - pss / m;
        if (gain > best_gain) {
          best_gain = gain;
          best[s.open] = s.cand[static_cast<std::size_t>(c)];
          best[s.open].threshold = s.thr[static_cast<std::size_t>(c) * T + k];
          have = true;
        }
      }
    }
    if (have && best_gain > 1e-9 * std::max(parent_sse, 1e-30)) is_split[s.open] = 1;
  }

  // The leaves of this level: each rank sends its share of a leaf's samples (its smallest leaf
  // keys, at most max_leaf_samples) to the leaf's owner rank, which takes the smallest over
  // every rank and finds the modes; then every rank gets every leaf's votes.
  void make_leaves(const std::vector<Open>& open, const std::vector<std::size_t>& leaves) {
    if (leaves.empty()) return;
    const int R = comm_.size();
    const std::size_t L = static_cast<std::size_t>(std::max(1, P_.max_leaf_samples));
    const std::size_t rec = 8 + 4 * static_cast<std::size_t>(D_);
    std::vector<std::vector<std::uint8_t>> part(leaves.size());
    detail::parallel_for(leaves.size(), threads_, [&](std::size_t j, int) {
      const Open& o = open[leaves[j]];
      const Item* it = items_[o.tree].data() + o.begin;
      const std::uint32_t n = o.end - o.begin;
      std::vector<std::pair<std::uint64_t, std::uint32_t>> keys(n);
      for (std::uint32_t k = 0; k < n; ++k)
        keys[k] = {split_mix2(it[k].key, o.seed ^ 0x1EAFull), it[k].s};
      const std::size_t take = std::min<std::size_t>(n, L);
      std::partial_sort(keys.begin(), keys.begin() + static_cast<std::ptrdiff_t>(take), keys.end());
      auto& b = part[j];
      b.reserve(8 + take * rec);
      put(b, static_cast<std::uint32_t>(j));
      put(b, static_cast<std::uint32_t>(take));
      for (std::size_t k = 0; k < take; ++k) {
        put(b, keys[k].first);
        const float* t = target(keys[k].second);
        const auto* p = reinterpret_cast<const std::uint8_t*>(t);
        b.insert(b.end(), p, p + 4 * static_cast<std::size_t>(D_));
      }
    });
    auto owner = [&](std::size_t j) { return static_cast<int>((leaf_count_ + j) % R); };
    std::vector<std::vector<std::uint8_t>> send(static_cast<std::size_t>(R));
    for (std::size_t j = 0; j < leaves.size(); ++j) {
      auto& s = send[static_cast<std::size_t>(owner(j))];
      s.insert(s.end(), part[j].begin(), part[j].end());
      part[j].clear();
      part[j].shrink_to_fit();
    }
    const std::vector<std::vector<std::uint8_t>> recv = comm_.alltoall(send);
    send.clear();
    // Owned leaves: their records from every rank.
    std::vector<std::vector<std::pair<std::uint64_t, const std::uint8_t*>>> got(leaves.size());
    for (const auto& b : recv) {
      const std::uint8_t* p = b.data();
      const std::uint8_t* end = p + b.size();
      while (p < end) {
        const std::uint32_t j = get<std::uint32_t>(p);
        const std::uint32_t n = get<std::uint32_t>(p);
        for (std::uint32_t k = 0; k < n; ++k) {
          const std::uint8_t* q = p;
          got[j].emplace_back(get<std::uint64_t>(q), q);
          p += rec;
        }
      }
    }
    std::vector<std::size_t> mine;
    for (std::size_t j = 0; j < leaves.size(); ++j)
      if (owner(j) == comm_.rank()) mine.push_back(j);
    std::vector<std::vector<std::uint8_t>> out(mine.size());
    detail::parallel_for(mine.size(), threads_, [&](std::size_t x, int) {
      const std::size_t j = mine[x];
      auto& g = got[j];
      std::sort(g.begin(), g.end(), [](const auto& a, const auto& b) { return a.first < b.first; });
      if (g.size() > L) g.resize(L);
      std::vector<float> t(g.size() * static_cast<std::size_t>(D_));
      for (std::size_t k = 0; k < g.size(); ++k)
        std::memcpy(t.data() + k * D_, g[k].second, 4 * static_cast<std::size_t>(D_));
      const std::vector<LeafVote> v = leaf_votes(t.data(), g.size());
      auto& b = out[x];
      put(b, static_cast<std::uint32_t>(j));
      const auto* p = reinterpret_cast<const std::uint8_t*>(v.data());
      b.insert(b.end(), p, p + sizeof(LeafVote) * v.size());
    });
    std::vector<std::uint8_t> mine_bytes;
    for (const auto& b : out) mine_bytes.insert(mine_bytes.end(), b.begin(), b.end());
    std::vector<std::size_t> off;
    const std::vector<std::uint8_t> all = comm_.allgather(mine_bytes, off);
    const std::uint8_t* p = all.data();
    const std::uint8_t* end = p + all.size();
    while (p < end) {
      const std::uint32_t j = get<std::uint32_t>(p);
      const Open& o = open[leaves[j]];
      TmpNode& node = trees_[o.tree][static_cast<std::size_t>(o.node)];
      node.leaf = true;
      node.votes.resize(static_cast<std::size_t>(K_));
      std::memcpy(node.votes.data(), p, sizeof(LeafVote) * node.votes.size());
      p += sizeof(LeafVote) * node.votes.size();
    }
    leaf_count_ += leaves.size();
    for (std::size_t i : leaves) done_ += static_cast<std::size_t>(open[i].n);
    if (progress_) progress_(done_, total_);
  }

  // Per joint: the mean-shift mode of the m offsets (in their key order) and its weight.
  std::vector<LeafVote> leaf_votes(const float* targets, std::size_t m) const {
    std::vector<LeafVote> out(static_cast<std::size_t>(K_));
    MeanShiftParams ms;
    ms.bandwidth = P_.leaf_bandwidth;
    ms.num_seeds = 8;
    ms.max_iterations = 30;
    ms.tolerance = 0.01f;
    std::vector<Vote> votes(m);
    const float h2 = P_.leaf_bandwidth * P_.leaf_bandwidth;
    for (int k = 0; k < K_; ++k) {
      for (std::size_t i = 0; i < m; ++i) {
        const float* t = targets + i * D_ + 3 * k;
        votes[i] = Vote{Eigen::Vector3f(t[0], t[1], t[2]), 1.0f};
      }
      if (m == 0) {
        out[static_cast<std::size_t>(k)] = LeafVote{{0.0f, 0.0f, 0.0f}, 0.0f};
        continue;
      }
      const MeanShiftResult r = mean_shift(votes.data(), static_cast<int>(m), ms);
      std::size_t near = 0;
      for (std::size_t i = 0; i < m; ++i) near += (votes[i].pos - r.mode).squaredNorm() <= h2;
      LeafVote& lv = out[static_cast<std::size_t>(k)];
      lv.offset[0] = r.mode.x();
      lv.offset[1] = r.mode.y();
      lv.offset[2] = r.mode.z();
      lv.weight = static_cast<float>(near) / static_cast<float>(m);
    }
    return out;
  }

  Forest assemble() {
    Forest f;
    f.num_joints = static_cast<std::uint32_t>(K_);
    f.tree_begin.push_back(0);
    for (auto& nodes : trees_) {
      // Iterative pre-order: the right child's index is patched once its subtree starts.
      struct Entry {
        std::int32_t tmp;
        std::int64_t parent;  // node whose `right` points here, or -1
      };
      std::vector<Entry> st{{0, -1}};
      while (!st.empty()) {
        const Entry it = st.back();
        st.pop_back();
        const std::uint32_t here = static_cast<std::uint32_t>(f.nodes.size());
        if (it.parent >= 0) f.nodes[static_cast<std::size_t>(it.parent)].right = here;
        const TmpNode& t = nodes[static_cast<std::size_t>(it.tmp)];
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
      nodes.clear();
      nodes.shrink_to_fit();
    }
    return f;
  }

  const ForestTrainSet& set_;
  SplitFeatures kind_;
  ForestTrainParams P_;
  const ForestProgress& progress_;
  Comm& comm_;
  int K_, D_, T_, C_;
  int threads_ = 1;
  std::vector<std::vector<TmpNode>> trees_;
  std::vector<std::vector<Item>> items_;
  std::size_t done_ = 0, total_ = 0, leaf_count_ = 0;
  std::uint64_t gather_count_ = 0;
  std::uint64_t evals_ = 0;
  int depth_reached_ = 0;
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
// Version 4 (written since 24 Dec 2026 for forests in pre-order with their leaves numbered in
// pre-order, as the trainer assembles them; any other forest is written as version 3): the
// structure is implicit, so a leaf is its tag byte alone and a split has no right child (the
// reader rebuilds both from the pre-order); a split whose threshold lies on its kind's compact
// grid (kNormalThresholdGrid, kDepthThresholdGridMm) has bit 6 of its tag set and the threshold
// as int16 steps; header flag bit 0: every vote on the compact grids, stored as int16 steps of
// kVoteGridMm and the weight as u16 k of k / kWeightGridSteps (8 bytes instead of 16). A forest
// of one joint trained on the grids: (15 + 1 + 8) / 2 = 12 bytes a node. Flag bit 1 (since 25
// Dec 2026; with bit 0): a classification forest of several joints whose every vote is (0, 0, 0)
// or (U, 0, 0) for one U (the gesture forest's), U as f32 after the flags and each vote as a
// u16, bit 15 its offset and bits 0-14 k (2 bytes instead of 8).
constexpr std::uint32_t kBlobVersion = 4;
constexpr std::uint8_t kGridBit = 0x80;
constexpr std::uint8_t kThresholdGridBit = 0x40;
constexpr std::uint32_t kVotesOnGrid = 1;
constexpr std::uint32_t kClassVotes = 2;

bool is_pos_zero(float v) {
  const float z = 0.0f;
  return std::memcmp(&v, &z, sizeof(float)) == 0;
}

// v as int16 steps of a power-of-two grid, bit for bit (no -0), or false.
bool on_grid(float v, float grid, std::int16_t* q) {
  const float x = v / grid;
  if (!(std::fabs(x) <= 32767.0f) || std::nearbyint(x) != x) return false;
  const float back = static_cast<float>(static_cast<int>(x)) * grid;
  if (std::memcmp(&back, &v, sizeof(float)) != 0) return false;
  *q = static_cast<std::int16_t>(x);
  return true;
}

float threshold_grid(std::uint8_t kind) {
  return kind == static_cast<std::uint8_t>(FeatureKind::kDepthDifference) ? kDepthThresholdGridMm
                                                                          : kNormalThresholdGrid;
}
}  // namespace

float class_vote_unit(const LeafVote* votes, std::size_t n, std::uint32_t joints) {
  if (joints < 2) return 0.0f;
  float u = 0.0f;
  for (std::size_t j = 0; j < n; ++j) {
    const LeafVote& l = votes[j];
    if (!is_pos_zero(l.offset[1]) || !is_pos_zero(l.offset[2])) return 0.0f;
    if (is_pos_zero(l.offset[0])) continue;
    if (!(l.offset[0] > 0.0f && l.offset[0] <= flat::kMaxVoteMm) || (u != 0.0f && l.offset[0] != u))
      return 0.0f;
    u = l.offset[0];
  }
  return u;
}

bool offsets_on_grid(const ForestNode& n, std::int16_t q[6]) {
  if (n.is_leaf()) return false;
  const float d[6] = {n.delta1[0], n.delta1[1], n.delta1[2], n.delta2[0], n.delta2[1], n.delta2[2]};
  for (int c = 0; c < 6; ++c)
    if (!on_grid(d[c], kOffsetGridMm, &q[c])) return false;  // bit for bit: a -0 is not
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
  // Version 4 when the structure is the implicit pre-order one.
  bool implicit = !nodes.empty();
  {
    std::uint32_t leaf = 0;
    for (std::uint32_t t = 0; implicit && t < num_trees(); ++t) {
      std::vector<std::uint32_t> pending;
      for (std::uint32_t i = tree_begin[t]; implicit && i < tree_begin[t + 1]; ++i) {
        const ForestNode& n = nodes[i];
        if (!n.is_leaf()) {
          pending.push_back(i);
          continue;
        }
        implicit = n.right == leaf++;
        if (i + 1 < tree_begin[t + 1]) {
          implicit = implicit && !pending.empty() && nodes[pending.back()].right == i + 1;
          if (!pending.empty()) pending.pop_back();
        }
      }
      implicit = implicit && pending.empty();
    }
    implicit = implicit && leaf == num_leaves();
  }
  if (implicit) {
    bool votes_grid = true;
    for (const LeafVote& l : leaves) {
      std::int16_t q = 0;
      for (float o : l.offset) votes_grid = votes_grid && on_grid(o, kVoteGridMm, &q);
      const float k = std::nearbyint(l.weight * kWeightGridSteps);
      votes_grid =
          votes_grid && k >= 0.f && k <= kWeightGridSteps && k / kWeightGridSteps == l.weight;
    }
    const float unit =
        votes_grid ? class_vote_unit(leaves.data(), leaves.size(), num_joints) : 0.0f;
    std::vector<std::uint8_t> b;
    b.reserve(28 + 4 * tree_begin.size() + 15 * nodes.size() + 8 * leaves.size());
    for (char c : {'P', 'T', 'F', 'R'}) b.push_back(static_cast<std::uint8_t>(c));
    put_u32(b, 4);
    put_u32(b, num_trees());
    put_u32(b, static_cast<std::uint32_t>(nodes.size()));
    put_u32(b, num_leaves());
    put_u32(b, num_joints);
    put_u32(b, (votes_grid ? kVotesOnGrid : 0) | (unit > 0.0f ? kClassVotes : 0));
    if (unit > 0.0f) put_f32(b, unit);
    for (std::uint32_t t : tree_begin) put_u32(b, t);
    for (const ForestNode& n : nodes) {
      if (n.is_leaf()) {
        b.push_back(n.kind);
        continue;
      }
      std::int16_t q[6], tq = 0;
      const bool grid = offsets_on_grid(n, q);
      const bool tgrid = on_grid(n.threshold, threshold_grid(n.kind), &tq);
      b.push_back(static_cast<std::uint8_t>(n.kind | (grid ? kGridBit : 0) |
                                            (tgrid ? kThresholdGridBit : 0)));
      if (grid) {
        for (std::int16_t x : q) put_i16(b, x);
      } else {
        for (float f : n.delta1) put_f32(b, f);
        for (float f : n.delta2) put_f32(b, f);
      }
      if (tgrid)
        put_i16(b, tq);
      else
        put_f32(b, n.threshold);
    }
    for (const LeafVote& l : leaves) {
      if (unit > 0.0f) {
        const auto k = static_cast<std::uint16_t>(std::nearbyint(l.weight * kWeightGridSteps));
        put_i16(b, static_cast<std::int16_t>(
                       static_cast<std::uint16_t>(k | (is_pos_zero(l.offset[0]) ? 0 : 0x8000))));
      } else if (votes_grid) {
        for (float o : l.offset) {
          std::int16_t q = 0;
          on_grid(o, kVoteGridMm, &q);
          put_i16(b, q);
        }
        put_i16(b, static_cast<std::int16_t>(
                       static_cast<std::uint16_t>(std::nearbyint(l.weight * kWeightGridSteps))));
      } else {
        for (float f : l.offset) put_f32(b, f);
        put_f32(b, l.weight);
      }
    }
    return b;
  }
  std::vector<std::uint8_t> b;
  b.reserve(24 + 4 * tree_begin.size() + 33 * nodes.size() + 16 * leaves.size());
  for (char c : {'P', 'T', 'F', 'R'}) b.push_back(static_cast<std::uint8_t>(c));
  put_u32(b, 3);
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

namespace {

// Version 4's body (after the counts): flags, tree_begin, tags and values in pre-order, votes.
Forest deserialize_v4(Reader& r, std::uint32_t nt, std::uint32_t nn, std::uint32_t nl,
                      std::uint32_t nj) {
  const std::uint32_t flags = r.u32();
  if ((flags & ~(kVotesOnGrid | kClassVotes)) != 0) throw Error("forest blob: unknown flags");
  const bool classes = (flags & kClassVotes) != 0;
  float unit = 0.0f;
  if (classes) {
    if ((flags & kVotesOnGrid) == 0 || nj < 2 || r.left < 4)
      throw Error("forest blob: class votes without grid votes or joints, or truncated");
    unit = r.f32();
    if (!(std::isfinite(unit) && unit > 0.0f && unit <= flat::kMaxVoteMm))
      throw Error("forest blob: class vote offset not in (0, 10000] mm");
  }
  const std::uint64_t vote_bytes = (classes                       ? 2ull
                                    : (flags & kVotesOnGrid) != 0 ? 8ull
                                                                  : 16ull) *
                                   nl * nj;
  if (4ull * (nt + 1) + nn + vote_bytes > r.left || nl > nn)
    throw Error("forest blob: size does not match its header");
  Forest f;
  f.num_joints = nj;
  f.tree_begin.resize(nt + 1);
  for (auto& t : f.tree_begin) t = r.u32();
  if (f.tree_begin[0] != 0 || f.tree_begin[nt] != nn)
    throw Error("forest blob: tree_begin must start at 0 and end at the node count");
  for (std::uint32_t t = 0; t < nt; ++t)
    if (!(f.tree_begin[t] < f.tree_begin[t + 1])) throw Error("forest blob: an empty tree");
  f.nodes.resize(nn);
  std::uint32_t leaf = 0;
  std::vector<std::uint32_t> pending;
  for (std::uint32_t t = 0; t < nt; ++t) {
    const std::uint32_t e = f.tree_begin[t + 1];
    for (std::uint32_t i = f.tree_begin[t]; i < e; ++i) {
      ForestNode& n = f.nodes[i];
      n = ForestNode{};
      const std::uint8_t tag = r.u8();
      if (tag == kLeafNode) {
        n.kind = kLeafNode;
        n.right = leaf++;
        if (leaf > nl) throw Error("forest blob: more leaves than its header says");
        if (i + 1 < e) {
          if (pending.empty()) throw Error("forest blob: nodes after the end of a tree");
          f.nodes[pending.back()].right = i + 1;
          pending.pop_back();
        }
        continue;
      }
      n.kind = static_cast<std::uint8_t>(tag & ~(kGridBit | kThresholdGridBit));
      if (n.kind > static_cast<std::uint8_t>(FeatureKind::kNormalDirection))
        throw Error("forest blob: unknown node kind");
      float* d[6] = {&n.delta1[0], &n.delta1[1], &n.delta1[2],
                     &n.delta2[0], &n.delta2[1], &n.delta2[2]};
      if ((tag & kGridBit) != 0)
        for (float* x : d) *x = static_cast<float>(r.i16()) * kOffsetGridMm;
      else
        for (float* x : d) *x = r.f32();
      n.threshold = (tag & kThresholdGridBit) != 0
                        ? static_cast<float>(r.i16()) * threshold_grid(n.kind)
                        : r.f32();
      pending.push_back(i);
      if (i + 1 == e) throw Error("forest blob: a tree ends in a split");
    }
    if (!pending.empty()) throw Error("forest blob: a split without its right child");
  }
  if (leaf != nl) throw Error("forest blob: fewer leaves than its header says");
  if (r.left != vote_bytes) throw Error("forest blob: size does not match its nodes");
  f.leaves.resize(static_cast<std::size_t>(nl) * nj);
  for (LeafVote& l : f.leaves) {
    if (classes) {
      const auto q = static_cast<std::uint16_t>(r.i16());
      l.offset[0] = (q & 0x8000) != 0 ? unit : 0.0f;
      l.offset[1] = l.offset[2] = 0.0f;
      l.weight = static_cast<float>(q & 0x7FFF) / kWeightGridSteps;
    } else if ((flags & kVotesOnGrid) != 0) {
      for (float& x : l.offset) x = static_cast<float>(r.i16()) * kVoteGridMm + 0.0f;
      l.weight = static_cast<float>(static_cast<std::uint16_t>(r.i16())) / kWeightGridSteps;
    } else {
      for (float& x : l.offset) x = r.f32();
      l.weight = r.f32();
    }
  }
  if (!f.view().validate()) throw Error("forest blob: structure fails validation");
  return f;
}

}  // namespace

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
  if (version == 4) return deserialize_v4(r, nt, nn, nl, nj);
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
                    const ForestProgress& progress, ForestTrainStats* stats, Comm* comm) {
  SerialComm serial;
  Comm& group = comm ? *comm : serial;
  if (kind != SplitFeatures::kNormal && kind != SplitFeatures::kDepth &&
      kind != SplitFeatures::kMixed && kind != SplitFeatures::kDirection &&
      kind != SplitFeatures::kDirectionDepth)
    throw Error("train_forest: unknown split features");
  if (!(params.mixed_depth_fraction >= 0.0f && params.mixed_depth_fraction <= 1.0f))
    throw Error("train_forest: mixed_depth_fraction must be in [0, 1]");
  if (!(params.offset_grid >= 0.0f && params.offset_grid <= params.offset_range))
    throw Error("train_forest: offset_grid must be in [0, offset_range]");
  if (set.samples.empty() && group.size() == 1) throw Error("train_forest: no samples");
  if (!set.ids.empty() && set.ids.size() != set.samples.size())
    throw Error("train_forest: ids must hold one id per sample");
  if (set.ids.empty() && !set.samples.empty() && group.size() > 1)
    throw Error("train_forest: samples sharded over ranks need their global ids");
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
    if (!(std::fabs(t) <= kMaxTargetMm))
      throw Error("train_forest: a target offset is beyond " + std::to_string(kMaxTargetMm) +
                  " (the split statistics' fixed-point range)");
  }
  if (params.thresholds_per_feature > 255)
    throw Error("train_forest: thresholds_per_feature must be <= 255");
  Trainer tr(set, kind, params, progress, group);
  Forest f = tr.run(stats);
  if (f.nodes.empty()) throw Error("train_forest: no samples");
  if (params.compact_grid) snap_leaves(f);
  return f;
}

float snap_to_grid(float v, float grid) {
  const float q = std::clamp(std::nearbyint(v / grid), -32767.0f, 32767.0f);
  return q * grid + 0.0f;  // + 0: -0 becomes +0, as the int16 steps give it back
}

void snap_leaves(Forest& f) {
  for (LeafVote& lv : f.leaves) {
    for (float& o : lv.offset) o = snap_to_grid(o, kVoteGridMm);
    lv.weight = std::nearbyint(lv.weight * kWeightGridSteps) / kWeightGridSteps;
  }
}

std::size_t merge_similar_leaves(Forest& f, float max_mm, bool compact) {
  const std::uint32_t J = f.num_joints;
  if (f.nodes.empty() || J == 0 || !(max_mm >= 0.f)) return 0;
  const float lim2 = max_mm * max_mm;
  Forest out;
  out.num_joints = J;
  out.tree_begin.push_back(0);
  std::size_t merged = 0;
  std::vector<LeafVote> votes(2 * J);
  // Writes the subtree at node i into `out` in pre-order; true when it came out as one leaf
  // (its votes the last J of out.leaves).
  auto emit = [&](auto&& self, std::uint32_t i) -> bool {
    const ForestNode& n = f.nodes[i];
    if (n.is_leaf()) {
      ForestNode leaf = n;
      leaf.right = static_cast<std::uint32_t>(out.leaves.size() / J);
      out.nodes.push_back(leaf);
      out.leaves.insert(out.leaves.end(),
                        f.leaves.begin() + static_cast<std::ptrdiff_t>(n.right) * J,
                        f.leaves.begin() + static_cast<std::ptrdiff_t>(n.right + 1) * J);
      return true;
    }
    const std::size_t at = out.nodes.size();
    out.nodes.push_back(n);
    const std::size_t left_leaves = out.leaves.size();
    const bool left = self(self, i + 1);
    const std::size_t right_at = out.nodes.size();
    const bool right = self(self, n.right);
    out.nodes[at].right = static_cast<std::uint32_t>(right_at);
    if (!left || !right) return false;
    // Both children leaves: their votes are the last 2 J.
    const LeafVote* a = out.leaves.data() + left_leaves;
    const LeafVote* b = a + J;
    for (std::uint32_t j = 0; j < J; ++j) {
      float d2 = 0.f;
      for (int c = 0; c < 3; ++c)
        d2 += (a[j].offset[c] - b[j].offset[c]) * (a[j].offset[c] - b[j].offset[c]);
      if (!(d2 <= lim2)) return false;
    }
    for (std::uint32_t j = 0; j < J; ++j) {
      const float wa = a[j].weight, wb = b[j].weight, w = wa + wb;
      LeafVote& v = votes[j];
      for (int c = 0; c < 3; ++c)
        v.offset[c] = w > 0.f ? (wa * a[j].offset[c] + wb * b[j].offset[c]) / w
                              : 0.5f * (a[j].offset[c] + b[j].offset[c]);
      v.weight = 0.5f * w;
    }
    // The split becomes the leaf: drop its children, append the merged votes.
    out.nodes.resize(at + 1);
    out.leaves.resize(left_leaves);
    ForestNode leaf{};
    leaf.kind = kLeafNode;
    leaf.right = static_cast<std::uint32_t>(left_leaves / J);
    out.nodes[at] = leaf;
    out.leaves.insert(out.leaves.end(), votes.begin(), votes.begin() + J);
    ++merged;
    return true;
  };
  for (std::uint32_t t = 0; t < f.num_trees(); ++t) {
    emit(emit, f.tree_begin[t]);
    out.tree_begin.push_back(static_cast<std::uint32_t>(out.nodes.size()));
  }
  if (compact) snap_leaves(out);
  f = std::move(out);
  return merged;
}

}  // namespace palmtree::train
