// The .ptn verifier: corrupt, truncated and hostile files get a clear status and message, never
// a crash or an out-of-bounds read (run under ASan: build/tree-asan).
#include <palmtree/crc32c.h>
#include <palmtree/normal_tree.h>
#include <palmtree/train/normal_tree_train.h>

#include <catch2/catch.hpp>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <fstream>
#include <limits>
#include <string>
#include <vector>

using namespace palmtree;
using namespace palmtree::train;

namespace {

// A complete tree of the given depth with varied (valid) offsets and thresholds.
void build(NormalTreeModel& m, int depth, int d, std::uint32_t* counter) {
  const std::size_t pos = m.nodes.size();
  m.nodes.push_back(NormalTreeNode{});
  if (d == depth) {
    const std::uint32_t leaf = static_cast<std::uint32_t>(m.leaf_count());
    const float a = 0.37f * static_cast<float>(leaf);
    float n[3];
    ntrain::angles_to_normal(0.2 + 0.1 * (leaf % 7), a, n);
    m.leaves.insert(m.leaves.end(), n, n + 3);
    m.nodes[pos].threshold = 0.0f;
    m.nodes[pos].child = ntree::kLeafFlag | leaf;
    return;
  }
  const std::uint32_t k = (*counter)++;
  build(m, depth, d + 1, counter);
  const std::size_t right = m.nodes.size();
  build(m, depth, d + 1, counter);
  NormalTreeNode& n = m.nodes[pos];
  n.threshold = -20.0f + static_cast<float>(k % 9) * 5.0f;
  n.off[0] = static_cast<std::int8_t>((k * 13) % 90 - 45);
  n.off[1] = static_cast<std::int8_t>((k * 29) % 90 - 45);
  n.off[2] = static_cast<std::int8_t>((k * 7) % 120 - 60);
  n.off[3] = static_cast<std::int8_t>((k * 17) % 120 - 60);
  n.child = static_cast<std::uint32_t>(right);  // single tree: first node 0
}

NormalTreeModel small_model(int depth = 4) {
  NormalTreeModel m;
  m.max_depth = static_cast<std::uint32_t>(depth);
  m.theta_levels = static_cast<std::uint32_t>(depth / 2);
  std::uint32_t counter = 0;
  build(m, depth, 0, &counter);
  m.tree_sizes = {static_cast<std::uint32_t>(m.nodes.size())};
  return m;
}

void put32(std::vector<std::uint8_t>& b, std::size_t at, std::uint32_t v) {
  std::memcpy(&b[at], &v, 4);
}
void putf(std::vector<std::uint8_t>& b, std::size_t at, float v) { std::memcpy(&b[at], &v, 4); }
// Re-seals the checksum so the semantic checks are reached.
void reseal(std::vector<std::uint8_t>& b) { put32(b, 12, crc32c(b.data() + 16, b.size() - 16)); }

NormalTreeCheck check(const std::vector<std::uint8_t>& b) {
  // Verify from an exact-size heap copy so ASan sees any read past the end.
  std::vector<std::uint8_t> copy(b);
  return verify_normal_tree(copy.empty() ? nullptr : copy.data(), copy.size());
}

std::size_t node_at(const NormalTreeModel& m, std::size_t i) {
  return ntree::kHeaderBytes + 8 * m.tree_sizes.size() + 12 * i;
}

}  // namespace

TEST_CASE("a valid model verifies and loads", "[normal_tree][verify]") {
  const NormalTreeModel m = small_model();
  const std::vector<std::uint8_t> b = serialize_normal_tree(m);
  CHECK(b.size() == 48 + 8 + 12 * m.nodes.size() + 12 * m.leaf_count());
  NormalTreeInfo info;
  const NormalTreeCheck c = verify_normal_tree(b.data(), b.size(), &info);
  CHECK(c.ok());
  CHECK(std::string(c.message) == "ok");
  CHECK(info.node_count == 31);
  CHECK(info.leaf_count == 16);
  CHECK(info.max_depth == 4);
  CHECK(info.radius_mm == 10.0f);
  NormalTreeHandle h(b.data(), b.size(), "small");
  CHECK(h.tree().loaded());
  CHECK(h.tree().info().tree_count == 1);
}

