// Fuzz test, built with AddressSanitizer and UBSan (CMakeLists.txt): random and corrupted
// frames of random sizes and depths through one Detector and fresh ones, for a few seconds.
// Usage: detection_fuzz [seconds]
#include <algorithm>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <random>
#include <vector>

#include "detection/detector.h"

using namespace photopose;

namespace {

template <typename T>
void Paint(std::vector<T>& img, int w, int h, std::mt19937& rng) {
  const double top = static_cast<double>(T(~T(0)));
  std::uniform_real_distribution<double> U(0, 1);
  const int kind = rng() % 6;
  const double bg = U(rng) * top * 0.3;
  for (auto& v : img) v = static_cast<T>(bg);
  if (kind == 0) {  // white noise
    for (auto& v : img) v = static_cast<T>(rng());
    return;
  }
  // targets (some coded, some cut by the border), then corruption
  const int n = rng() % 40;
  for (int i = 0; i < n; ++i) {
    const double cx = U(rng) * w, cy = U(rng) * h, r = 0.5 + U(rng) * 25, level = U(rng) * top * 1.5;
    const std::uint32_t word = rng() & 0x3fff;
    const bool ring = rng() % 2;
    const int ext = static_cast<int>(3.2 * r) + 1;
    for (int y = std::max(0, int(cy) - ext); y < std::min(h, int(cy) + ext); ++y)
      for (int x = std::max(0, int(cx) - ext); x < std::min(w, int(cx) + ext); ++x) {
        const double rho = std::hypot(x - cx, y - cy) / r;
        bool on = rho <= 1;
        if (ring && rho >= 2 && rho <= 3) {
          const double phi = std::atan2(-(y - cy), x - cx) + M_PI;
          on = (word >> (static_cast<int>(phi / (2 * M_PI) * 14) % 14)) & 1;
        }
        if (on) img[y * w + x] = static_cast<T>(std::min(top, level));
      }
  }
  const int m = rng() % 20;
  for (int i = 0; i < m; ++i) {  // stripes, rectangles, dropped rows
    const int x0 = rng() % w, y0 = rng() % h, x1 = std::min(w, x0 + 1 + int(rng() % 300)), y1 = std::min(h, y0 + 1 + int(rng() % 300));
    const T v = static_cast<T>(rng());
    for (int y = y0; y < y1; ++y)
      for (int x = x0; x < x1; ++x) img[y * w + x] = (kind == 5) ? static_cast<T>(rng()) : v;
  }
  if (kind == 4)
    for (auto& v : img) v = static_cast<T>(v + (rng() % 64));
}

template <typename T>
void Frame(Detector& reused, std::mt19937& rng) {
  static const int kSizes[] = {1, 2, 7, 8, 9, 17, 64, 65, 200, 511};
  const int w = (rng() % 3) ? kSizes[rng() % 10] : 1 + rng() % 700;
  const int h = (rng() % 3) ? kSizes[rng() % 10] : 1 + rng() % 700;
  const int pad = rng() % 3;
  std::vector<T> img(static_cast<std::size_t>(w + pad) * h);
  Paint(img, w + pad, h, rng);
  const ImageView<T> view{img.data(), w, h, w + pad};
  const DetectionResult& r = reused.Detect(view);
  for (const Target& t : r.targets) {
    if (!(t.x >= 0 && t.y >= 0 && t.x <= w - 1 && t.y <= h - 1) || !std::isfinite(t.a) || t.b <= 0) {
      std::fprintf(stderr, "bad target at %g %g in %dx%d\n", t.x, t.y, w, h);
      std::exit(1);
    }
    if (t.id >= 0 && !IsValidCode(static_cast<std::uint32_t>(t.id), reused.options().bits)) {
      std::fprintf(stderr, "invalid code %lld reported\n", static_cast<long long>(t.id));
      std::exit(1);
    }
  }
  DetectionOptions o;
  o.bits = 8 + 2 * (rng() % 7);
  o.cell_px = 8 + rng() % 100;
  o.threshold_sigma = 1 + rng() % 10;
  o.centre_method = (rng() % 2) ? "centroid" : "ellipse";
  o.occluder_gap_px = 0.5 * (rng() % 11);
  o.max_centre_shift_px = 0.01 + 0.1 * (rng() % 10);
  if (rng() % 2)
    for (const std::uint32_t code : ValidCodes(o.bits))
      if (rng() % 4 == 0) o.known_codes.push_back(code);
  Detector fresh(o);
  for (const Target& t : fresh.Detect(view).targets)
    if (t.id >= 0 && !o.known_codes.empty() &&
        std::find(o.known_codes.begin(), o.known_codes.end(), static_cast<std::uint32_t>(t.id)) == o.known_codes.end()) {
      std::fprintf(stderr, "unlisted code %lld reported\n", static_cast<long long>(t.id));
      std::exit(1);
    }
}

}  // namespace

int main(int argc, char** argv) {
  const double seconds = argc > 1 ? std::atof(argv[1]) : 3.0;
  std::mt19937 rng(12345);
  Detector reused8, reused16;
  const auto start = std::chrono::steady_clock::now();
  int frames = 0;
  while (std::chrono::duration<double>(std::chrono::steady_clock::now() - start).count() < seconds) {
    if (rng() % 2) Frame<std::uint8_t>(reused8, rng);
    else Frame<std::uint16_t>(reused16, rng);
    ++frames;
  }
  std::printf("detection_fuzz: %d frames without a fault\n", frames);
  return 0;
}
