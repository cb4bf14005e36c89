#include <palmtree/features.h>

namespace palmtree {

FeatureContext FeatureContext::full(const DepthView& d, const float* normals,
                                    const std::uint8_t* mask) {
  FeatureContext c;
  c.K = d.K;
  c.u0 = 0;
  c.v0 = 0;
  c.width = d.K.width;
  c.height = d.K.height;
  c.depth = d.depth;
  c.normals = normals;
  c.mask = mask;
  return c;
}

bool FeatureContext::ok(FeatureKind kind) const {
  if (width <= 0 || height <= 0) return false;
  if (width > (1 << 15) || height > (1 << 15)) return false;  // index fits an int
  if (!(K.fx > 0.0f) || !(K.fy > 0.0f)) return false;
  if (normal_stride != 3 && normal_stride != 4) return false;
  switch (kind) {
    case FeatureKind::kNormalDifference:
    case FeatureKind::kNormalDirection:
      return normals != nullptr;
    case FeatureKind::kDepthDifference:
      return depth != nullptr;
  }
  return false;
}

void fill_probe_texels(const FeatureContext& c, float* texels) {
  const std::size_t px = static_cast<std::size_t>(c.width > 0 ? c.width : 0) *
                         static_cast<std::size_t>(c.height > 0 ? c.height : 0);
  for (std::size_t i = 0; i < px; ++i) probe_texel(c, i, texels + 4 * i);
}

}  // namespace palmtree