TEST_CASE("truncated models are rejected at every length", "[normal_tree][verify]") {
  const std::vector<std::uint8_t> b = serialize_normal_tree(small_model(5));
  for (std::size_t len = 0; len < b.size(); ++len) {
    const NormalTreeCheck c =
        check(std::vector<std::uint8_t>(b.begin(), b.begin() + static_cast<std::ptrdiff_t>(len)));
    INFO("length " << len);
    CHECK_FALSE(c.ok());
    CHECK(c.message != nullptr);
    if (len >= 48) CHECK(c.status == NormalTreeStatus::kTruncated);
  }
  // Appended bytes: length mismatch.
  std::vector<std::uint8_t> longer = b;
  longer.push_back(0);
  CHECK(check(longer).status == NormalTreeStatus::kBadLength);
  CHECK(verify_normal_tree(nullptr, 100).status == NormalTreeStatus::kNullBuffer);
}

TEST_CASE("every flipped bit is detected", "[normal_tree][verify]") {
  const std::vector<std::uint8_t> b = serialize_normal_tree(small_model(3));
  for (std::size_t i = 0; i < b.size(); ++i)
    for (int bit = 0; bit < 8; ++bit) {
      std::vector<std::uint8_t> x = b;
      x[i] ^= static_cast<std::uint8_t>(1u << bit);
      const NormalTreeCheck c = check(x);
      INFO("byte " << i << " bit " << bit << ": " << c.message);
      CHECK_FALSE(c.ok());
      if (i >= 16) CHECK(c.status == NormalTreeStatus::kBadChecksum);
    }
}

TEST_CASE("header fields are checked", "[normal_tree][verify]") {
  const NormalTreeModel m = small_model();
  const std::vector<std::uint8_t> b = serialize_normal_tree(m);
  auto with = [&](auto edit) {
    std::vector<std::uint8_t> x = b;
    edit(x);
    reseal(x);
    return check(x);
  };
  auto c = with([](auto& x) { x[0] = 'Q'; });
  CHECK(c.status == NormalTreeStatus::kBadMagic);
  CHECK(std::string(c.message).find("magic") != std::string::npos);
  c = with([](auto& x) { put32(x, 4, 2); });
  CHECK(c.status == NormalTreeStatus::kBadVersion);
  CHECK(std::string(c.message).find("version") != std::string::npos);
  c = with([](auto& x) { put32(x, 16, 1); });
  CHECK(c.status == NormalTreeStatus::kBadHeader);
  for (float r : {0.0f, -1.0f, 101.0f, NAN, INFINITY}) {
    c = with([&](auto& x) { putf(x, 20, r); });
    CHECK(c.status == NormalTreeStatus::kBadHeader);
    CHECK(std::string(c.message).find("radius") != std::string::npos);
  }
  c = with([](auto& x) { putf(x, 24, NAN); });
  CHECK(std::string(c.message).find("background") != std::string::npos);
  for (std::uint32_t d : {0u, 33u, 0xFFFFFFFFu}) {
    c = with([&](auto& x) { put32(x, 28, d); });
    CHECK(std::string(c.message).find("max_depth") != std::string::npos);
  }
  c = with([](auto& x) { put32(x, 32, 5); });  // theta_levels > max_depth 4
  CHECK(std::string(c.message).find("theta_levels") != std::string::npos);
  // Hostile counts: never trusted for sizes before the arithmetic is checked in 64 bits.
  for (std::uint32_t t : {0u, 65u, 0xFFFFFFFFu}) {
    c = with([&](auto& x) { put32(x, 36, t); });
    CHECK(c.status == NormalTreeStatus::kBadHeader);
    CHECK(std::string(c.message).find("tree_count") != std::string::npos);
  }
  for (std::uint32_t n : {0u, (1u << 24) + 1, 0xFFFFFFFFu}) {
    c = with([&](auto& x) { put32(x, 40, n); });
    CHECK(c.status == NormalTreeStatus::kBadHeader);
  }
  c = with([](auto& x) { put32(x, 40, 1u << 24); });  // in range but not the file's size
  CHECK(c.status == NormalTreeStatus::kBadLength);
  for (std::uint32_t l : {0u, 32u, 0xFFFFFFFFu}) {
    c = with([&](auto& x) { put32(x, 44, l); });
    CHECK(c.status == NormalTreeStatus::kBadHeader);
    CHECK(std::string(c.message).find("leaf_count") != std::string::npos);
  }
  c = with([](auto& x) { put32(x, 44, 15); });  // fewer leaves: length no longer matches
  CHECK(c.status == NormalTreeStatus::kBadLength);
  // Total length field.
  c = with([](auto& x) { put32(x, 8, 0xFFFFFFF0u); });
  CHECK(c.status == NormalTreeStatus::kTruncated);
  // Tree table.
  c = with([](auto& x) { put32(x, 48, 1); });
  CHECK(c.status == NormalTreeStatus::kBadTreeTable);
  c = with([](auto& x) { put32(x, 52, 0); });
  CHECK(c.status == NormalTreeStatus::kBadTreeTable);
  c = with([](auto& x) { put32(x, 52, 30); });
  CHECK(c.status == NormalTreeStatus::kBadTreeTable);
  c = with([](auto& x) { put32(x, 52, 0xFFFFFFFFu); });
  CHECK(c.status == NormalTreeStatus::kBadTreeTable);
}

