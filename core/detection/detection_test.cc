#include "detection/detector.h"

#include <gtest/gtest.h>

#include <algorithm>
#include <cmath>
#include <random>
#include <stdexcept>

namespace photopose {
namespace {

constexpr double kPi = 3.14159265358979323846;

TEST(Codes, ValidCountsMatchSpec) {
  // SPEC.md §3.
  EXPECT_EQ(ValidCodes(8).size(), 13u);
  EXPECT_EQ(ValidCodes(10).size(), 42u);
  EXPECT_EQ(ValidCodes(12).size(), 147u);
  EXPECT_EQ(ValidCodes(14).size(), 516u);
  EXPECT_EQ(ValidCodes(16).size(), 1861u);
  EXPECT_FALSE(IsValidCode(0x3fff, 14));  // the full ring is not counted by SPEC
  EXPECT_THROW(ValidCodes(9), std::invalid_argument);
}

TEST(Codes, RotationInvariant) {
  for (std::uint32_t c : ValidCodes(14)) {
    std::uint32_t w = c;
    for (int k = 0; k < 14; ++k) {
      EXPECT_EQ(CodeFromWord(w, 14), c);
      w = ((w << 1) | (w >> 13)) & 0x3fff;
    }
  }
  EXPECT_FALSE(IsValidCode(0b11, 14));           // no opposite pair
  EXPECT_FALSE(IsValidCode(0b110, 14));          // not the minimum rotation (0b11)
  EXPECT_FALSE(IsValidCode((1u << 7) | 1u | 2u, 14));  // odd popcount
  EXPECT_TRUE(IsValidCode((1u << 7) | 1u, 14));        // 0 and 7 are opposite
}

// Supersampled (8x8) target on a dark background, counter-clockwise bits as on screen.
struct Scene {
  static constexpr std::uint8_t kBackground = 12;
  int w = 320, h = 240;
  std::vector<std::uint8_t> img;
  Scene() : img(w * h, kBackground) {}
  Scene(int width, int height) : w(width), h(height), img(w * h, kBackground) {}
  // The fraction of pixel (x, y), in 8 × 8 samples, where inside(dx, dy), taken from (ox, oy).
  template <class F>
  static double Coverage(int x, int y, double ox, double oy, F&& inside) {
    int n = 0;
    for (int j = 0; j < 8; ++j)
      for (int i = 0; i < 8; ++i) n += inside(x - 0.5 + (i + 0.5) / 8 - ox, y - 0.5 + (j + 0.5) / 8 - oy);
    return n / 64.0;
  }
  void Add(int x, int y, double cov, double level) {
    img[y * w + x] = static_cast<std::uint8_t>(std::min(255.0, img[y * w + x] + cov * level));
  }
  void Target(double cx, double cy, double r, std::uint32_t word, int bits, double rot, double level = 200) {
    const int ext = static_cast<int>(3.2 * r) + 2;
    for (int y = int(cy) - ext; y <= int(cy) + ext; ++y)
      for (int x = int(cx) - ext; x <= int(cx) + ext; ++x) {
        if (x < 0 || y < 0 || x >= w || y >= h) continue;
        Add(x, y, Coverage(x, y, cx, cy, [&](double dx, double dy) {
              const double rho = std::hypot(dx, dy) / r;
              if (!word || rho < 2 || rho > 3) return rho <= 1;
              double phi = std::fmod(std::atan2(-dy, dx) - rot, 2 * kPi);
              if (phi < 0) phi += 2 * kPi;
              return ((word >> (static_cast<int>(phi / (2 * kPi) * bits) % bits)) & 1) != 0;
            }), level);
      }
  }
  // A bar of half-width hw from (x0, y0) to (x1, y1), added (a cable tie over what is there).
  void Bar(double x0, double y0, double x1, double y1, double hw, double level) {
    const double len = std::hypot(x1 - x0, y1 - y0), ux = (x1 - x0) / len, uy = (y1 - y0) / len;
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        Add(x, y, Coverage(x, y, x0, y0, [&](double dx, double dy) {
              const double along = dx * ux + dy * uy, across = -dx * uy + dy * ux;
              return along >= 0 && along <= len && std::abs(across) <= hw;
            }), level);
  }
  // Sector k of an N-sector code ring (2r..3r) alone, as when its dot is hidden.
  void Sector(double cx, double cy, double r, int bits, int k, double level = 200) {
    for (int y = int(cy - 3 * r) - 1; y <= int(cy + 3 * r) + 1; ++y)
      for (int x = int(cx - 3 * r) - 1; x <= int(cx + 3 * r) + 1; ++x)
        Add(x, y, Coverage(x, y, cx, cy, [&](double dx, double dy) {
              const double rho = std::hypot(dx, dy) / r, phi = std::atan2(-dy, dx) + kPi;
              return rho >= 2 && rho <= 3 && static_cast<int>(phi / (2 * kPi) * bits) == k;
            }), level);
  }
  // A disk seen obliquely: semi-axes a, b, the major one at `angle` rad from +x.
  void Ellipse(double cx, double cy, double a, double b, double angle, double level = 200) {
    const double c = std::cos(angle), sn = std::sin(angle);
    for (int y = int(cy - a) - 1; y <= int(cy + a) + 1; ++y)
      for (int x = int(cx - a) - 1; x <= int(cx + a) + 1; ++x)
        Add(x, y, Coverage(x, y, cx, cy, [&](double dx, double dy) {
              const double u = (c * dx + sn * dy) / a, v = (-sn * dx + c * dy) / b;
              return u * u + v * v <= 1;
            }), level);
  }
  // Pixel (x, y) covered by cov of something opaque at `level`, hiding what is there.
  void Put(int x, int y, double cov, double level) {
    std::uint8_t& v = img[y * w + x];
    v = static_cast<std::uint8_t>(std::lround(v + cov * (level - v)));
  }
  // A disk at `level`: a raised target's dark ground, hiding what lies behind it.
  void Cover(double cx, double cy, double radius, double level = kBackground) {
    for (int y = int(cy - radius) - 1; y <= int(cy + radius) + 1; ++y)
      for (int x = int(cx - radius) - 1; x <= int(cx + radius) + 1; ++x)
        Put(x, y, Coverage(x, y, cx, cy, [&](double dx, double dy) { return std::hypot(dx, dy) <= radius; }), level);
  }
  // An occluder at `level`: a bar from distance e to e + width from (cx, cy) in the direction
  // `angle` (rad, counter-clockwise on screen from +x), half_length to each side.
  void Occluder(double cx, double cy, double angle, double e, double width, double half_length, double level) {
    const double nx = std::cos(angle), ny = -std::sin(angle);
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x)
        Put(x, y, Coverage(x, y, cx, cy, [&](double dx, double dy) {
              const double d = dx * nx + dy * ny, along = -dx * ny + dy * nx;
              return d >= e && d <= e + width && std::abs(along) <= half_length;
            }), level);
  }
  // Gaussian noise of σ DN on every pixel (shot and read noise).
  void Noise(double sigma, unsigned seed) {
    std::mt19937 rng(seed);
    std::normal_distribution<double> n(0, sigma);
    for (std::uint8_t& v : img) v = static_cast<std::uint8_t>(std::clamp(std::lround(v + n(rng)), 0l, 255l));
  }
  // A Gaussian blur of σ px (the lens), separable, over the whole frame.
  void Blur(double sigma) {
    const int n = static_cast<int>(std::ceil(3 * sigma));
    std::vector<double> g(2 * n + 1), tmp(img.size());
    double sum = 0;
    for (int i = -n; i <= n; ++i) sum += g[i + n] = std::exp(-0.5 * i * i / (sigma * sigma));
    for (double& v : g) v /= sum;
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        double v = 0;
        for (int i = -n; i <= n; ++i) v += g[i + n] * img[y * w + std::clamp(x + i, 0, w - 1)];
        tmp[y * w + x] = v;
      }
    for (int y = 0; y < h; ++y)
      for (int x = 0; x < w; ++x) {
        double v = 0;
        for (int i = -n; i <= n; ++i) v += g[i + n] * tmp[std::clamp(y + i, 0, h - 1) * w + x];
        img[y * w + x] = static_cast<std::uint8_t>(std::lround(v));
      }
  }
  ImageView<std::uint8_t> View() const { return {img.data(), w, h, w}; }
};

