#include <palmtree/pipeline.h>
#include <palmtree/train/frame.h>
#include <palmtree/train/metrics.h>
#include <palmtree/train/renderer.h>

#include <Eigen/Geometry>
#include <algorithm>
#include <cmath>
#include <cstdio>
#include <fstream>
#include <limits>
#include <map>
#include <nlohmann/json.hpp>
#include <sstream>

namespace palmtree::train {

namespace {
constexpr double kRadToDeg = 57.29577951308232;
}

PalmAngles palm_viewpoint(const Joints& gt) {
  // The palm's frame from the joints: y from the wrist to the middle MCP (toward the fingers),
  // x toward the thumb side, z = x cross y out of the palm.
  const Eigen::Vector3f y = (gt[kMiddleMcp] - gt[kWrist]).normalized();
  Eigen::Vector3f x = gt[kIndexMcp] - gt[kLittleMcp];
  x = (x - x.dot(y) * y).normalized();
  const Eigen::Vector3f z = x.cross(y);
  // The renderer's convention (docs/renderer.md): camera_from_hand = Rz(roll) Rx(pitch)
  // Ry(yaw) diag(1, -1, -1). With M = [x y z] diag(1, -1, -1) = Rz Rx Ry, M's last row is
  // (-cos p sin y, sin p, cos p cos y) whatever the roll: pitch = asin(M21), yaw =
  // atan2(-M20, M22). Pitch > 0 tips the fingers toward the camera, yaw > 0 brings the thumb
  // side toward it.
  const float m20 = x.z(), m21 = -y.z(), m22 = -z.z();
  PalmAngles v;
  v.pitch_deg = static_cast<float>(std::asin(std::clamp(m21, -1.0f, 1.0f)) * kRadToDeg);
  v.yaw_deg = static_cast<float>(std::atan2(-m20, m22) * kRadToDeg);
  return v;
}

int evaluate_synthetic(const PoseModelView& view, const SynthGenerator& gen, int frames,
                       PoseMetrics& metrics) {
  PosePipeline pipe;
  int w = 0, h = 0, missed = 0;
  for (int i = 0; i < frames; ++i) {
    const Frame f = gen.render(static_cast<std::uint64_t>(i));
    if (f.width() != w || f.height() != h) {
      if (!pipe.init(view, f.width(), f.height()))
        throw Error("cannot initialise the pipeline for a " + std::to_string(f.width()) + "x" +
                    std::to_string(f.height()) + " frame");
      w = f.width();
      h = f.height();
    }
    const PoseResult r = pipe.estimate(f.view());
    missed += r.found ? 0 : 1;
    metrics.add(r.joints, f.joints, r.total_us / 1000.0);
    if (f.gesture >= 0 && view.has_gesture()) metrics.add_gesture(f.gesture, r.gesture);
  }
  return missed;
}

void PoseMetrics::add_gesture(int truth, int estimate) {
  if (truth < 0 || truth >= kNumGestures) return;
  if (estimate < -1 || estimate >= kNumGestures) estimate = -1;
  ++gesture_frames_;
  gesture_correct_ += truth == estimate ? 1 : 0;
  ++confusion_[static_cast<std::size_t>(truth)][static_cast<std::size_t>(estimate + 1)];
}

float hand_length(const Joints& j) {
  return (j[kMiddleMcp] - j[kWrist]).norm() + (j[kMiddleMcp + 1] - j[kMiddleMcp]).norm() +
         (j[kMiddleMcp + 2] - j[kMiddleMcp + 1]).norm() +
         (j[kMiddleMcp + 3] - j[kMiddleMcp + 2]).norm();
}

std::vector<PoseMetrics::LengthBin> PoseMetrics::error_by_hand_length() const {
  constexpr int kBins = 5;  // 140-160 (and shorter), ..., 220-240 (and longer)
  std::array<double, kBins> sum{}, ok{};
  std::array<int, kBins> n{};
  for (std::size_t i = 0; i < length_.size(); ++i) {
    const int b =
        std::clamp(static_cast<int>(std::floor((length_[i] - 140.f) / 20.f)), 0, kBins - 1);
    sum[static_cast<std::size_t>(b)] += mean_[i];
    ok[static_cast<std::size_t>(b)] += worst_[i] <= 40.0 ? 1 : 0;
    ++n[static_cast<std::size_t>(b)];
  }
  std::vector<LengthBin> out;
  for (int b = 0; b < kBins; ++b)
    if (n[static_cast<std::size_t>(b)] > 0)
      out.push_back({140.f + 20.f * static_cast<float>(b),
                     sum[static_cast<std::size_t>(b)] / n[static_cast<std::size_t>(b)],
                     ok[static_cast<std::size_t>(b)] / n[static_cast<std::size_t>(b)],
                     n[static_cast<std::size_t>(b)]});
  return out;
}

void PoseMetrics::add(const Joints& estimate, const Joints& gt, double ms) {
  double worst = 0, sum = 0;
  int worst_j = 0;
  std::array<float, kNumJoints> err{};
  for (int j = 0; j < kNumJoints; ++j) {
    const double e = (estimate[j] - gt[j]).norm();
    err[static_cast<std::size_t>(j)] = static_cast<float>(e);
    joint_sum_[j] += e;
    sum += e;
    if (e > worst) {
      worst = e;
      worst_j = j;
    }
  }
  worst_.push_back(worst);
  worst_joint_.push_back(worst_j);
  joint_err_.push_back(err);
  mean_.push_back(sum / kNumJoints);
  ms_.push_back(ms);
  view_.push_back(palm_viewpoint(gt));
  length_.push_back(hand_length(gt));
  Eigen::Vector3f pe = estimate[kWrist], pt = gt[kWrist];
  for (int f = 0; f < kNumFingers; ++f) {
    pe += estimate[finger_joint(f, 0)];
    pt += gt[finger_joint(f, 0)];
  }
  const float off = (pe - pt).norm() / 6.f;
  palm_off_.push_back(std::isfinite(off) ? off : std::numeric_limits<float>::infinity());
}

double PoseMetrics::wrong_blob_rate() const {
  if (palm_off_.empty()) return 0.0;
  const auto n = std::count_if(palm_off_.begin(), palm_off_.end(),
                               [](float d) { return !(d <= kWrongBlobMm); });
  return static_cast<double>(n) / static_cast<double>(palm_off_.size());
}

std::array<int, kNumJoints> PoseMetrics::failures_by_joint(double threshold_mm) const {
  std::array<int, kNumJoints> r{};
  for (std::size_t i = 0; i < worst_.size(); ++i)
    if (worst_[i] > threshold_mm) ++r[static_cast<std::size_t>(worst_joint_[i])];
  return r;
}

double PoseMetrics::mean_error_mm() const {
  if (mean_.empty()) return 0;
  double s = 0;
  for (double m : mean_) s += m;
  return s / static_cast<double>(mean_.size());
}

std::array<double, kNumJoints> PoseMetrics::per_joint_mm() const {
  std::array<double, kNumJoints> r{};
  if (worst_.empty()) return r;
  for (int j = 0; j < kNumJoints; ++j) r[j] = joint_sum_[j] / static_cast<double>(worst_.size());
  return r;
}

double PoseMetrics::success_rate(double threshold_mm) const {
  if (worst_.empty()) return 0;
  const auto n =
      std::count_if(worst_.begin(), worst_.end(), [&](double w) { return w <= threshold_mm; });
  return static_cast<double>(n) / static_cast<double>(worst_.size());
}

double PoseMetrics::median_ms() const {
  if (ms_.empty()) return 0;
  std::vector<double> v = ms_;
  std::nth_element(v.begin(), v.begin() + static_cast<std::ptrdiff_t>(v.size() / 2), v.end());
  return v[v.size() / 2];
}

std::vector<PoseMetrics::Bin> PoseMetrics::bins(bool yaw, float bin_deg) const {
  std::map<int, std::pair<double, int>> acc;
  for (std::size_t i = 0; i < mean_.size(); ++i) {
    const float a = yaw ? view_[i].yaw_deg : view_[i].pitch_deg;
    const int b = static_cast<int>(std::floor(a / bin_deg));
    acc[b].first += mean_[i];
    acc[b].second += 1;
  }
  std::vector<Bin> out;
  for (auto& [b, v] : acc)
    out.push_back({(static_cast<float>(b) + 0.5f) * bin_deg, v.first / v.second, v.second});
  return out;
}
std::vector<PoseMetrics::Bin> PoseMetrics::error_by_yaw(float bin_deg) const {
  return bins(true, bin_deg);
}
std::vector<PoseMetrics::Bin> PoseMetrics::error_by_pitch(float bin_deg) const {
  return bins(false, bin_deg);
}

std::string PoseMetrics::to_json() const {
  nlohmann::json j;
  j["frames"] = frames();
  j["mean_error_mm"] = mean_error_mm();
  const auto pj = per_joint_mm();
  j["per_joint_mm"] = std::vector<double>(pj.begin(), pj.end());
  nlohmann::json sr = nlohmann::json::object();
  for (int d = 0; d <= kMaxThreshold; d += 10) sr[std::to_string(d)] = success_rate(d);
  j["success_rate"] = sr;
  j["ms_per_frame"] = median_ms();
  auto bins_json = [](const std::vector<Bin>& b) {
    nlohmann::json a = nlohmann::json::array();
    for (const Bin& x : b)
      a.push_back({{"centre_deg", x.centre_deg}, {"mean_mm", x.mean_mm}, {"frames", x.frames}});
    return a;
  };
  j["error_by_yaw"] = bins_json(error_by_yaw());
  j["error_by_pitch"] = bins_json(error_by_pitch());
  j["beyond_80mm"] = beyond_rate(80);
  j["wrong_blob"] = wrong_blob_rate();
  nlohmann::json lb = nlohmann::json::array();
  for (const LengthBin& b : error_by_hand_length())
    lb.push_back({{"from_mm", b.from_mm},
                  {"to_mm", b.from_mm + 20},
                  {"mean_mm", b.mean_mm},
                  {"within_40mm", b.within40},
                  {"frames", b.frames}});
  j["error_by_hand_length"] = lb;
  const auto fails = failures_by_joint(40);
  j["failures_40mm"] = std::vector<int>(fails.begin(), fails.end());
  if (gesture_frames_ > 0) {
    nlohmann::json conf = nlohmann::json::object();
    for (int g = 0; g < kNumGestures; ++g) {
      nlohmann::json row = nlohmann::json::object();
      const auto& c = confusion_[static_cast<std::size_t>(g)];
      if (c[0]) row["none"] = c[0];
      for (int e = 0; e < kNumGestures; ++e)
        if (c[static_cast<std::size_t>(e + 1)]) row[kGestureNames[e]] = c[e + 1];
      conf[kGestureNames[g]] = row;
    }
    j["gesture"] = {
        {"frames", gesture_frames_}, {"accuracy", gesture_accuracy()}, {"confusion", conf}};
  }
  nlohmann::json frames_json = nlohmann::json::array();
  for (std::size_t i = 0; i < worst_.size(); ++i)
    frames_json.push_back({{"mean_mm", mean_[i]},
                           {"worst_mm", worst_[i]},
                           {"worst_joint", worst_joint_[i]},
                           {"joint_mm", joint_err_[i]},
                           {"palm_mm", palm_off_[i]},
                           {"yaw_deg", view_[i].yaw_deg},
                           {"pitch_deg", view_[i].pitch_deg}});
  j["per_frame"] = frames_json;
  return j.dump(2);
}

std::string PoseMetrics::to_text() const {
  std::ostringstream o;
  char buf[160];
  std::snprintf(buf, sizeof buf, "frames %d  mean joint error %.2f mm  median %.3f ms/frame\n",
                frames(), mean_error_mm(), median_ms());
  o << buf << "success rate (worst joint <= D mm):";
  for (int d = 0; d <= kMaxThreshold; d += 10) {
    std::snprintf(buf, sizeof buf, " %d:%.0f%%", d, 100 * success_rate(d));
    o << buf;
  }
  o << "\nper joint (mm):\n";
  const auto pj = per_joint_mm();
  for (int j = 0; j < kNumJoints; ++j) {
    std::snprintf(buf, sizeof buf, "  %-11s %6.2f%s", kJointNames[j], pj[j],
                  (j % 4 == 0) ? "\n" : "");
    o << buf;
  }
  auto print_bins = [&](const char* name, const std::vector<Bin>& b) {
    o << name << ":";
    for (const Bin& x : b) {
      std::snprintf(buf, sizeof buf, " %+.0f:%.1f(%d)", x.centre_deg, x.mean_mm, x.frames);
      o << buf;
    }
    o << "\n";
  };
  print_bins("error by yaw (deg:mm(frames))", error_by_yaw());
  print_bins("error by pitch", error_by_pitch());
  std::snprintf(buf, sizeof buf, "frames with a joint more than 80 mm off: %.1f%%\n",
                100 * beyond_rate(80));
  o << buf;
  std::snprintf(buf, sizeof buf, "frames on the wrong blob (palm centre > %.0f mm off): %.1f%%\n",
                kWrongBlobMm, 100 * wrong_blob_rate());
  o << buf << "error by hand length (mm: mean mm, within 40 mm, frames):";
  for (const LengthBin& b : error_by_hand_length()) {
    std::snprintf(buf, sizeof buf, " %.0f-%.0f: %.1f %.0f%% (%d)", b.from_mm, b.from_mm + 20,
                  b.mean_mm, 100 * b.within40, b.frames);
    o << buf;
  }
  o << "\n";
  if (gesture_frames_ > 0) {
    std::snprintf(buf, sizeof buf, "gesture accuracy %.1f%% (%d frames with a gesture label)\n",
                  100 * gesture_accuracy(), gesture_frames_);
    o << buf;
  }
  const auto fails = failures_by_joint(40);
  int failed = 0;
  for (int c : fails) failed += c;
  if (failed > 0) {
    std::snprintf(buf, sizeof buf, "worst joint of the %d frames beyond 40 mm:", failed);
    o << buf;
    for (int j = 0; j < kNumJoints; ++j) {
      if (fails[j] == 0) continue;
      std::snprintf(buf, sizeof buf, " %s %d", kJointNames[j], fails[j]);
      o << buf;
    }
    o << "\n";
  }
  return o.str();
}

void write_text_file(const std::string& path, const std::string& text) {
  std::ofstream f(path, std::ios::binary);
  if (!f) throw Error(path + ": cannot open for writing");
  f << text;
  if (!f.flush()) throw Error(path + ": write failed");
}

void PoseMetrics::write_plots(const std::string& dir) const {
  Series sr{"palmtree", {}, {}};
  for (int d = 0; d <= kMaxThreshold; ++d) {
    sr.x.push_back(d);
    sr.y.push_back(100 * success_rate(d));
  }
  write_text_file(dir + "/success_rate.svg",
                  svg_line_chart("Frames with all joints within D", "D (mm)", "frames (%)", {sr}));
  const auto pj = per_joint_mm();
  write_text_file(dir + "/per_joint.svg",
                  svg_bar_chart("Mean error per joint", "mm",
                                std::vector<std::string>(kJointNames.begin(), kJointNames.end()),
                                std::vector<double>(pj.begin(), pj.end())));
  auto view_series = [](const std::vector<Bin>& b) {
    Series s{"mean joint error", {}, {}};
    for (const Bin& x : b) {
      s.x.push_back(x.centre_deg);
      s.y.push_back(x.mean_mm);
    }
    return s;
  };
  write_text_file(dir + "/error_by_yaw.svg",
                  svg_line_chart("Error by yaw", "yaw (deg)", "mean error (mm)",
                                 {view_series(error_by_yaw())}));
  write_text_file(dir + "/error_by_pitch.svg",
                  svg_line_chart("Error by pitch", "pitch (deg)", "mean error (mm)",
                                 {view_series(error_by_pitch())}));
}

// --- SVG --------------------------------------------------------------------------------------
namespace {

constexpr double kW = 640, kH = 400, kL = 70, kR = 20, kT = 40, kB = 90;
const char* kColours[] = {"#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"};

std::string esc(const std::string& s) {
  std::string o;
  for (char c : s) {
    if (c == '<')
      o += "&lt;";
    else if (c == '>')
      o += "&gt;";
    else if (c == '&')
      o += "&amp;";
    else
      o += c;
  }
  return o;
}

// A "nice" tick step for a range.
double nice_step(double range, int ticks) {
  if (range <= 0) return 1;
  const double raw = range / ticks;
  const double mag = std::pow(10.0, std::floor(std::log10(raw)));
  const double n = raw / mag;
  return (n < 1.5 ? 1 : n < 3 ? 2 : n < 7 ? 5 : 10) * mag;
}

struct Axes {
  double x0, x1, y0, y1;
  double px(double x) const { return kL + (x - x0) / (x1 - x0) * (kW - kL - kR); }
  double py(double y) const { return kH - kB + (y0 - y) / (y1 - y0) * (kH - kT - kB) * 1.0; }
};

std::string header(const std::string& title) {
  std::ostringstream o;
  o << "<svg xmlns=\"http://www.w3.org/2000/svg\" width=\"" << kW << "\" height=\"" << kH
    << "\" font-family=\"sans-serif\" font-size=\"12\">\n"
    << "<rect width=\"100%\" height=\"100%\" fill=\"white\"/>\n"
    << "<text x=\"" << kW / 2 << "\" y=\"22\" text-anchor=\"middle\" font-size=\"15\">"
    << esc(title) << "</text>\n";
  return o.str();
}

std::string y_axis(const Axes& a, const std::string& ylabel) {
  std::ostringstream o;
  const double step = nice_step(a.y1 - a.y0, 5);
  for (double y = std::ceil(a.y0 / step) * step; y <= a.y1 + 1e-9; y += step) {
    o << "<line x1=\"" << kL << "\" x2=\"" << kW - kR << "\" y1=\"" << a.py(y) << "\" y2=\""
      << a.py(y) << "\" stroke=\"#ddd\"/>\n";
    o << "<text x=\"" << kL - 6 << "\" y=\"" << a.py(y) + 4 << "\" text-anchor=\"end\">" << y
      << "</text>\n";
  }
  o << "<text transform=\"translate(16," << (kT + kH - kB) / 2
    << ") rotate(-90)\" text-anchor=\"middle\">" << esc(ylabel) << "</text>\n";
  o << "<line x1=\"" << kL << "\" x2=\"" << kL << "\" y1=\"" << kT << "\" y2=\"" << kH - kB
    << "\" stroke=\"black\"/>\n";
  o << "<line x1=\"" << kL << "\" x2=\"" << kW - kR << "\" y1=\"" << kH - kB << "\" y2=\""
    << kH - kB << "\" stroke=\"black\"/>\n";
  return o.str();
}

}  // namespace

std::string svg_line_chart(const std::string& title, const std::string& xlabel,
                           const std::string& ylabel, const std::vector<Series>& series) {
  Axes a{1e300, -1e300, 0, -1e300};
  for (const Series& s : series)
    for (std::size_t i = 0; i < s.x.size(); ++i) {
      a.x0 = std::min(a.x0, s.x[i]);
      a.x1 = std::max(a.x1, s.x[i]);
      a.y0 = std::min(a.y0, s.y[i]);
      a.y1 = std::max(a.y1, s.y[i]);
    }
  if (a.x0 > a.x1) a = Axes{0, 1, 0, 1};
  if (a.x1 - a.x0 < 1e-9) a.x1 = a.x0 + 1;
  a.y1 = a.y1 <= a.y0 ? a.y0 + 1 : a.y1 * 1.05;
  std::ostringstream o;
  o << header(title) << y_axis(a, ylabel);
  const double step = nice_step(a.x1 - a.x0, 8);
  for (double x = std::ceil(a.x0 / step) * step; x <= a.x1 + 1e-9; x += step)
    o << "<text x=\"" << a.px(x) << "\" y=\"" << kH - kB + 16 << "\" text-anchor=\"middle\">" << x
      << "</text>\n";
  o << "<text x=\"" << (kL + kW - kR) / 2 << "\" y=\"" << kH - kB + 36
    << "\" text-anchor=\"middle\">" << esc(xlabel) << "</text>\n";
  for (std::size_t k = 0; k < series.size(); ++k) {
    const Series& s = series[k];
    const char* col = kColours[k % 6];
    o << "<polyline fill=\"none\" stroke=\"" << col << "\" stroke-width=\"2\" points=\"";
    for (std::size_t i = 0; i < s.x.size(); ++i) o << a.px(s.x[i]) << "," << a.py(s.y[i]) << " ";
    o << "\"/>\n";
    for (std::size_t i = 0; i < s.x.size() && s.x.size() <= 40; ++i)
      o << "<circle cx=\"" << a.px(s.x[i]) << "\" cy=\"" << a.py(s.y[i]) << "\" r=\"3\" fill=\""
        << col << "\"/>\n";
    o << "<text x=\"" << kL + 10 << "\" y=\"" << kH - 30 + 14 * static_cast<double>(k)
      << "\" fill=\"" << col << "\">" << esc(s.label) << "</text>\n";
  }
  o << "</svg>\n";
  return o.str();
}

std::string svg_bar_chart(const std::string& title, const std::string& ylabel,
                          const std::vector<std::string>& categories,
                          const std::vector<double>& values) {
  Axes a{0, static_cast<double>(std::max<std::size_t>(1, categories.size())), 0, 1};
  for (double v : values) a.y1 = std::max(a.y1, v * 1.05);
  std::ostringstream o;
  o << header(title) << y_axis(a, ylabel);
  const double bw = (a.px(1) - a.px(0)) * 0.7;
  for (std::size_t i = 0; i < categories.size() && i < values.size(); ++i) {
    const double cx = a.px(static_cast<double>(i) + 0.5);
    o << "<rect x=\"" << cx - bw / 2 << "\" y=\"" << a.py(values[i]) << "\" width=\"" << bw
      << "\" height=\"" << a.py(0) - a.py(values[i]) << "\" fill=\"" << kColours[0] << "\"/>\n";
    o << "<text transform=\"translate(" << cx + 4 << "," << kH - kB + 8
      << ") rotate(60)\" font-size=\"10\">" << esc(categories[i]) << "</text>\n";
  }
  o << "</svg>\n";
  return o.str();
}

}  // namespace palmtree::train