TEST_CASE("node and leaf fields are checked", "[normal_tree][verify]") {
  const NormalTreeModel m = small_model();
  const std::vector<std::uint8_t> b = serialize_normal_tree(m);
  auto with = [&](auto edit) {
    std::vector<std::uint8_t> x = b;
    edit(x);
    reseal(x);
    return check(x);
  };
  const std::size_t root = node_at(m, 0);
  // Thresholds: NaN, infinite, huge.
  for (float t : {NAN, INFINITY, -INFINITY, 2e6f}) {
    auto c = with([&](auto& x) { putf(x, root, t); });
    CHECK(c.status == NormalTreeStatus::kBadNode);
    CHECK(std::string(c.message).find("threshold") != std::string::npos);
    CHECK(c.index == 0);
  }
  // Offsets outside the disc.
  auto c = with([&](auto& x) { x[root + 4] = static_cast<std::uint8_t>(-128); });
  CHECK(c.status == NormalTreeStatus::kBadNode);
  c = with([&](auto& x) {
    x[root + 6] = 100;
    x[root + 7] = 100;
  });
  CHECK(std::string(c.message).find("offset") != std::string::npos);
  // Right child: out of range, backward, pointing at the left child, or off the subtree end.
  for (std::uint32_t r : {0u, 1u, 31u, 1000u, 0x7FFFFFFFu}) {
    c = with([&](auto& x) { put32(x, root + 8, r); });
    INFO("right child " << r << ": " << c.message);
    CHECK(c.status == NormalTreeStatus::kBadStructure);
    CHECK(std::string(c.message).find("right child") != std::string::npos);
  }
  c = with([&](auto& x) { put32(x, root + 8, 15); });  // inside the left subtree
  CHECK(c.status == NormalTreeStatus::kBadStructure);
  // A second node pointing backward (node 1's right child = 0).
  c = with([&](auto& x) { put32(x, node_at(m, 1) + 8, 0); });
  CHECK(c.status == NormalTreeStatus::kBadStructure);
  // Leaf index out of range.
  std::size_t first_leaf = 0;
  while (!m.nodes[first_leaf].is_leaf()) ++first_leaf;
  c = with([&](auto& x) { put32(x, node_at(m, first_leaf) + 8, ntree::kLeafFlag | 16u); });
  CHECK(c.status == NormalTreeStatus::kBadNode);
  CHECK(std::string(c.message).find("leaf index") != std::string::npos);
  c = with([&](auto& x) { putf(x, node_at(m, first_leaf), 1.0f); });
  CHECK(c.status == NormalTreeStatus::kBadNode);
  // Turning a split into a leaf leaves unreachable nodes.
  c = with([&](auto& x) {
    putf(x, root, 0.0f);
    std::memset(&x[root + 4], 0, 4);
    put32(x, root + 8, ntree::kLeafFlag);
  });
  CHECK(c.status == NormalTreeStatus::kBadStructure);
  CHECK(std::string(c.message).find("reachable") != std::string::npos);
  // Depth bound: the same tree claiming max_depth 3.
  c = with([&](auto& x) {
    put32(x, 28, 3);
    put32(x, 32, 1);
  });
  CHECK(c.status == NormalTreeStatus::kBadStructure);
  CHECK(std::string(c.message).find("deeper") != std::string::npos);
  // Leaves: not unit, NaN.
  const std::size_t leaves = node_at(m, m.nodes.size());
  c = with([&](auto& x) { putf(x, leaves + 12 * 3, 2.0f); });
  CHECK(c.status == NormalTreeStatus::kBadLeaf);
  CHECK(c.index == 3);
  c = with([&](auto& x) { putf(x, leaves + 4, NAN); });
  CHECK(c.status == NormalTreeStatus::kBadLeaf);
  CHECK(std::string(c.message).find("finite") != std::string::npos);
}

