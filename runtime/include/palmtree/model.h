// A palmtree model (.ptm file or generated array, models/palmtree.fbs): verified, then used in
// place. See docs/model-format.md.
//
//   palmtree::Model model;
//   if (!model.load(data, size)) { puts(model.error()); ... }
//   palmtree::Estimator est; est.create(model, cfg);   // estimator.h
//
// load() checks, in order: the 32-byte header (magic, version, length == size), the CRC-32C
// of the content, 16-byte alignment, the flatbuffers Verifier (identifier "PTM1"), the schema
// version, the range of every parameter, every forest (FlatForestView::check: child indices
// in range and forward-only, depth bound, finite bounded offsets and thresholds, leaf indices,
// feature kinds), the normal tree (verify_normal_tree) and PoseModelView::validate(). Nothing
// is copied and nothing is allocated: the forest views live in fixed arrays inside Model.
// Never reads outside [data, data + size), whatever the bytes.
#pragma once

#include <palmtree/types.h>

#include <array>
#include <cstddef>
#include <cstdint>

namespace palmtree {

namespace ptm {
inline constexpr char kMagic[4] = {'P', 'T', 'M', 'F'};
inline constexpr std::uint32_t kHeaderVersion = 1;
inline constexpr std::size_t kHeaderBytes = 32;
inline constexpr std::uint32_t kSchemaVersion = 1;
// Files with a forest in the compact encoding (flat_forest.h) carry this version instead, and
// files with one in the dense encoding the next; the runtime reads all three.
inline constexpr std::uint32_t kSchemaVersionCompact = 2;
inline constexpr std::uint32_t kSchemaVersionDense = 3;
inline constexpr char kFileIdentifier[5] = "PTM1";
inline constexpr std::size_t kAlign = 16;
inline constexpr std::size_t kMaxBytes = std::size_t{1} << 31;  // 2 GiB
}  // namespace ptm

struct PoseModelView;  // pipeline.h (internal): the stages' forests and settings

class Model {
 public:
  Model();
  ~Model();
  Model(const Model&) = delete;  // the view points into this object
  Model& operator=(const Model&) = delete;

  // Verifies the image and maps it without copying. `data` must outlive the Model and be
  // 16-byte aligned. False (with error()) on any failure; the Model is then empty.
  bool load(const std::uint8_t* data, std::size_t size);
  bool loaded() const { return loaded_; }

  // The pose model (stage forests are flat views into the image). Empty until loaded.
  const PoseModelView& view() const;
  Intrinsics default_intrinsics() const { return intrinsics_; }
  // Why the last load failed, naming the field ("" after a successful load).
  const char* error() const { return error_; }
  // The training summary stored in the file (JSON text, not NUL-terminated).
  const char* info() const { return info_; }
  std::size_t info_bytes() const { return info_bytes_; }

 private:
  bool fail(const char* fmt, ...) __attribute__((format(printf, 2, 3)));

  // The forest views and the PoseModelView over them (model.cpp), in storage of their own so
  // that this header needs no internal one (the installed API, docs/device.md "Packaging").
  struct Impl;
  Impl& impl();
  const Impl& impl() const;
  static constexpr std::size_t kImplBytes = 12288;
  alignas(16) unsigned char impl_[kImplBytes];
  Intrinsics intrinsics_{};
  const char* info_ = nullptr;
  std::size_t info_bytes_ = 0;
  bool loaded_ = false;
  char error_[256] = {};
};

}  // namespace palmtree