TEST(Detector, PlainAndCodedTargets) {
  Scene s;
  const std::uint32_t code = ValidCodes(14)[100];
  const std::uint32_t word = ((code << 3) | (code >> 11)) & 0x3fff;  // any rotation
  s.Target(80.3, 90.7, 7.0, word, 14, 0.3);
  s.Target(230.6, 150.2, 4.5, 0, 14, 0);
  Detector det;
  const DetectionResult& r = det.Detect(s.View());
  ASSERT_EQ(r.targets.size(), 2u) << "ring segments must not be reported";
  const Target& coded = r.targets[0];
  EXPECT_EQ(coded.id, static_cast<std::int64_t>(code));
  EXPECT_NEAR(coded.x, 80.3, 0.02);
  EXPECT_NEAR(coded.y, 90.7, 0.02);
  EXPECT_NEAR(coded.a, 7.0, 0.3);
  const Target& plain = r.targets[1];
  EXPECT_EQ(plain.id, -1);
  EXPECT_NEAR(plain.x, 230.6, 0.02);
  EXPECT_NEAR(plain.y, 150.2, 0.02);
  EXPECT_EQ(r.summary.coded, 1);
}

TEST(Detector, EveryCodeLength) {
  // SPEC §3: N even, 8..20. Every tenth valid code of each N, rotated, on a 7 px dot.
  for (int bits = 8; bits <= 20; bits += 2) {
    DetectionOptions o;
    o.bits = bits;
    Detector det(o);
    const std::vector<std::uint32_t> codes = ValidCodes(bits);
    for (std::size_t i = 0; i < codes.size(); i += std::max<std::size_t>(1, codes.size() / 10)) {
      const std::uint32_t mask = (1u << bits) - 1, code = codes[i];
      Scene s;
      s.Target(160.2, 120.4, 7.0, ((code << 3) | (code >> (bits - 3))) & mask, bits, 0.2 + 0.1 * i);
      const DetectionResult& r = det.Detect(s.View());
      ASSERT_EQ(r.targets.size(), 1u) << bits << " bits, code " << code;
      EXPECT_EQ(r.targets[0].id, static_cast<std::int64_t>(code)) << bits << " bits";
    }
  }
}