TEST_CASE("load refuses misaligned buffers, and host helpers name the file",
          "[normal_tree][verify]") {
  const std::vector<std::uint8_t> b = serialize_normal_tree(small_model());
  std::vector<std::uint32_t> words(b.size() / 4 + 2);
  auto* base = reinterpret_cast<std::uint8_t*>(words.data());
  std::memcpy(base + 1, b.data(), b.size());
  NormalTree t;
  CHECK(t.load(base + 1, b.size()).status == NormalTreeStatus::kMisaligned);
  CHECK_FALSE(t.loaded());
  CHECK(verify_normal_tree(base + 1, b.size()).ok());  // verification itself needs no alignment
  std::memcpy(base, b.data(), b.size());
  CHECK(t.load(base, b.size()).ok());
  CHECK(t.loaded());
  // A failed load unloads.
  base[20] ^= 1;
  CHECK_FALSE(t.load(base, b.size()).ok());
  CHECK_FALSE(t.loaded());

  const std::string path = "normal_tree_verify_test.ptn";
  std::vector<std::uint8_t> bad = b;
  bad[100] ^= 0x10;
  {
    std::ofstream out(path, std::ios::binary);
    out.write(reinterpret_cast<const char*>(bad.data()), static_cast<std::streamsize>(bad.size()));
  }
  try {
    NormalTreeHandle h(path);
    FAIL("no exception");
  } catch (const Error& e) {
    const std::string msg = e.what();
    CHECK(msg.find(path) != std::string::npos);
    CHECK(msg.find("CRC-32C") != std::string::npos);
  }
  CHECK_THROWS_WITH(load_normal_tree(path), Catch::Contains(path));
  std::remove(path.c_str());
}

TEST_CASE("the bundled default tree verifies and survives truncation", "[normal_tree][verify]") {
  const std::string path = std::string(PALMTREE_MODELS_DIR) + "/normal_tree.ptn";
  std::ifstream probe(path, std::ios::binary);
  if (!probe) {
    WARN("no bundled model at " << path);
    return;
  }
  const std::vector<std::uint8_t> b = read_file_bytes(path);
  CHECK(b.size() < 2u * 1024 * 1024);
  NormalTreeInfo info;
  REQUIRE(verify_normal_tree(b.data(), b.size(), &info).ok());
  CHECK(info.radius_mm == 10.0f);
  CHECK(info.tree_count >= 1);
  for (std::size_t len = 0; len < b.size(); len += 1 + len / 16) {
    const std::vector<std::uint8_t> t(b.begin(), b.begin() + static_cast<std::ptrdiff_t>(len));
    CHECK_FALSE(check(t).ok());
  }
  std::vector<std::uint8_t> x = b;
  for (std::size_t i = 16; i < b.size(); i += 3989) {
    x[i] ^= 0x40;
    CHECK(check(x).status == NormalTreeStatus::kBadChecksum);
    x[i] = b[i];
  }
}
