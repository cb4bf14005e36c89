// The in-memory fake V4L2 device (see fake_v4l2_device.h).
#include "fake_v4l2_device.h"

#include <poll.h>
#include <time.h>

#include <algorithm>
#include <cerrno>
#include <cstdio>
#include <cstdlib>
#include <cstring>

namespace fakev4l2 {

namespace {

double now_s() {
  timespec ts{};
  clock_gettime(CLOCK_MONOTONIC, &ts);
  return static_cast<double>(ts.tv_sec) + 1e-9 * static_cast<double>(ts.tv_nsec);
}

void sleep_s(double s) {
  if (s <= 0) return;
  timespec ts{};
  ts.tv_sec = static_cast<time_t>(s);
  ts.tv_nsec = static_cast<long>((s - static_cast<double>(ts.tv_sec)) * 1e9);
  while (nanosleep(&ts, &ts) != 0 && errno == EINTR) {
  }
}

}  // namespace

std::uint16_t sample(std::uint32_t seq, std::uint32_t x, std::uint32_t y, std::uint32_t w,
                     std::uint32_t h) {
  if (y == 0 && x == 0) return static_cast<std::uint16_t>(seq & 0xFFFFu);
  if (y == 0 && x == 1) return static_cast<std::uint16_t>(seq >> 16);
  const std::uint32_t cx = (w / 4 + 4 * seq) % (w ? w : 1);
  const std::uint32_t cy = h / 2;
  const std::uint32_t r = h / 6;
  const long dx = static_cast<long>(x) - static_cast<long>(cx);
  const long dy = static_cast<long>(y) - static_cast<long>(cy);
  const long rr = static_cast<long>(r);  // long * uint32_t is unsigned on ILP32 (armhf)
  if (dx * dx + dy * dy <= rr * rr) return static_cast<std::uint16_t>(600 + ((x + y) & 15u));
  return static_cast<std::uint16_t>(1500 + (x + 2 * y + seq) % 64u);
}

std::vector<std::uint32_t> parse_formats(const std::string& list) {
  std::vector<std::uint32_t> out;
  std::size_t pos = 0;
  while (pos <= list.size()) {
    std::size_t c = list.find(',', pos);
    if (c == std::string::npos) c = list.size();
    const std::string n = list.substr(pos, c - pos);
    if (n == "Z16") out.push_back(V4L2_PIX_FMT_Z16);
    if (n == "Y16") out.push_back(V4L2_PIX_FMT_Y16);
    if (n == "GREY") out.push_back(V4L2_PIX_FMT_GREY);
    if (n == "YUYV") out.push_back(V4L2_PIX_FMT_YUYV);
    if (n == "MJPG") out.push_back(V4L2_PIX_FMT_MJPEG);
    pos = c + 1;
  }
  return out;
}

Device::Device(Config c) : cfg_(std::move(c)) {
  if (!cfg_.sizes.empty()) {
    width_ = cfg_.sizes[0].first;
    height_ = cfg_.sizes[0].second;
  }
  pixfmt_ = cfg_.formats.empty() ? V4L2_PIX_FMT_YUYV : cfg_.formats[0];
  eintr_left_ = cfg_.poll_eintr;
}

int Device::calls(unsigned long request) const {
  auto it = calls_.find(request);
  return it == calls_.end() ? 0 : it->second;
}

int Device::open() {
  if (unplugged_) {
    if (replug_left_ != 0) {  // not back yet (-1: never)
      if (replug_left_ > 0) --replug_left_;
      return -ENOENT;
    }
    // Plugged back in: a fresh device instance.
    unplugged_ = false;
    produced_ = 0;
    seq_ = 0;
  }
  if (cfg_.open_errno != 0) return -cfg_.open_errno;
  if (open_) return -EBUSY;
  open_ = true;
  streaming_ = false;
  return 0;
}

void Device::close() {
  streaming_ = false;
  free_buffers();
  open_ = false;
}

void Device::free_buffers() {
  if (mem_ && release) release();
  mem_ = nullptr;
  bufs_.clear();
  queued_.clear();
  done_.clear();
}

std::uint32_t Device::bytes_per_pixel(std::uint32_t f) const {
  if (f == V4L2_PIX_FMT_GREY) return cfg_.grey_is_16bit ? 2 : 1;
  return 2;
}

void Device::fill_format(v4l2_format* f) const {
  f->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
  f->fmt.pix.width = width_;
  f->fmt.pix.height = height_;
  f->fmt.pix.pixelformat = pixfmt_;
  f->fmt.pix.field = V4L2_FIELD_NONE;
  f->fmt.pix.bytesperline = width_ * bytes_per_pixel(pixfmt_) + cfg_.row_padding;
  f->fmt.pix.sizeimage = f->fmt.pix.bytesperline * height_;
  f->fmt.pix.colorspace = V4L2_COLORSPACE_RAW;
}

void Device::produce_one() {
  const std::uint32_t i = queued_.front();
  queued_.pop_front();
  Buf& b = bufs_[i];
  b.queued = false;
  b.done = true;
  b.seq = seq_;
  b.flags = (cfg_.error_flag_at >= 0 && produced_ == static_cast<std::uint64_t>(cfg_.error_flag_at))
                ? V4L2_BUF_FLAG_ERROR
                : 0;
  const std::uint32_t bpl = width_ * bytes_per_pixel(pixfmt_) + cfg_.row_padding;
  unsigned char* base = mem_ + static_cast<std::size_t>(i) * slot_;
  for (std::uint32_t y = 0; y < height_; ++y) {
    unsigned char* row = base + static_cast<std::size_t>(y) * bpl;
    if (bytes_per_pixel(pixfmt_) == 2) {
      for (std::uint32_t x = 0; x < width_; ++x) {
        const std::uint16_t s = sample(seq_, x, y, width_, height_);
        row[2 * x] = static_cast<unsigned char>(s & 0xFF);
        row[2 * x + 1] = static_cast<unsigned char>(s >> 8);
      }
    } else {
      for (std::uint32_t x = 0; x < width_; ++x)
        row[x] = static_cast<unsigned char>(sample(seq_, x, y, width_, height_));
    }
    std::memset(row + width_ * bytes_per_pixel(pixfmt_), 0xEE, cfg_.row_padding);
  }
  done_.push_back(i);
  ++produced_;
  ++seq_;
}

int Device::poll(short events, short* revents, int timeout_ms) {
  *revents = 0;
  if (eintr_left_ > 0) {
    --eintr_left_;
    return -EINTR;
  }
  if (unplugged_ || !open_) {
    *revents = POLLERR | POLLHUP;
    return 1;
  }
  if (!streaming_) {
    *revents = POLLERR;
    return 1;
  }
  auto timeout = [&]() {
    if (cfg_.sleep_on_timeout && timeout_ms != 0)
      sleep_s(timeout_ms < 0 ? 2.0 : std::min(2.0, timeout_ms / 1000.0));
    return 0;
  };
  if (done_.empty()) {
    for (int k = 0; k < std::max(cfg_.burst, 1); ++k) {
      if (cfg_.unplug_at >= 0 && produced_ == static_cast<std::uint64_t>(cfg_.unplug_at)) {
        if (!done_.empty()) break;  // hand out what is ready first
        unplugged_ = true;
        replug_left_ = cfg_.replug_after;
        cfg_.unplug_at = -1;  // once
        streaming_ = false;
        *revents = POLLERR | POLLHUP;
        return 1;
      }
      if (cfg_.stall_at >= 0 && produced_ == static_cast<std::uint64_t>(cfg_.stall_at)) {
        if (!done_.empty()) break;  // hand out what is ready first
        if (stall_left_ == 0) stall_left_ = std::max(cfg_.stall_polls, 1);
        if (--stall_left_ == 0) cfg_.stall_at = -1;  // resume afterwards
        return timeout();
      }
      if (cfg_.frames != 0 && produced_ >= cfg_.frames) break;
      if (queued_.empty()) break;
      if (cfg_.pace_fps > 0.0) {
        const double t = now_s();
        if (next_frame_s_ == 0.0) next_frame_s_ = t;
        const double wait = next_frame_s_ - t;
        if (timeout_ms >= 0 && wait > timeout_ms / 1000.0) {
          if (!done_.empty()) break;
          sleep_s(timeout_ms / 1000.0);
          return 0;
        }
        sleep_s(wait);
        next_frame_s_ = std::max(next_frame_s_, t) + 1.0 / cfg_.pace_fps;
      }
      produce_one();
    }
  }
  if (done_.empty()) return timeout();
  *revents = static_cast<short>(events & (POLLIN | POLLRDNORM));
  return *revents ? 1 : 0;
}

int Device::ioctl(unsigned long request, void* arg) {
  ++calls_[request];
  if (unplugged_) return -ENODEV;
  auto fit = cfg_.ioctl_fail.find(request);
  if (fit != cfg_.ioctl_fail.end()) {
    Failure& f = fit->second;
    if (f.skip > 0) {
      --f.skip;
    } else if (f.count != 0) {
      if (f.count > 0) --f.count;
      return -f.err;
    }
  }
  switch (request) {
    case VIDIOC_QUERYCAP: {
      auto* c = static_cast<v4l2_capability*>(arg);
      std::memset(c, 0, sizeof *c);
      std::strncpy(reinterpret_cast<char*>(c->driver), "fakev4l2", sizeof c->driver - 1);
      std::strncpy(reinterpret_cast<char*>(c->card), "Fake depth camera", sizeof c->card - 1);
      std::strncpy(reinterpret_cast<char*>(c->bus_info), "fake:0", sizeof c->bus_info - 1);
      c->version = 0x060100;
      c->capabilities = cfg_.caps | V4L2_CAP_DEVICE_CAPS;
      c->device_caps = cfg_.caps;
      return 0;
    }
    case VIDIOC_ENUM_FMT: {
      auto* d = static_cast<v4l2_fmtdesc*>(arg);
      if (d->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || d->index >= cfg_.formats.size()) return -EINVAL;
      const std::uint32_t idx = d->index;
      std::memset(d, 0, sizeof *d);
      d->index = idx;
      d->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
      d->pixelformat = cfg_.formats[idx];
      std::snprintf(reinterpret_cast<char*>(d->description), sizeof d->description, "fmt %u", idx);
      return 0;
    }
    case VIDIOC_G_FMT: {
      auto* f = static_cast<v4l2_format*>(arg);
      if (f->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return -EINVAL;
      fill_format(f);
      return 0;
    }
    case VIDIOC_TRY_FMT:
    case VIDIOC_S_FMT: {
      auto* f = static_cast<v4l2_format*>(arg);
      if (f->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return -EINVAL;
      if (request == VIDIOC_S_FMT && (streaming_ || !bufs_.empty())) return -EBUSY;
      std::uint32_t pf = f->fmt.pix.pixelformat;
      if (std::find(cfg_.formats.begin(), cfg_.formats.end(), pf) == cfg_.formats.end())
        pf = cfg_.formats.empty() ? V4L2_PIX_FMT_YUYV : cfg_.formats[0];
      std::uint32_t bw = width_, bh = height_;
      long best = -1;
      for (auto [w, h] : cfg_.sizes) {
        const long d = std::labs(static_cast<long>(w) - static_cast<long>(f->fmt.pix.width)) +
                       std::labs(static_cast<long>(h) - static_cast<long>(f->fmt.pix.height));
        if (best < 0 || d < best) {
          best = d;
          bw = w;
          bh = h;
        }
      }
      const std::uint32_t ow = width_, oh = height_, of = pixfmt_;
      width_ = bw;
      height_ = bh;
      pixfmt_ = pf;
      fill_format(f);
      if (request == VIDIOC_TRY_FMT) {
        width_ = ow;
        height_ = oh;
        pixfmt_ = of;
      }
      return 0;
    }
    case VIDIOC_G_PARM:
    case VIDIOC_S_PARM: {
      if (!cfg_.parm_supported) return -ENOTTY;
      auto* p = static_cast<v4l2_streamparm*>(arg);
      if (p->type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return -EINVAL;
      if (request == VIDIOC_S_PARM) {
        const auto& t = p->parm.capture.timeperframe;
        if (t.numerator != 0 && t.denominator != 0)
          fps_ = static_cast<double>(t.denominator) / t.numerator;
      }
      std::memset(&p->parm, 0, sizeof p->parm);
      p->parm.capture.capability = V4L2_CAP_TIMEPERFRAME;
      p->parm.capture.timeperframe.numerator = 1000;
      p->parm.capture.timeperframe.denominator = static_cast<std::uint32_t>(fps_ * 1000.0 + 0.5);
      return 0;
    }
    case VIDIOC_REQBUFS: {
      auto* r = static_cast<v4l2_requestbuffers*>(arg);
      if (r->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || r->memory != V4L2_MEMORY_MMAP) return -EINVAL;
      if (streaming_) return -EBUSY;
      free_buffers();
      if (r->count == 0) return 0;
      const std::uint32_t n = std::min(r->count, cfg_.max_buffers);
      v4l2_format f{};
      fill_format(&f);
      slot_ = (static_cast<std::size_t>(f.fmt.pix.sizeimage) + 4095) / 4096 * 4096;
      mem_ = allocate ? allocate(slot_ * n) : nullptr;
      if (!mem_) return -ENOMEM;
      bufs_.assign(n, Buf{});
      r->count = n;
      return 0;
    }
    case VIDIOC_QUERYBUF:
    case VIDIOC_QBUF:
    case VIDIOC_DQBUF: {
      auto* b = static_cast<v4l2_buffer*>(arg);
      if (b->type != V4L2_BUF_TYPE_VIDEO_CAPTURE || b->memory != V4L2_MEMORY_MMAP) return -EINVAL;
      v4l2_format f{};
      fill_format(&f);
      if (request == VIDIOC_DQBUF) {
        if (!streaming_) return -EINVAL;
        if (done_.empty()) return -EAGAIN;
        const std::uint32_t i = done_.front();
        done_.pop_front();
        Buf& x = bufs_[i];
        x.done = false;
        std::memset(b, 0, sizeof *b);
        b->index = i;
        b->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
        b->memory = V4L2_MEMORY_MMAP;
        b->bytesused = f.fmt.pix.sizeimage;
        b->length = static_cast<std::uint32_t>(slot_);
        b->m.offset = static_cast<std::uint32_t>(i * slot_);
        b->sequence = x.seq;
        b->flags = V4L2_BUF_FLAG_MAPPED | V4L2_BUF_FLAG_TIMESTAMP_MONOTONIC | x.flags;
        b->field = V4L2_FIELD_NONE;
        const std::int64_t ts = frame_timestamp_us(x.seq);
        b->timestamp.tv_sec = ts / 1000000;
        b->timestamp.tv_usec = ts % 1000000;
        return 0;
      }
      if (b->index >= bufs_.size()) return -EINVAL;
      Buf& x = bufs_[b->index];
      if (request == VIDIOC_QUERYBUF) {
        const std::uint32_t i = b->index;
        std::memset(b, 0, sizeof *b);
        b->index = i;
        b->type = V4L2_BUF_TYPE_VIDEO_CAPTURE;
        b->memory = V4L2_MEMORY_MMAP;
        b->length = f.fmt.pix.sizeimage;
        b->m.offset = static_cast<std::uint32_t>(i * slot_);
        b->flags = V4L2_BUF_FLAG_MAPPED | (x.queued ? V4L2_BUF_FLAG_QUEUED : 0) |
                   (x.done ? V4L2_BUF_FLAG_DONE : 0);
        return 0;
      }
      if (x.queued || x.done) return -EINVAL;
      x.queued = true;
      queued_.push_back(b->index);
      return 0;
    }
    case VIDIOC_STREAMON:
    case VIDIOC_STREAMOFF: {
      const int type = *static_cast<int*>(arg);
      if (type != V4L2_BUF_TYPE_VIDEO_CAPTURE) return -EINVAL;
      if (request == VIDIOC_STREAMON) {
        if (bufs_.empty()) return -EINVAL;
        streaming_ = true;
      } else {
        streaming_ = false;
        for (Buf& x : bufs_) x = Buf{};
        queued_.clear();
        done_.clear();
      }
      return 0;
    }
    default:
      return -ENOTTY;
  }
}

}  // namespace fakev4l2