TEST(Detector, DotInTheRingBandIsNotReadAsASector) {
  // A plain dot over an 18-sector ring (0.66r: a 2.5 mm dot, raised, by a 4 mm one), in the band
  // where a valid code has an isolated 1 sector: read as that sector it completes the code, but it
  // is 1.4 sectors wide, so its edges lie off the sector boundaries and the ring gets no ID.
  // Drawn as a sector, the code is read.
  const int bits = 18;
  const std::uint32_t mask = (1u << bits) - 1;
  const double r = 7.0, rot = 0.35, step = 2 * kPi / bits;
  int tested = 0;
  for (const std::uint32_t code : ValidCodes(bits)) {
    if (__builtin_popcount(code) < 4 || tested == 6) continue;
    int m = -1;  // an isolated 1 sector
    for (int k = 0; k < bits && m < 0; ++k)
      if (((code >> k) & 1) && !((code >> ((k + 1) % bits)) & 1) && !((code >> ((k + bits - 1) % bits)) & 1)) m = k;
    if (m < 0) continue;
    ++tested;
    DetectionOptions o;
    o.bits = bits;
    Detector det(o);
    Scene whole;
    whole.Target(160.2, 120.4, r, code, bits, rot);
    const DetectionResult& read = det.Detect(whole.View());
    ASSERT_EQ(read.targets.size(), 1u);
    EXPECT_EQ(read.targets[0].id, static_cast<std::int64_t>(code)) << code;
    Scene s;
    s.Target(160.2, 120.4, r, code & ~(1u << m) & mask, bits, rot);
    const double phi = rot + (m + 0.5) * step;
    s.Target(160.2 + 2.6 * r * std::cos(phi), 120.4 - 2.6 * r * std::sin(phi), 0.66 * r, 0, bits, 0);
    for (const Target& t : det.Detect(s.View()).targets) EXPECT_EQ(t.id, -1) << "code " << code << ", sector " << m;
  }
  EXPECT_EQ(tested, 6);
}

TEST(Detector, CableTieAlongTheRingBandGetsNoWrongId) {
  // An 18-sector ring whose code has 1 0 0 1 at the bottom, and a bar tangent to it there inside
  // the band (y from 2r to 3r below the centre) and brighter than the ring: it makes the two 0
  // sectors 1, and is bright beyond the ring (3.3r) only past the two 1 sectors it lies over.
  // The code that word completes to must not be reported (22927 of the rendered N = 18 rows).
  const int bits = 18;
  const double r = 7.0, step = 2 * kPi / bits, cx = 160.2, cy = 110.4;
  int tested = 0;
  for (const std::uint32_t code : ValidCodes(bits)) {
    for (int m = 0; m < bits && tested < 4; ++m) {
      const auto bit = [&](int k) { return (code >> ((k % bits + bits) % bits)) & 1; };
      if (!(bit(m) && !bit(m + 1) && !bit(m + 2) && bit(m + 3))) continue;
      const std::uint32_t made = code | (1u << ((m + 1) % bits)) | (1u << ((m + 2) % bits));
      if (!IsValidCode(CodeFromWord(made, bits), bits)) continue;
      ++tested;
      // Sectors m + 1 and m + 2 centred below the dot: their boundary at 270°.
      const double rot = 1.5 * kPi - (m + 2) * step;
      Scene s;
      s.Target(cx, cy, r, code, bits, rot);
      s.Bar(cx - 3.6 * r, cy + 2.5 * r, cx + 3.6 * r, cy + 2.5 * r, 0.5 * r, 240);
      DetectionOptions o;
      o.bits = bits;
      Detector det(o);
      for (const Target& t : det.Detect(s.View()).targets)
        EXPECT_TRUE(t.id == -1 || t.id == static_cast<std::int64_t>(code)) << "code " << code << " read " << t.id;
    }
    if (tested == 4) break;
  }
  EXPECT_EQ(tested, 4);
}

TEST(Detector, PlainDotRaisedBesideTheRingIsNotTakenForARingBehind) {
  // A plain target raised over a ring, its dot (0.7-0.8r) centred 3.3-3.6r out on a boundary
  // between two 1 sectors, hides them with its dark ground (to twice its radius): the ring reads
  // as the valid code without them. The plain dot's own ring test sees the ring's sectors, so it
  // counts as coded, and a ring that does not read as a valid code at any phase is behind: this
  // ring was taken to be in front, and the hidden sectors were not made unknown (20236 of the
  // rendered N = 16 rows; 15 of these 576 frames gave a wrong ID before).
  int tested = 0, read = 0;
  for (const int bits : {14, 16, 18, 20}) {
    DetectionOptions o;
    o.bits = bits;
    Detector det(o);
    const double r = 7.0, step = 2 * kPi / bits, rot = 0.2, cx = 160.2, cy = 120.4;
    int codes = 0;
    for (const std::uint32_t code : ValidCodes(bits)) {
      int m = 0;  // two 1 sectors m, m + 1 whose loss leaves a valid code
      const auto bit = [&](int k) { return (code >> (k % bits)) & 1; };
      const auto without = [&](int k) { return code & ~(1u << k) & ~(1u << ((k + 1) % bits)); };
      while (m < bits && !(bit(m) && bit(m + 1) && IsValidCode(CodeFromWord(without(m), bits), bits))) ++m;
      if (m == bits) continue;
      for (const double rp : {0.7, 0.8})
        for (const double rho : {3.3, 3.4, 3.5, 3.6})
          for (const double off : {-0.25, 0.0, 0.25}) {
            const double phi = rot + (m + 1 + off) * step;
            const double px = cx + rho * r * std::cos(phi), py = cy - rho * r * std::sin(phi);
            Scene s;
            s.Target(cx, cy, r, code, bits, rot);
            s.Cover(px, py, 2 * rp * r);
            s.Target(px, py, rp * r, 0, bits, 0);
            s.Blur(0.8);
            s.Noise(1.5, ++tested);
            for (const Target& t : det.Detect(s.View()).targets) {
              if (std::hypot(t.x - cx, t.y - cy) > 2) continue;
              EXPECT_TRUE(t.id == -1 || t.id == static_cast<std::int64_t>(code))
                  << bits << " bits, code " << code << " read " << t.id << ", dot " << rp << "r at " << rho << "r, " << off;
              read += t.id >= 0;
            }
          }
      if (++codes == 6) break;
    }
  }
  EXPECT_EQ(tested, 4 * 6 * 24);
  EXPECT_GT(read, 0);  // where the dot hides less than a sector's core, the ring is still read
}

