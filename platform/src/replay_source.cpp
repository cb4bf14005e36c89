// Replay of .ptrec recordings, MSRA folders and PNG folders (see replay_source.h).
#include <palmtree/platform/replay_source.h>
#include <palmtree/train/datasets.h>
#include <palmtree/train/png_io.h>

#include <algorithm>
#include <cmath>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <thread>

namespace palmtree::platform {

namespace fs = std::filesystem;

namespace {

bool ends_with(const std::string& s, const std::string& suffix) {
  return s.size() >= suffix.size() &&
         std::equal(suffix.rbegin(), suffix.rend(), s.rbegin(),
                    [](char a, char b) { return std::tolower(a) == std::tolower(b); });
}

std::uint16_t quantise(float mm, float unit) {
  if (!std::isfinite(mm) || mm <= 0.0f) return 0;
  const float s = std::round(mm / unit);
  if (s >= 65535.0f) return 65535;
  return static_cast<std::uint16_t>(s);
}

}  // namespace

ReplayOptions replay_options_from_spec(const SourceSpec& spec) {
  if (spec.kind != SourceKind::kReplay) throw SourceError("not a replay spec: " + spec.text);
  ReplayOptions o;
  o.path = spec.target;
  const std::string speed = spec.get("speed", "recorded");
  o.speed = speed == "fast" ? ReplaySpeed::kFast : ReplaySpeed::kRecorded;
  o.loop = speed == "loop" || spec.get("loop", "0") == "1";
  o.has_unit = spec.has("unit");
  o.unit_mm = static_cast<float>(spec.get_double("unit", 1.0, 1e-6, 1000.0));
  o.fps = spec.get_double("fps", 30.0, 0.01, 10000.0);
  o.has_intrinsics = spec.get_intrinsics(o.K);
  return o;
}

ReplaySource::ReplaySource(ReplayOptions opts) : opts_(std::move(opts)) {}

ReplaySource::~ReplaySource() { close(); }

void ReplaySource::close() {
  rec_.reset();
  files_.clear();
  count_ = 0;
  kind_ = Kind::kNone;
  started_ = false;
  have_pending_ = false;
}

SourceStatus ReplaySource::error(const std::string& msg) {
  return SourceStatus::make(SourceCode::kError, "replay " + opts_.path + ": " + msg);
}

SourceStatus ReplaySource::open() {
  close();
  issues_.clear();
  info_ = SourceInfo{};
  std::error_code ec;
  const fs::file_status st = fs::status(opts_.path, ec);
  if (ec || !fs::exists(st)) return error("no such file or directory");
  try {
    if (fs::is_regular_file(st)) {
      if (opts_.has_unit)
        return error("unit= does not apply to a .ptrec recording (it stores its own unit)");
      rec_ = std::make_unique<RecordingReader>(opts_.path);
      kind_ = Kind::kPtrec;
      count_ = rec_->size();
      issues_ = rec_->report();
      const RecordingInfo& ri = rec_->info();
      info_.width = ri.width;
      info_.height = ri.height;
      info_.unit_mm = ri.unit_mm;
      info_.has_intrinsics = ri.has_intrinsics;
      info_.K = ri.K;
      info_.format = "ptrec";
      if (count_ >= 2) {
        // Nominal rate from the first and last timestamps.
        RawDepthFrame a, b;
        if (rec_->read(0, a) && rec_->read(count_ - 1, b) && b.timestamp_us > a.timestamp_us)
          info_.fps = 1e6 * static_cast<double>(count_ - 1) /
                      static_cast<double>(b.timestamp_us - a.timestamp_us);
      }
    } else if (fs::is_directory(st)) {
      std::vector<std::string> bins, pngs;
      for (const auto& e : fs::directory_iterator(opts_.path)) {
        if (!e.is_regular_file()) continue;
        const std::string name = e.path().filename().string();
        if (ends_with(name, "_depth.bin")) bins.push_back(e.path().string());
        if (ends_with(name, ".png")) pngs.push_back(e.path().string());
      }
      std::sort(bins.begin(), bins.end());
      std::sort(pngs.begin(), pngs.end());
      Intrinsics K = Intrinsics::msra();
      bool folder_K = false;
      if (fs::exists(fs::path(opts_.path) / "joint.txt")) {
        train::MsraFolder folder(opts_.path);
        for (std::size_t i = 0; i < folder.size(); ++i)
          files_.push_back(train::msra_frame_path(opts_.path, folder.frame_number(i), "depth"));
        K = folder.intrinsics();
        folder_K = true;
        kind_ = Kind::kMsra;
      } else if (!bins.empty()) {
        files_ = std::move(bins);
        kind_ = Kind::kMsra;
      } else if (!pngs.empty()) {
        files_ = std::move(pngs);
        kind_ = Kind::kPng;
      } else {
        return error("folder holds no MSRA frames (*_depth.bin) and no PNG files");
      }
      count_ = files_.size();
      if (count_ == 0) return error("folder holds no frames");
      if (kind_ == Kind::kMsra) {
        const train::Frame f = train::read_msra_depth(files_[0], K);
        info_.width = f.width();
        info_.height = f.height();
        info_.K = f.K;
        info_.has_intrinsics = folder_K;
        info_.unit_mm = opts_.has_unit ? opts_.unit_mm : 0.125f;
        info_.format = "msra";
      } else {
        const train::PngImage img = train::read_png(files_[0]);
        if (img.channels != 1 || img.bit_depth != 16)
          return error(files_[0] + ": need a 16-bit single-channel PNG (has " +
                       std::to_string(img.channels) + " channel(s), " +
                       std::to_string(img.bit_depth) + " bits)");
        info_.width = img.width;
        info_.height = img.height;
        info_.K = default_intrinsics(img.width, img.height);
        info_.unit_mm = opts_.unit_mm;
        info_.format = "png";
      }
      info_.fps = opts_.fps;
    } else {
      return error("neither a regular file nor a folder");
    }
  } catch (const std::exception& e) {
    close();
    return SourceStatus::make(SourceCode::kError, std::string("replay: ") + e.what());
  }
  if (opts_.has_intrinsics) {
    info_.K.fx = opts_.K.fx;
    info_.K.fy = opts_.K.fy;
    info_.K.cx = opts_.K.cx;
    info_.K.cy = opts_.K.cy;
    info_.has_intrinsics = true;
  }
  info_.K.width = info_.width;
  info_.K.height = info_.height;
  pending_.reserve(info_.width, info_.height);
  return SourceStatus::Ok();
}

SourceStatus ReplaySource::start() {
  if (kind_ == Kind::kNone) return error("start() before a successful open()");
  started_ = true;
  index_ = 0;
  loops_ = 0;
  ts_offset_ = 0;
  seq_offset_ = 0;
  have_pending_ = false;
  anchored_ = false;
  return SourceStatus::Ok();
}

SourceStatus ReplaySource::load(std::size_t i, std::int64_t& ts, std::uint32_t& seq,
                                std::string& err) {
  try {
    if (kind_ == Kind::kPtrec) {
      if (!rec_->read(i, pending_, &err)) return SourceStatus::make(SourceCode::kError, err);
      ts = pending_.timestamp_us;
      seq = pending_.sequence;
      return SourceStatus::Ok();
    }
    pending_.shape(info_.width, info_.height);
    pending_.unit_mm = info_.unit_mm;
    if (kind_ == Kind::kMsra) {
      const train::Frame f = train::read_msra_depth(files_[i], info_.K);
      if (f.width() != info_.width || f.height() != info_.height)
        return error(files_[i] + ": frame is " + std::to_string(f.width()) + "x" +
                     std::to_string(f.height()) + ", the replay " + std::to_string(info_.width) +
                     "x" + std::to_string(info_.height));
      for (std::size_t k = 0; k < pending_.pixels(); ++k)
        pending_.storage[k] = quantise(f.depth[k], info_.unit_mm);
    } else {
      const train::PngImage img = train::read_png(files_[i]);
      if (img.channels != 1 || img.bit_depth != 16 || img.width != info_.width ||
          img.height != info_.height)
        return error(files_[i] + ": not a " + std::to_string(info_.width) + "x" +
                     std::to_string(info_.height) + " 16-bit single-channel PNG like the first");
      std::copy(img.samples.begin(),
                img.samples.begin() + static_cast<std::ptrdiff_t>(pending_.pixels()),
                pending_.storage.begin());
    }
    ts = static_cast<std::int64_t>(std::llround(static_cast<double>(i) * 1e6 / opts_.fps));
    seq = static_cast<std::uint32_t>(i);
    return SourceStatus::Ok();
  } catch (const std::exception& e) {
    return SourceStatus::make(SourceCode::kError, std::string("replay: ") + e.what());
  }
}

SourceStatus ReplaySource::next(RawDepthFrame& frame, int timeout_ms) {
  if (!started_) return error("next() before start()");
  if (!have_pending_) {
    if (index_ >= count_) {
      if (!opts_.loop || count_ == 0)
        return SourceStatus::make(SourceCode::kEnd, "replay " + opts_.path + ": end (" +
                                                        std::to_string(count_) + " frames)");
      // Next pass: timestamps and sequence numbers continue upward.
      const std::int64_t period =
          count_ > 1 ? (last_ts_ - first_ts_) / static_cast<std::int64_t>(count_ - 1)
                     : static_cast<std::int64_t>(std::llround(1e6 / std::max(opts_.fps, 0.01)));
      ts_offset_ += (last_ts_ - first_ts_) + std::max<std::int64_t>(period, 1);
      seq_offset_ += static_cast<std::int64_t>(last_seq_) - first_seq_ + 1;
      ++loops_;
      index_ = 0;
    }
    std::int64_t ts = 0;
    std::uint32_t seq = 0;
    std::string err;
    SourceStatus s = load(index_, ts, seq, err);
    if (!s.ok()) {
      ++index_;
      ++stats_.errors;
      return s;
    }
    if (loops_ == 0) {
      if (index_ == 0) {
        first_ts_ = ts;
        first_seq_ = seq;
      }
      last_ts_ = ts;
      last_seq_ = seq;
    }
    pending_.timestamp_us = ts + ts_offset_;
    pending_.sequence = static_cast<std::uint32_t>(static_cast<std::int64_t>(seq) + seq_offset_);
    have_pending_ = true;
  }

  if (opts_.speed == ReplaySpeed::kRecorded) {
    const auto now = Clock::now();
    if (!anchored_) {
      anchored_ = true;
      wall_anchor_ = now;
      ts_anchor_ = pending_.timestamp_us;
    } else {
      const auto target = wall_anchor_ + std::chrono::microseconds(std::max<std::int64_t>(
                                             pending_.timestamp_us - ts_anchor_, 0));
      if (target > now) {
        const auto wait = target - now;
        if (timeout_ms >= 0 && wait > std::chrono::milliseconds(timeout_ms)) {
          std::this_thread::sleep_for(std::chrono::milliseconds(timeout_ms));
          ++stats_.timeouts;
          return SourceStatus::make(SourceCode::kTimeout, "replay " + opts_.path +
                                                              ": next frame is due in more than " +
                                                              std::to_string(timeout_ms) + " ms");
        }
        std::this_thread::sleep_for(wait);
      } else if (now - target > std::chrono::milliseconds(250)) {
        wall_anchor_ = now;  // the consumer fell behind: no burst, re-anchor
        ts_anchor_ = pending_.timestamp_us;
      }
    }
  }

  frame.shape(pending_.width, pending_.height);
  std::memcpy(frame.storage.data(), pending_.storage.data(), 2 * pending_.pixels());
  frame.unit_mm = pending_.unit_mm;
  frame.timestamp_us = pending_.timestamp_us;
  frame.sequence = pending_.sequence;
  have_pending_ = false;
  ++index_;
  ++stats_.frames;
  return SourceStatus::Ok();
}

std::string ReplaySource::description() const {
  const char* k = kind_ == Kind::kPtrec  ? "recording"
                  : kind_ == Kind::kMsra ? "MSRA folder"
                  : kind_ == Kind::kPng  ? "PNG folder"
                                         : "(not open)";
  char buf[200];
  std::snprintf(buf, sizeof buf, " %dx%d, %zu frames, unit %.6g mm, %s%s", info_.width,
                info_.height, count_, static_cast<double>(info_.unit_mm),
                opts_.speed == ReplaySpeed::kFast ? "fast" : "recorded speed",
                opts_.loop ? ", loop" : "");
  return "replay " + opts_.path + " (" + k + ")" + (kind_ == Kind::kNone ? "" : buf);
}

}  // namespace palmtree::platform
