// Subcommand registry for the palmtree CLI. Each subcommand lives in its own cmd_*.cpp and
// registers itself with a static Registrar, so adding one touches no other file.
#pragma once

#include <palmtree/train/datasets.h>
#include <palmtree/types.h>

#include <CLI/CLI.hpp>
#include <array>
#include <functional>
#include <string>
#include <vector>

namespace palmtree::cli {

// setup() adds the subcommand's options to `sub` and returns the function run when it is
// selected; that function returns the process exit code.
using Setup = std::function<std::function<int()>(CLI::App& sub)>;

struct CommandSpec {
  std::string name;
  std::string help;
  Setup setup;
};

std::vector<CommandSpec>& registry();

struct Registrar {
  Registrar(std::string name, std::string help, Setup setup) {
    registry().push_back({std::move(name), std::move(help), std::move(setup)});
  }
};

// Path of the bundled default model directory (models/ of the source tree or installed).
std::string models_dir();
// The process's command line (argv[1..]), as main() received it.
std::vector<std::string>& command_line();

// "fx,fy,cx,cy,width,height" (--intrinsics of synth and show) -> Intrinsics; throws
// train::Error naming the option and the bad value.
Intrinsics parse_intrinsics(const std::string& s);
// "fx,fy,cx,cy" (--intrinsics of the commands reading PNG datasets: eval, train) -> the four
// values (finite, focal lengths > 0); throws train::Error naming --intrinsics otherwise.
std::array<float, 4> parse_camera(const std::string& s);
// --intrinsics of the commands reading one frame (estimate, show, normals): "fx,fy,cx,cy" (the
// image size is the frame's) or "fx,fy,cx,cy,width,height"; empty leaves the format's camera.
void apply_intrinsics(const std::string& s, train::LoadOptions& lo);
// The one-line stderr warning for a generic PNG read without --intrinsics (the MSRA camera
// scaled to the frame was assumed); nothing otherwise.
void warn_assumed_camera(const char* command, const train::LoadedFrame& lf);

// --unit MM of the commands that read one frame: 0 (not given) leaves the format's own unit;
// anything else must be > 0. Applied to the frame loader's options.
void apply_depth_unit(float unit_mm, train::LoadOptions& lo);

}  // namespace palmtree::cli