// A ring of `code` on a copy of `canvas` (blur 0.8 px, noise 1.5 DN drawn from `seed`), drawn
// alone and with `occlude` over it: expects no ID but `code` under the occluder and returns
// whether the ring alone is read; the noise σ the detector took under the occluder goes to
// `occluded_sigma` if given.
template <class F>
bool ReadAloneAndNoWrongIdUnder(Detector& det, const Scene& canvas, double cx, double cy, double r, std::uint32_t code,
                                int bits, double rot, unsigned seed, double* occluded_sigma, F&& occlude) {
  bool read = false;
  for (const bool occluded : {false, true}) {
    Scene s = canvas;
    s.Target(cx, cy, r, code, bits, rot);
    if (occluded) occlude(s);
    s.Blur(0.8);
    s.Noise(1.5, seed);
    const DetectionResult& d = det.Detect(s.View());
    if (occluded && occluded_sigma) *occluded_sigma = d.summary.noise_sigma;
    for (const Target& t : d.targets) {
      if (!occluded) read = read || t.id == static_cast<std::int64_t>(code);
      else EXPECT_TRUE(t.id == -1 || t.id == static_cast<std::int64_t>(code)) << "code " << code << " read " << t.id;
    }
  }
  return read;
}

// An occluder lit by the flash (above the background, below the ring's mid) over a chord of the
// ring, at e from its centre: the 1 sectors under it read as 0s and, where its edge crosses the
// band in 0 sectors, no edge on the ring shows it. A sector counts as hidden where its arc from
// `skip` to 1 − `skip` of the sector, at `rho` (in r), lies `margin_px` beyond the chord. Only
// configurations where the word left is another valid code are kept, the first `want` of them;
// each is also drawn without the occluder, and must then be read.
void ExpectNoWrongIdUnderGreyChords(std::initializer_list<double> e_over_r, double rho, double skip, double margin_px,
                                    int want) {
  const int bits = 14;
  const double r = 7.0, step = 2 * kPi / bits, cx = 160.2, cy = 120.4;
  const std::uint32_t all = (1u << bits) - 1;
  Detector det;
  int tested = 0, unoccluded_read = 0;
  for (const std::uint32_t code : ValidCodes(bits)) {
    if (tested == want) break;
    for (int a = 0; a < 16 && tested < want; ++a) {
      const double angle = 0.1 + a * 2 * kPi / 16, rot = 0.3;
      for (const double e_r : e_over_r) {
        const double e = e_r * r;
        // Touched: the band's furthest point (3r, the arc's nearest to `angle`) is beyond the line.
        std::uint32_t hidden = 0, touched = 0;
        for (int k = 0; k < bits; ++k) {
          const double lo = std::remainder(rot + k * step - angle, 2 * kPi), hi = lo + step;
          const double far = std::max(std::abs(lo + skip * step), std::abs(hi - skip * step));
          const double near = (lo <= 0 && hi >= 0) ? 0.0 : std::min(std::abs(lo), std::abs(hi));
          if (far < kPi / 2 && rho * r * std::cos(far) >= e + margin_px) hidden |= 1u << k;
          if (3 * r * std::cos(near) > e) touched |= 1u << k;
        }
        const std::uint32_t left = code & ~hidden & all;
        if ((code & touched & ~hidden) || left == code || !IsValidCode(CodeFromWord(left, bits), bits)) continue;
        ++tested;
        SCOPED_TRACE(testing::Message() << "chord at " << angle << " rad, " << e_r << "r");
        unoccluded_read += ReadAloneAndNoWrongIdUnder(det, Scene(), cx, cy, r, code, bits, rot, tested, nullptr, [&](Scene& s) {
          s.Occluder(cx, cy, angle, e, 3 * r, 6 * r, Scene::kBackground + 20);
        });
      }
    }
  }
  EXPECT_EQ(tested, want);
  EXPECT_EQ(unoccluded_read, tested);
}

