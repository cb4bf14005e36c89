// The palmtree CLI: git-style subcommands, --help on each, errors on stderr, non-zero exit.
#include <palmtree/platform/libcamera_source.h>
#include <palmtree/platform/synth_source.h>
#include <palmtree/train/comm.h>

#include <algorithm>
#include <cstdio>
#include <cstdlib>
#include <exception>

#include "command.h"

namespace palmtree::cli {

std::vector<CommandSpec>& registry() {
  static std::vector<CommandSpec> r;
  return r;
}

std::vector<std::string>& command_line() {
  static std::vector<std::string> args;
  return args;
}

std::string models_dir() {
  if (const char* env = std::getenv("PALMTREE_MODELS_DIR")) return env;
  return PALMTREE_MODELS_DIR;
}

}  // namespace palmtree::cli

int main(int argc, char** argv) {
  using namespace palmtree::cli;
  // Under mpirun or srun (and built with PALMTREE_MPI), the ranks of MPI_COMM_WORLD: `train`
  // trains data-parallel on them; other commands run on each rank alone.
  palmtree::train::init_world(&argc, &argv);
  struct Finalize {
    ~Finalize() { palmtree::train::finalize_world(); }
  } finalize;
  const bool rank0 = palmtree::train::world().rank() == 0;
  for (int i = 1; i < argc; ++i) command_line().emplace_back(argv[i]);
  // The sources implemented outside source.cpp, for every command that opens one (run, record).
  palmtree::platform::register_synth_source();
#ifdef PALMTREE_HAVE_LIBCAMERA
  palmtree::platform::register_libcamera_source();
#endif
  CLI::App app{"palmtree: hand pose from a single depth image (Direction matters, ECCV 2016)"};
  app.require_subcommand(1);
  auto& cmds = registry();
  std::sort(cmds.begin(), cmds.end(), [](auto& a, auto& b) { return a.name < b.name; });
  std::vector<std::pair<CLI::App*, std::function<int()>>> subs;
  for (auto& c : cmds) {
    CLI::App* sub = app.add_subcommand(c.name, c.help);
    subs.emplace_back(sub, c.setup(*sub));
  }
  try {
    app.parse(argc, argv);
  } catch (const CLI::ParseError& e) {
    if (!rank0) return e.get_exit_code();  // every rank parsed the same arguments: one message
    return app.exit(e);
  }
  for (auto& [sub, run] : subs) {
    if (sub->parsed()) {
      try {
        return run();
      } catch (const palmtree::train::RankFailed& e) {
        // Every rank has the failing rank's message: rank 0 prints it.
        if (rank0)
          std::fprintf(stderr, "palmtree %s: error: %s\n", sub->get_name().c_str(), e.what());
        return 1;
      } catch (const std::exception& e) {
        std::fprintf(stderr, "palmtree %s: error: %s\n", sub->get_name().c_str(), e.what());
        return 1;
      }
    }
  }
  return 2;
}
