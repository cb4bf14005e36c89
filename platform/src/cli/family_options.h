// The renderer's settings family on the command line (train::SynthConfig, docs/renderer.md),
// shared by synth, eval and train: --family first, then the single options override it.
#pragma once

#include <palmtree/train/frame.h>
#include <palmtree/train/renderer.h>

#include <CLI/CLI.hpp>
#include <string>
#include <vector>

namespace palmtree::cli {

struct FamilyOptions {
  std::string family = "default";
  std::string surface;  // "", "sphere", "ellipsoid"
  float ellipsoid_fraction = -1.0f;
  std::vector<float> hand_length, forearm;
  bool proportions = false, sensor_family = false, camera_family = false, clutter = false;
  float clutter_fraction = -1.0f;
  std::string poses;   // "", "random", "gestures", "mixed"
  std::string sensor;  // "": drawn; else one member of the sensor family

  void add(CLI::App& sub) {
    sub.add_option("--family", family,
                   "Synthetic: shape/scene family: default|random (randomised proportions, hand "
                   "length 140-235, forearm 20-400, sensor family)|cross (random + ellipsoid "
                   "surface: the held-out cross-model set)|cross-camera (cross + per-frame "
                   "cameras); the options below override it")
        ->check(CLI::IsMember({"default", "random", "cross", "cross-camera"}))
        ->capture_default_str();
    sub.add_option("--surface", surface,
                   "Synthetic: hand surface model: sphere (sphere-mesh, default) or ellipsoid")
        ->check(CLI::IsMember({"sphere", "ellipsoid"}));
    sub.add_option("--ellipsoid-fraction", ellipsoid_fraction,
                   "Synthetic, sphere surface: fraction of frames drawn with the ellipsoid one");
    sub.add_option("--hand-length", hand_length,
                   "Synthetic: hand length range, mm (A B; default 165 205 = N(185, 10) "
                   "clamped; any other range is uniform)")
        ->expected(2);
    sub.add_flag("--proportions", proportions,
                 "Synthetic: randomise the palm/finger proportions and thickness (independent "
                 "of size)");
    sub.add_option("--forearm", forearm,
                   "Synthetic: forearm length range past the wrist, mm (A B, e.g. 20 400; also "
                   "varies its thickness, sleeves and wrist bands; default: the 360-540 mm forearm "
                   "of two pills)")
        ->expected(2);
    sub.add_flag("--sensor-family", sensor_family,
                 "Synthetic: per frame one sensor model of the family (Gaussian, Kinect-v1 "
                 "disparity quantisation, ToF flying pixels, structured-light shadows, holes, "
                 "smoothing)");
    sub.add_option("--sensor", sensor,
                   "Synthetic: every frame with this member of the sensor family (the rest of "
                   "the frame as drawn; implies --sensor-family)")
        ->check(CLI::IsMember(
            {"gaussian", "kinect1", "tof", "structured-light", "holes", "smoothing"}));
    sub.add_flag("--camera-family", camera_family,
                 "Synthetic: per-frame cameras (320x240 and 640x480, 60-90 deg)");
    sub.add_flag("--clutter", clutter, "Synthetic: a wall, table and/or torso behind every hand");
    sub.add_option("--clutter-fraction", clutter_fraction,
                   "Synthetic: the clutter behind this fraction of the hands");
    sub.add_option("--poses", poses,
                   "Synthetic articulations: random, gestures (the 17 MSRA gestures, jittered) "
                   "or mixed (half each; the default)")
        ->check(CLI::IsMember({"random", "gestures", "mixed"}));
  }

  void apply(train::SynthConfig& cfg) const {
    if (!train::apply_family(family, cfg))
      throw train::Error("--family " + family + ": expected " + std::string(train::kFamilyNames));
    if (surface == "ellipsoid") cfg.surface = train::HandSurface::kEllipsoid;
    if (surface == "sphere") cfg.surface = train::HandSurface::kSphereMesh;
    if (ellipsoid_fraction >= 0.0f) {
      if (!(ellipsoid_fraction <= 1.0f)) throw train::Error("--ellipsoid-fraction must be 0..1");
      cfg.ellipsoid_fraction = ellipsoid_fraction;
    }
    if (!hand_length.empty()) {
      if (hand_length.size() != 2 || !(hand_length[0] <= hand_length[1]) ||
          !(hand_length[0] > 50.0f) || !(hand_length[1] <= 400.0f))
        throw train::Error("--hand-length A B: need 50 < A <= B <= 400 mm");
      cfg.hand_length_min = hand_length[0];
      cfg.hand_length_max = hand_length[1];
    }
    if (!forearm.empty()) {
      if (forearm.size() != 2 || !(forearm[0] <= forearm[1]) ||
          !(forearm[0] > 0.0f || forearm[1] == 0.0f) || !(forearm[1] <= 2000.0f))
        throw train::Error("--forearm A B: need 0 < A <= B <= 2000 mm (or 0 0)");
      cfg.forearm_min = forearm[0];
      cfg.forearm_max = forearm[1];
    }
    if (proportions) cfg.randomise_proportions = true;
    if (sensor_family) cfg.sensor_family = true;
    if (!sensor.empty()) {
      cfg.sensor_family = true;
      cfg.sensor_kind = train::sensor_kind_from_name(sensor);
      if (cfg.sensor_kind < 0) throw train::Error("--sensor " + sensor + ": not a sensor member");
    }
    if (camera_family) cfg.camera_family = true;
    if (clutter) cfg.clutter = true;
    if (clutter_fraction >= 0.0f) {
      if (!(clutter_fraction <= 1.0f)) throw train::Error("--clutter-fraction must be 0..1");
      cfg.clutter_fraction = clutter_fraction;
    }
    if (poses == "random") cfg.poses = train::SynthConfig::Poses::kRandom;
    if (poses == "gestures") cfg.poses = train::SynthConfig::Poses::kGestures;
    if (poses == "mixed") cfg.poses = train::SynthConfig::Poses::kMixed;
  }
};

}  // namespace palmtree::cli