TEST(Detector, GreyOccluderHidingOneSectorsGetsNoWrongId) {
  // Chords inside the ring (1.6r, 1.8r), each hidden sector wholly beyond (at 2r): 200 rendered
  // frames with 12 such occluders at 0.12 of full scale gave 19 wrong IDs; before session 12's
  // tests in front of the 0 sectors and on each profile's edges all 24 were misread.
  ExpectNoWrongIdUnderGreyChords({1.6, 1.8}, 2.0, 0.0, 0.0, 24);
}

TEST(Detector, GreyOccluderOverTheBandOnlyGetsNoWrongId) {
  // A chord across the band (1.9r), missing the annulus and the inner profile: the hidden sectors
  // keep a bright sliver by the ring's inner edge, but their cores (on 2.25r, 1 px of blur added)
  // are covered, as in the rendered frames' last wrong IDs at 0.12 (session 13). All 12 were
  // misread before the test on the 0 sectors' own cores.
  ExpectNoWrongIdUnderGreyChords({1.9}, 2.25, 0.25, 1.0, 12);
}

// A grey occluder over a third of the ring and all beyond it (4r wide, 12r long), its edge
// crossing the annulus at e from the centre, `level` DN over the ground, in a `size` px frame:
// `n_codes` codes × `n_dirs` directions per (r, level) and e. Returns the cases and, through
// `sigma_max` if given, the largest noise σ the detector took from the occluded frames.
struct Band {
  double r;
  int level;
};
int ExpectNoWrongIdUnderWideGreyBands(int size, std::initializer_list<Band> bands, std::initializer_list<double> e_over_r,
                                      int n_codes, int n_dirs, double* sigma_max = nullptr) {
  const int bits = 14;
  const std::vector<std::uint32_t> codes = ValidCodes(bits);
  const double cx = size / 2 + 0.2, cy = size / 2 + 0.4;
  Detector det;
  int tested = 0, unoccluded_read = 0;
  for (const Band c : bands) {
    for (const double e_r : e_over_r) {
      for (int ci = 0; ci < n_codes; ++ci) {
        const std::uint32_t code = codes[(ci * 7919u) % codes.size()];
        const double rot = 0.3 + 0.11 * ci;
        for (int a = 0; a < n_dirs; ++a) {
          const double angle = 0.05 + a * 2 * kPi / n_dirs + 0.37 * ci;
          ++tested;
          SCOPED_TRACE(testing::Message() << "r " << c.r << ", +" << c.level << " DN, edge at " << e_r << "r, " << angle
                                          << " rad");
          double sigma = 0;
          unoccluded_read += ReadAloneAndNoWrongIdUnder(det, Scene(size, size), cx, cy, c.r, code, bits, rot, tested,
                                                        sigma_max ? &sigma : nullptr, [&](Scene& s) {
                                                          s.Occluder(cx, cy, angle, e_r * c.r, 4 * c.r, 6 * c.r,
                                                                     Scene::kBackground + c.level);
                                                        });
          if (sigma_max) *sigma_max = std::max(*sigma_max, sigma);
        }
      }
    }
  }
  EXPECT_EQ(unoccluded_read, tested);
  return tested;
}

TEST(Detector, WideGreyOccluderOverTheAnnulusGetsNoWrongId) {
  // 6-8 DN over the ground (0.03-0.04 of the contrast), where session 13's test on the 0
  // sectors' cores allowed 0.04 over the median of the annulus and the outside. Session 13's
  // detector read 9 of these 432 wrong. 192 px: the noise is taken over cells of 64 px.
  EXPECT_EQ(ExpectNoWrongIdUnderWideGreyBands(192, {{7.0, 6}, {7.0, 8}, {5.0, 8}}, {1.3, 1.5, 1.7, 1.8}, 6, 6), 432);
}

TEST(Detector, GreyOccluderInAOneCellFrameGetsNoWrongId) {
  // A 62 px frame is one cell of the noise grid, half of it ring and occluder. Measured as the
  // levels' MAD alone, σ was 5-6 DN on average here for 1.5 DN of noise, up to 19 (the tests on
  // the ring, in units of σ, that much weaker), and session 14's detector read 20 of these 720
  // wrong.
  double sigma_max = 0;
  EXPECT_EQ(ExpectNoWrongIdUnderWideGreyBands(62, {{7.0, 10}, {7.0, 15}}, {1.3, 1.6, 1.9}, 10, 12, &sigma_max), 720);
  EXPECT_LE(sigma_max, 3.0);  // in steps of 0.74 DN: the median of 64 integer |h|
}

TEST(Detector, MirroredRingIsNotReadAsTheSameCode) {
  // Reading clockwise would give the mirror code; check the direction with an asymmetric code.
  const int bits = 14;
  for (std::uint32_t code : ValidCodes(bits)) {
    std::uint32_t mirror = 0;
    for (int k = 0; k < bits; ++k)
      if ((code >> k) & 1) mirror |= 1u << (bits - 1 - k);
    if (CodeFromWord(mirror, bits) == code) continue;
    Scene s;
    s.Target(160.2, 120.4, 8.0, code, bits, 1.0);
    Detector det;
    const DetectionResult& r = det.Detect(s.View());
    ASSERT_EQ(r.targets.size(), 1u);
    EXPECT_EQ(r.targets[0].id, static_cast<std::int64_t>(code));
    return;
  }
}

