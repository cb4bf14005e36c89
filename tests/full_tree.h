// The walk the tests' random forest builders share (tests/core, tests/codegen): a full binary
// tree of `depth` split levels stored in pre-order from node `base` (2^(depth + 1) - 1 nodes).
#pragma once

#include <cstdint>
#include <utility>
#include <vector>

namespace palmtree::test {

// Calls fn(index, right) for every node, parents before children and left subtrees
// first (index order): right is a split's right-child offset (1 + the left subtree's size),
// 0 for the leaves (the last level).
template <class Fn>
void for_each_full_tree_node(std::uint32_t base, int depth, Fn&& fn) {
  std::vector<std::pair<std::uint32_t, int>> stack{{base, 0}};
  while (!stack.empty()) {
    const auto [i, level] = stack.back();
    stack.pop_back();
    if (level == depth) {
      fn(i, 0u);
      continue;
    }
    const std::uint32_t right = 2u << (depth - level - 1);
    fn(i, right);
    stack.push_back({i + right, level + 1});
    stack.push_back({i + 1, level + 1});
  }
}

}  // namespace palmtree::test
