// Whole MSRA trees (P0..P8/<gesture>/): folder listing, global indexing, subject splits.
#include <palmtree/train/datasets.h>

#include <algorithm>
#include <cctype>
#include <filesystem>
#include <set>

namespace palmtree::train {
namespace fs = std::filesystem;

namespace {

bool has_joint_file(const fs::path& p) {
  std::error_code ec;
  return fs::is_regular_file(p / "joint.txt", ec);
}

// "P3" -> 3, anything else -> -1.
int subject_from_name(const std::string& name) {
  if (name.size() < 2 || (name[0] != 'P' && name[0] != 'p') || name.size() > 4) return -1;
  int s = 0;
  for (std::size_t i = 1; i < name.size(); ++i) {
    if (name[i] < '0' || name[i] > '9') return -1;
    s = 10 * s + (name[i] - '0');
  }
  return s;
}

// Natural order: gesture names like "1", "2", ..., "IP", "MP" sort numerically first.
bool natural_less(const std::string& a, const std::string& b) {
  const bool da = !a.empty() &&
                  std::all_of(a.begin(), a.end(), [](char c) { return c >= '0' && c <= '9'; }) &&
                  a.size() < 9;
  const bool db = !b.empty() &&
                  std::all_of(b.begin(), b.end(), [](char c) { return c >= '0' && c <= '9'; }) &&
                  b.size() < 9;
  if (da && db) return std::stoi(a) < std::stoi(b);
  if (da != db) return da;
  return a < b;
}

std::vector<fs::path> sorted_subdirs(const fs::path& p) {
  std::vector<fs::path> out;
  std::error_code ec;
  for (const auto& e : fs::directory_iterator(p, ec))
    if (e.is_directory(ec)) out.push_back(e.path());
  std::sort(out.begin(), out.end(), [](const fs::path& a, const fs::path& b) {
    return natural_less(a.filename().string(), b.filename().string());
  });
  return out;
}

}  // namespace

int msra_subject(const std::string& folder) {
  fs::path p(folder);
  while (!p.empty() && p.filename().empty()) p = p.parent_path();  // trailing slash
  const int self = subject_from_name(p.filename().string());
  if (self >= 0 && !has_joint_file(p)) return self;
  return subject_from_name(p.parent_path().filename().string());
}

std::vector<std::string> list_msra_folders(const std::string& root) {
  std::error_code ec;
  if (!fs::is_directory(root, ec)) throw Error(root + ": not a directory");
  const fs::path r(root);
  if (has_joint_file(r)) return {root};
  std::vector<std::string> out;
  auto subjects = sorted_subdirs(r);
  std::sort(subjects.begin(), subjects.end(), [](const fs::path& a, const fs::path& b) {
    const int sa = subject_from_name(a.filename().string());
    const int sb = subject_from_name(b.filename().string());
    if (sa != sb) return sa < sb;
    return natural_less(a.filename().string(), b.filename().string());
  });
  for (const auto& s : subjects) {
    if (has_joint_file(s)) {  // a subject folder given directly as a root of gestures
      out.push_back(s.string());
      continue;
    }
    for (const auto& g : sorted_subdirs(s))
      if (has_joint_file(g)) out.push_back(g.string());
  }
  if (out.empty())
    throw Error(root +
                ": no MSRA gesture folders found (expected <root>/P<k>/<gesture>/joint.txt)");
  return out;
}

Dataset::Dataset(const std::string& root, ReadOptions opts)
    : Dataset(list_msra_folders(root), opts) {}

Dataset::Dataset(const std::vector<std::string>& folders, ReadOptions opts) {
  folders_.reserve(folders.size());
  for (const auto& f : folders) {
    folders_.emplace_back(f, opts);
    subject_.push_back(msra_subject(f));
    start_.push_back(total_);
    total_ += folders_.back().size();
  }
}

std::pair<std::size_t, std::size_t> Dataset::locate(std::size_t i) const {
  if (i >= total_)
    throw Error("dataset: frame " + std::to_string(i) + " out of range (" + std::to_string(total_) +
                " frames)");
  // Last folder whose start is <= i (empty folders share a start with the next one).
  const auto it = std::upper_bound(start_.begin(), start_.end(), i);
  std::size_t k = static_cast<std::size_t>(it - start_.begin()) - 1;
  while (i - start_[k] >= folders_[k].size()) ++k;
  return {k, i - start_[k]};
}

Frame Dataset::load(std::size_t i) const {
  const auto [k, j] = locate(i);
  return folders_[k].load(j);
}

bool Dataset::try_load(std::size_t i, Frame& out) const {
  const auto [k, j] = locate(i);
  return folders_[k].try_load(j, out);
}

int Dataset::subject(std::size_t i) const { return subject_[locate(i).first]; }

std::vector<int> Dataset::subjects() const {
  std::set<int> s;
  for (std::size_t k = 0; k < folders_.size(); ++k)
    if (folders_[k].size() > 0) s.insert(subject_[k]);
  return {s.begin(), s.end()};
}

std::size_t Dataset::skipped() const {
  std::size_t n = 0;
  for (const auto& f : folders_) n += f.skipped();
  return n;
}

Split leave_one_subject_out(const Dataset& ds, int subject) {
  Split s;
  for (std::size_t i = 0; i < ds.size(); ++i)
    (ds.subject(i) == subject ? s.test : s.train).push_back(i);
  if (s.test.empty())
    throw Error("leave_one_subject_out: subject " + std::to_string(subject) +
                " has no frames in the dataset");
  return s;
}

}  // namespace palmtree::train