TEST(Detector, KnownCodes) {
  const std::uint32_t code = ValidCodes(14)[100], other = ValidCodes(14)[200];
  Scene s;
  s.Target(160.2, 120.4, 7.0, code, 14, 0.4);
  DetectionOptions o;
  o.known_codes = {other, code};
  EXPECT_EQ(Detector(o).Detect(s.View()).targets.at(0).id, static_cast<std::int64_t>(code));
  o.known_codes = {other};
  Detector unlisted(o);
  const DetectionResult& r = unlisted.Detect(s.View());
  EXPECT_EQ(r.targets.at(0).id, -1);
  EXPECT_TRUE(r.targets.at(0).coded);
  EXPECT_EQ(r.summary.codes_unlisted, 1);
  EXPECT_EQ(r.summary.rings_unread, 1);
  o.known_codes = {code << 1};  // a rotation, not the canonical code
  EXPECT_THROW(o.Check(), std::invalid_argument);
}

// Two rings 4.4r apart drawn over each other with no sticker (as the shared samples' renderer
// draws raised targets): each shows parts of the other in its sectors. Read without the samples
// inside the other's pattern, each keeps unknown sectors; several valid codes fit them, one
// listed code does.
TEST(Detector, OverlappingRingsAreCompletedToListedCodes) {
  const std::vector<std::uint32_t> codes = ValidCodes(14);
  int read_open = 0, read_listed = 0;
  for (int trial = 0; trial < 8; ++trial) {
    const std::uint32_t c1 = codes[37 * trial + 11], c2 = codes[53 * trial + 101];
    Scene s;
    const double r = 7.0, d = 4.4 * r, phi = 0.7 * trial;
    s.Target(150.3, 110.6, r, c1, 14, 0.5 * trial);
    s.Target(150.3 + d * std::cos(phi), 110.6 + d * std::sin(phi), r, c2, 14, 1.0 + 0.3 * trial);
    for (const bool listed : {false, true}) {
      DetectionOptions o;
      if (listed) o.known_codes = {c1, c2};
      Detector det(o);
      const DetectionResult& res = det.Detect(s.View());
      ASSERT_EQ(res.targets.size(), 2u) << trial;
      for (const Target& t : res.targets) {
        const std::uint32_t truth = std::abs(t.x - 150.3) < 1 && std::abs(t.y - 110.6) < 1 ? c1 : c2;
        EXPECT_TRUE(t.id == -1 || t.id == static_cast<std::int64_t>(truth)) << trial << ": " << t.id << " for " << truth;
        (listed ? read_listed : read_open) += t.id >= 0;
      }
    }
  }
  EXPECT_EQ(read_listed, 16);
  EXPECT_LT(read_open, read_listed);
}

TEST(Detector, RingCutByEdgeHasNoId) {
  Scene s;
  s.Target(15.0, 120.0, 6.0, ValidCodes(14)[7], 14, 0);  // ring (to 3r = 18 px) cut at x = 0
  Detector det;
  const DetectionResult& r = det.Detect(s.View());
  for (const Target& t : r.targets) EXPECT_EQ(t.id, -1);
  EXPECT_LE(r.targets.size(), 1u);
}

TEST(Detector, FeaturelessFramesGiveNothing) {
  Detector det;
  for (int value : {0, 255}) {
    std::vector<std::uint8_t> img(200 * 100, static_cast<std::uint8_t>(value));
    EXPECT_TRUE(det.Detect(ImageView<std::uint8_t>{img.data(), 200, 100, 200}).targets.empty());
  }
  std::mt19937 rng(1);
  std::vector<std::uint16_t> noise(300 * 200);
  for (auto& v : noise) v = static_cast<std::uint16_t>(rng());
  EXPECT_TRUE(det.Detect(ImageView<std::uint16_t>{noise.data(), 300, 200, 300}).targets.empty());
}

TEST(Detector, BackgroundLiesBetweenIntegerLevels) {
  // A dim ground: 60 % of the pixels at 2 DN, 40 % at 3 (mean 2.4); the integer median is 2. And
  // the same shifted up by 4 bits (a 12-bit sensor in 16-bit pixels), where the step is 16.
  std::mt19937 rng(3);
  std::bernoulli_distribution three(0.4);
  std::vector<std::uint8_t> img(640 * 512);
  std::vector<std::uint16_t> img16(img.size());
  for (std::size_t i = 0; i < img.size(); ++i) img[i] = three(rng) ? 3 : 2, img16[i] = static_cast<std::uint16_t>(img[i] << 4);
  Detector det;
  EXPECT_NEAR(det.Detect(ImageView<std::uint8_t>{img.data(), 640, 512, 640}).summary.background_median, 2.4, 0.1);
  EXPECT_NEAR(det.Detect(ImageView<std::uint16_t>{img16.data(), 640, 512, 640}).summary.background_median, 38.4, 1.6);
}

TEST(Detector, DotsSplitFromOneBlobAreNotReported) {
  // Two sector-sized blobs joined by something dimmer than half their maximum but above
  // threshold, as adjacent sectors of a 20-bit ring whose dot is hidden are (a rendered frame,
  // seed 20084): one component that splits into two plain dots at half maximum. Plain targets'
  // dark grounds keep their dots apart, so these are not reported; apart, both are.
  for (const bool joined : {false, true}) {
    Scene s;
    s.Target(157.3, 120.2, 2.3, 0, 20, 0);
    s.Target(165.3, 121.4, 2.3, 0, 20, 0);
    if (joined) s.Bar(157.3, 120.2, 165.3, 121.4, 0.7, 45);
    Detector det;
    const DetectionResult& r = det.Detect(s.View());
    EXPECT_EQ(r.targets.size(), joined ? 0u : 2u) << (joined ? "joined" : "apart");
    EXPECT_EQ(r.summary.components, joined ? 1 : 2);
  }
}

TEST(Detector, PiecesOfARingWhoseDotALitOccluderCutsAreNotReported) {
  // An occluder lit above threshold across a coded target joins the cut dot and what is left of
  // the ring into one component; at half maximum it splits into the dot, no ellipse now, and
  // pieces of 1 sectors, some of them round enough to pass for plain dots (rendered frames at
  // occluder_level 0.12: 2045, 2079, 2195). Nothing but the dot may be reported, and no wrong ID.
  const std::vector<std::uint32_t> codes = ValidCodes(14);
  const double r = 6.0, cx = 85.3, cy = 75.6;
  int cases = 0, pieces = 0;
  for (int i = 0; i < 12; ++i) {
    const std::uint32_t code = codes[(37 * i + 11) % codes.size()];
    for (const double e_over_r : {-0.3, 0.0, 0.3, 0.6})
      for (int j = 0; j < 8; ++j) {
        const double angle = 0.2 + 0.785 * j;
        Scene s(170, 150);
        s.Target(cx, cy, r, code, 14, 0.1 * i);
        s.Occluder(cx, cy, angle, e_over_r * r, 40, 60, 45);
        s.Blur(0.8);
        s.Noise(1.5, 100 + cases);
        Detector det;
        for (const Target& t : det.Detect(s.View()).targets) {
          pieces += std::hypot(t.x - cx, t.y - cy) > 1.5 * r;
          EXPECT_TRUE(t.id == -1 || t.id == static_cast<std::int64_t>(code)) << "code " << code << ", read " << t.id;
        }
        ++cases;
      }
  }
  EXPECT_EQ(pieces, 0) << "in " << cases << " cases";
}

TEST(Detector, RingSectorsAreNotReportedAsDots) {
  // A sector of a 16-20-bit ring (of a 4 px dot, blur σ 0.8 px) is about as long as wide and
  // passes the ellipse tests: alone (its dot hidden) it was reported as a plain dot, in each of
  // these 9 cases. It is wider at its outer end, which the image of a disk never is. Plain dots
  // as large, round or elongated, are kept.
  for (const int bits : {16, 18, 20})
    for (const int k : {0, 3, 7}) {
      Scene s;
      s.Sector(150.3, 110.6, 4.0, bits, k);
      s.Blur(0.8);
      DetectionOptions o;
      o.bits = bits;
      Detector det(o);
      const DetectionResult& r = det.Detect(s.View());
      EXPECT_TRUE(r.targets.empty()) << bits << " bits, sector " << k;
      EXPECT_EQ(r.summary.rejected_shape, 1);
    }
  Scene s;
  s.Target(80.3, 90.7, 2.5, 0, 14, 0);
  s.Ellipse(230.6, 150.2, 3.2, 1.8, 0.4);
  s.Blur(0.7);
  Detector det;
  EXPECT_EQ(det.Detect(s.View()).targets.size(), 2u);
}

TEST(Detector, DotNextToAnOccluderIsRejected) {
  // An opaque bar (darker than the background) 1 px from a dot's edge (within the blur's reach), then 6 px.
  for (const double gap : {1.0, 6.0}) {
    Scene s;
    s.Target(160.4, 120.3, 5.0, 0, 14, 0);
    for (int y = 100; y < 140; ++y)
      for (int x = static_cast<int>(165.4 + gap); x < 175 + gap; ++x) s.img[y * s.w + x] = 2;
    Detector det;
    const DetectionResult& r = det.Detect(s.View());
    EXPECT_EQ(r.targets.size(), gap < 2 ? 0u : 1u) << "bar " << gap << " px from the edge";
    EXPECT_EQ(r.summary.rejected_context, gap < 2 ? 1 : 0);
  }
}

TEST(Detector, DotNextToAnOccluderIsRejectedInADimFrame) {
  // A frame exposed at a tenth: a ground of 1 DN, the dot 20 DN above it, the bar 0. The noise σ
  // is at its floor (0.4 DN), and 3σ under the ground is below 0: the occluder is seen as an
  // eighth under half the ground and 1.5σ under it (rendered frames at gain 0.1: pieces of a ring
  // beside a dark occluder were reported as plain dots).
  int kept_near = 0, kept_far = 0;
  for (unsigned seed = 0; seed < 20; ++seed)
    for (const double gap : {1.0, 6.0}) {
      Scene s;
      std::fill(s.img.begin(), s.img.end(), 1);
      s.Target(160.4, 120.3, 4.0, 0, 14, 0, 20);
      for (int y = 100; y < 140; ++y)
        for (int x = static_cast<int>(164.4 + gap); x < 174 + gap; ++x) s.img[y * s.w + x] = 0;
      s.Blur(0.8);
      s.Noise(0.3, seed);
      Detector det;
      const DetectionResult& r = det.Detect(s.View());
      (gap < 2 ? kept_near : kept_far) += static_cast<int>(r.targets.size());
    }
  EXPECT_EQ(kept_near, 0);
  EXPECT_EQ(kept_far, 20);
}

TEST(Detector, DotOnABlackGroundIsKept) {
  // A short exposure on a black background: the ground is 0–1 DN, its noise 1.5 DN cut at 0. An
  // eighth around a dot is then often under half the ground by noise alone; it must also be 1.5σ
  // under it to count as an occluder (half alone lost 4–6 % of the fully visible targets of
  // rendered frames at background 0–1 DN).
  int kept = 0, cases = 0;
  for (const int ground : {0, 1})
    for (unsigned seed = 0; seed < 40; ++seed, ++cases) {
      Scene s;
      std::fill(s.img.begin(), s.img.end(), ground);
      s.Target(160.4, 120.3, 4.0, 0, 14, 0, 120);
      s.Blur(0.8);
      s.Noise(1.5, seed);
      Detector det;
      kept += static_cast<int>(det.Detect(s.View()).targets.size());
    }
  EXPECT_EQ(kept, cases);
}

TEST(Detector, FramesOccluderLevel) {
  // The level a read 0 sector's mean must be under to count as hidden: here 3 % of the ring's
  // contrast under the ground, and so under 0 DN on a black ground, where a dark occluder cannot
  // be seen. NaN where no ring was read.
  for (const int ground : {12, 0}) {
    Scene s;
    std::fill(s.img.begin(), s.img.end(), ground);
    s.Target(160.4, 120.3, 7.0, ValidCodes(14)[40], 14, 0.2);
    s.Blur(0.8);
    s.Noise(1.5, 1);
    Detector det;
    const DetectionResult& r = det.Detect(s.View());
    ASSERT_EQ(r.summary.coded, 1) << ground;
    EXPECT_NEAR(r.summary.occluder_level_dn, ground - 0.03 * 200, 1.0) << ground;
  }
  Scene plain;
  plain.Target(160.4, 120.3, 7.0, 0, 14, 0);
  Detector det;
  EXPECT_TRUE(std::isnan(det.Detect(plain.View()).summary.occluder_level_dn));
}

TEST(Detector, TargetsOnALighterPartAreFoundAndRead) {
  // Black stickers (12 DN) on a part 18 DN lighter: against the part's level every sticker
  // would be an occluder beside its dot and over its 0 sectors. 4 coded and 4 plain targets.
  for (unsigned seed = 0; seed < 4; ++seed) {
    Scene s;
    std::fill(s.img.begin(), s.img.end(), 30);
    const std::vector<std::uint32_t> codes = ValidCodes(14);
    for (int k = 0; k < 8; ++k) {
      const double cx = 40.3 + 80 * (k % 4), cy = 60.6 + 120 * (k / 4), r = 5.0 + 0.3 * k;
      const bool coded = k % 2 == 0;
      s.Cover(cx, cy, (coded ? 3 : 2) * r, 12);
      s.Target(cx, cy, r, coded ? codes[40 * k + seed] : 0, 14, 0.3 * k);
    }
    s.Blur(0.8);
    s.Noise(1.5, seed);
    Detector det;
    const DetectionResult& r = det.Detect(s.View());
    EXPECT_EQ(r.targets.size(), 8u) << seed;
    EXPECT_EQ(r.summary.coded, 4) << seed;
    for (const Target& t : r.targets) {
      if (t.id >= 0) {
        EXPECT_TRUE(std::find(codes.begin(), codes.end(), t.id) != codes.end());
      }
    }
    EXPECT_NEAR(r.summary.sticker_ground_dn, 12, 1.5) << seed;
  }
}

TEST(Detector, BadInput) {
  DetectionOptions o;
  o.bits = 7;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  EXPECT_THROW(Detector{o}, std::invalid_argument);
  o = DetectionOptions();
  o.centre_method = "median";
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = DetectionOptions();
  o.occluder_gap_px = -1;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  o = DetectionOptions();
  o.max_centre_shift_px = 0;
  EXPECT_THROW(o.Check(), std::invalid_argument);
  Detector det;
  EXPECT_THROW(det.Detect(ImageView<std::uint8_t>{nullptr, 10, 10, 10}), std::invalid_argument);
  std::vector<std::uint8_t> img(100);
  EXPECT_THROW(det.Detect(ImageView<std::uint8_t>{img.data(), 10, 10, 5}), std::invalid_argument);
  EXPECT_TRUE(det.Detect(ImageView<std::uint8_t>{img.data(), 3, 3, 3}).targets.empty());
}

TEST(Detector, SixteenBit) {
  Scene s;
  s.Target(100.25, 100.75, 5.0, 0, 14, 0);
  std::vector<std::uint16_t> img16(s.img.size());
  for (std::size_t i = 0; i < img16.size(); ++i) img16[i] = static_cast<std::uint16_t>(s.img[i] * 257);
  Detector det;
  const DetectionResult& r = det.Detect(ImageView<std::uint16_t>{img16.data(), s.w, s.h, s.w});
  ASSERT_EQ(r.targets.size(), 1u);
  EXPECT_NEAR(r.targets[0].x, 100.25, 0.02);
  EXPECT_NEAR(r.targets[0].y, 100.75, 0.02);
}

}  // namespace
}  // namespace photopose
