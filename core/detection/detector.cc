#include "detection/detector.h"

#include <Eigen/Dense>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <limits>
#include <type_traits>

#ifdef __SSE2__
#include <emmintrin.h>
#endif

#include "common/check.h"
#include "common/units.h"

namespace photopose {

void DetectionOptions::Check() const {
  PHOTOPOSE_CHECK(bits >= 8 && bits <= 20 && bits % 2 == 0, "bits must be even and in 8..20, got ", bits);
  PHOTOPOSE_CHECK(cell_px >= 8 && cell_px <= 1024, "cell_px must be in 8..1024, got ", cell_px);
  PHOTOPOSE_CHECK(threshold_sigma > 0 && std::isfinite(threshold_sigma), "threshold_sigma must be > 0");
  PHOTOPOSE_CHECK(min_contrast >= 0 && std::isfinite(min_contrast), "min_contrast must be >= 0");
  PHOTOPOSE_CHECK(min_radius_px >= 1.0 && min_radius_px < max_radius_px, "need 1 <= min_radius_px < max_radius_px");
  PHOTOPOSE_CHECK(max_radius_px <= 1000, "max_radius_px must be <= 1000");
  PHOTOPOSE_CHECK(max_axis_ratio >= 1.0, "max_axis_ratio must be >= 1");
  PHOTOPOSE_CHECK(max_edge_rms > 0 && edge_rms_floor_px > 0, "max_edge_rms and edge_rms_floor_px must be > 0");
  PHOTOPOSE_CHECK(occluder_gap_px >= 0 && occluder_gap_px <= 50, "occluder_gap_px must be in [0, 50], got ", occluder_gap_px);
  PHOTOPOSE_CHECK(max_centre_shift_px > 0 && std::isfinite(max_centre_shift_px), "max_centre_shift_px must be > 0");
  PHOTOPOSE_CHECK(min_decode_radius_px >= 1.0, "min_decode_radius_px must be >= 1");
  PHOTOPOSE_CHECK(min_ring_contrast > 0 && min_ring_contrast < 1, "min_ring_contrast must be in (0, 1)");
  PHOTOPOSE_CHECK(centre_method == "centroid" || centre_method == "ellipse",
                  "centre_method must be 'centroid' or 'ellipse', got '", centre_method, "'");
  for (const std::uint32_t code : known_codes)
    PHOTOPOSE_CHECK(IsValidCode(code, bits), "known_codes: ", code, " is not a valid ", bits, "-bit code");
}

// ---------------------------------------------------------------- codes

std::uint32_t CodeFromWord(std::uint32_t word, int bits) {
  const std::uint32_t mask = (bits >= 32) ? ~0u : ((1u << bits) - 1u);
  word &= mask;
  std::uint32_t best = word;
  for (int k = 1; k < bits; ++k) {
    word = ((word >> 1) | (word << (bits - 1))) & mask;
    best = std::min(best, word);
  }
  return best;
}

bool IsValidCode(std::uint32_t code, int bits) {
  if (bits < 8 || bits > 20 || bits % 2 || code >> bits) return false;
  // The full ring (all bits set) has no sector boundaries; SPEC.md's counts leave it out.
  if (code == (1u << bits) - 1u || CodeFromWord(code, bits) != code) return false;
  if (__builtin_popcount(code) % 2) return false;
  const int half = bits / 2;
  const std::uint32_t low = code & ((1u << half) - 1u);
  return (low & (code >> half)) != 0;
}

std::vector<std::uint32_t> ValidCodes(int bits) {
  PHOTOPOSE_CHECK(bits >= 8 && bits <= 20 && bits % 2 == 0, "bits must be even and in 8..20, got ", bits);
  std::vector<std::uint32_t> codes;
  for (std::uint32_t c = 0; c < (1u << bits); ++c)
    if (IsValidCode(c, bits)) codes.push_back(c);
  return codes;
}

// ---------------------------------------------------------------- detector

namespace {

// Components whose area is below this fraction of the filled ellipse of their second moments
// are measured last (Process). Dots at the segmentation threshold measured 0.98..0.99 (samples
// and rendered frames, radii 2.4..12 px); ring arcs mostly 0.7..0.94.
constexpr double kMinMomentFill = 0.95;

// Target geometry in units of the dot radius (SPEC.md §3): the code ring ends at 3r; a plain
// dot's dark ground is taken to reach 2r (as the renderer draws it).
constexpr double kRingOuter = 3.0;
constexpr double kPlainGround = 2.0;
// How far a target's sticker reaches, in its ρ units: what it hides of a target behind it.
inline double StickerRho(const Target& t) { return t.coded ? kRingOuter : kPlainGround; }
// A coded target's ring zone, in its ρ units, ends 1 px beyond the ring (its blur above
// threshold): a segment's centroid lies inside its pixels, a dot beyond is a target of its own
// (at 3.8r, as until session 4, 8 in 10⁴ fully visible plain dots next to a ring were lost).
inline double RingZone(const Target& t) { return kRingOuter + std::max(0.1, 1.0 / t.b); }
// Decode's profiles: the code ring at 3 radii, then the annulus and the outside.
constexpr int kProfiles = 5;
constexpr double kProfileRho[kProfiles] = {2.25, 2.5, 2.75, 1.5, 3.45};

// Well clear of a pattern's edges (blur, centre error): kEdgePx, in ρ units of a target of minor
// semi-axis b, and never under 0.15.
constexpr double kEdgePx = 1.2;
inline double EdgeMargin(double b) { return std::max(0.15, kEdgePx / b); }

// Below this level near a target lies an occluder (not retro-reflective, so darker than the
// local background) rather than the target's own dark: max(4σ, 3 % of its ring's contrast) under.
inline double OccluderLevel(double background, double ring_contrast, double noise_sigma) {
  return background - std::max(4.0 * noise_sigma, 0.03 * ring_contrast);
}

// Whether (x, y) is inside [0, w-1] x [0, h-1], where Sample may be called.
template <typename T>
inline bool InFrame(const ImageView<T>& im, double x, double y) {
  return x >= 0 && y >= 0 && x <= im.width - 1 && y <= im.height - 1;
}

// Bilinear interpolation; the caller keeps (x, y) inside [0, w-1] x [0, h-1] (InFrame).
template <typename T>
inline float Sample(const ImageView<T>& im, double x, double y) {
  const int x0 = std::min(static_cast<int>(x), im.width - 2);
  const int y0 = std::min(static_cast<int>(y), im.height - 2);
  const float fx = static_cast<float>(x - x0), fy = static_cast<float>(y - y0);
  const T* p = im.data + y0 * im.stride + x0;
  const float top = p[0] + fx * (float(p[1]) - float(p[0]));
  const float bot = p[im.stride] + fx * (float(p[im.stride + 1]) - float(p[im.stride]));
  return top + fy * (bot - top);
}

// Sample at four points (x[k], y[k]): Sample's operations in Sample's order, in four SSE lanes
// (the ring reading is mostly these samples); the pixel loads stay scalar.
template <typename T>
inline void Sample4(const ImageView<T>& im, const double* x, const double* y, float* out) {
#ifdef __SSE2__
  const auto min32 = [](__m128i a, __m128i b) {  // SSE2 has no pminsd
    const __m128i gt = _mm_cmpgt_epi32(a, b);
    return _mm_or_si128(_mm_and_si128(gt, b), _mm_andnot_si128(gt, a));
  };
  const auto split = [&](const double* v, int lim, __m128i* i0, __m128* f) {
    // Set from scalars, not loaded: the caller's scalar stores would not forward to a 16-byte load.
    const __m128d lo = _mm_set_pd(v[1], v[0]), hi = _mm_set_pd(v[3], v[2]);
    *i0 = min32(_mm_unpacklo_epi64(_mm_cvttpd_epi32(lo), _mm_cvttpd_epi32(hi)), _mm_set1_epi32(lim));
    *f = _mm_movelh_ps(_mm_cvtpd_ps(_mm_sub_pd(lo, _mm_cvtepi32_pd(*i0))),
                       _mm_cvtpd_ps(_mm_sub_pd(hi, _mm_cvtepi32_pd(_mm_srli_si128(*i0, 8)))));
  };
  __m128i xi, yi;
  __m128 fx, fy;
  split(x, im.width - 2, &xi, &fx);
  split(y, im.height - 2, &yi, &fy);
  alignas(16) std::int32_t x0[4], y0[4];
  _mm_store_si128(reinterpret_cast<__m128i*>(x0), xi);
  _mm_store_si128(reinterpret_cast<__m128i*>(y0), yi);
  const T* p[4];
  for (int k = 0; k < 4; ++k) p[k] = im.data + y0[k] * im.stride + x0[k];
  // Lanes built in registers: scalar stores read back as one vector would stall store forwarding.
  __m128 p00, p01, p10, p11;
  if constexpr (std::is_same_v<T, std::uint8_t>) {  // a pixel and its right neighbour in one 16-bit load
    const auto pair = [](const std::uint8_t* q) {
      std::uint16_t v;
      std::memcpy(&v, q, 2);
      return static_cast<short>(v);
    };
    const std::ptrdiff_t s = im.stride;
    const __m128i w = _mm_set_epi16(pair(p[3] + s), pair(p[2] + s), pair(p[1] + s), pair(p[0] + s),
                                    pair(p[3]), pair(p[2]), pair(p[1]), pair(p[0]));
    const __m128i left = _mm_and_si128(w, _mm_set1_epi16(0xff)), right = _mm_srli_epi16(w, 8), z = _mm_setzero_si128();
    p00 = _mm_cvtepi32_ps(_mm_unpacklo_epi16(left, z)); p10 = _mm_cvtepi32_ps(_mm_unpackhi_epi16(left, z));
    p01 = _mm_cvtepi32_ps(_mm_unpacklo_epi16(right, z)); p11 = _mm_cvtepi32_ps(_mm_unpackhi_epi16(right, z));
  } else {
    const auto gather = [&](std::ptrdiff_t o) {
      return _mm_cvtepi32_ps(_mm_set_epi32(p[3][o], p[2][o], p[1][o], p[0][o]));
    };
    p00 = gather(0); p01 = gather(1); p10 = gather(im.stride); p11 = gather(im.stride + 1);
  }
  const __m128 top = _mm_add_ps(p00, _mm_mul_ps(fx, _mm_sub_ps(p01, p00)));
  const __m128 bot = _mm_add_ps(p10, _mm_mul_ps(fx, _mm_sub_ps(p11, p10)));
  _mm_storeu_ps(out, _mm_add_ps(top, _mm_mul_ps(fy, _mm_sub_ps(bot, top))));
#else
  for (int k = 0; k < 4; ++k) out[k] = Sample(im, x[k], y[k]);
#endif
}

// The affine map of the dot's ellipse: p = c + A·(ρ cos φ, −ρ sin φ). A = R(θ)·diag(a, b) has
// det > 0 and (cos φ, −sin φ) turns counter-clockwise on screen (y down) as φ grows, so
// increasing φ is counter-clockwise as seen on the target's face (SPEC.md §3).
struct Affine {
  double cx, cy, m00, m01, m10, m11;
  double i00, i01, i10, i11;  // inverse of A
  Affine() = default;
  Affine(const Target& t) : cx(t.x), cy(t.y) {
    const double c = std::cos(t.angle_rad), s = std::sin(t.angle_rad);
    m00 = c * t.a; m01 = -s * t.b; m10 = s * t.a; m11 = c * t.b;
    const double det = m00 * m11 - m01 * m10;
    i00 = m11 / det; i01 = -m01 / det; i10 = -m10 / det; i11 = m00 / det;
  }
  void Map(double rho, double cphi, double sphi, double* x, double* y) const {
    const double u = rho * cphi, v = -rho * sphi;
    *x = cx + m00 * u + m01 * v;
    *y = cy + m10 * u + m11 * v;
  }
  // Normalised radius of an image point (1 on the ellipse).
  double Rho2(double x, double y) const {
    const double dx = x - cx, dy = y - cy;
    const double u = i00 * dx + i01 * dy, v = i10 * dx + i11 * dy;
    return u * u + v * v;
  }
  double Rho(double x, double y) const { return std::sqrt(Rho2(x, y)); }
};

// A target's pattern at image points: +1 well inside a bright part, −1 well inside a dark part
// (kEdgePx from edges), 0 elsewhere: on edges, beyond its sticker, on an unread ring or an
// unknown sector.
struct Pattern {
  Affine aff;
  double margin;
  bool read;
  int N, phase;
  std::uint32_t word, unknown;

  int At(double px, double py, double* rho_out = nullptr) const {
    const int NS = 8, NA = N * NS;
    const double dx = px - aff.cx, dy = py - aff.cy;
    const double u = aff.i00 * dx + aff.i01 * dy, v = aff.i10 * dx + aff.i11 * dy;
    const double rho = std::sqrt(u * u + v * v);
    if (rho_out) *rho_out = rho;
    if (rho < 1 - margin) return 1;
    if (rho > 1 + margin && rho < 2 - margin) return -1;
    if (!read || rho < 2 + margin || rho > kRingOuter - margin) return 0;
    // (u, v) = ρ (cos φ, −sin φ); sample j is at φ = 2π (j + ½) / NA and sector k holds samples
    // phase + NS k .. + NS − 1, so q below is NS k + (position in the sector, 0..NS).
    double q = std::atan2(-v, u) / (2 * kPi) * NA - phase;
    q -= std::floor(q / NA) * NA;
    const int k = std::min(static_cast<int>(q / NS), N - 1);
    const double w = q - NS * k;
    if (w < 2 || w > NS - 2 || ((unknown >> k) & 1)) return 0;  // the core, samples 2..NS − 3 as in Decode
    return ((word >> k) & 1) ? 1 : -1;
  }
};

template <class Cand>
Pattern PatternOf(const Cand& x, int N) {
  return {Affine(x.t), EdgeMargin(x.t.b), x.read, N, x.phase, x.word, x.unknown};
}

// Calls f(x, y) at points well inside sector k of a ring (ρ 2..3, kEdgePx from the sector's and
// the ring's edges, every 0.5 px radially and at 16 angles) until f returns false.
template <class F>
void ForSectorPoints(const Affine& aff, double b, int N, int phase, int k, F&& f) {
  constexpr int kSteps = 16, NS = 8;
  const double m = EdgeMargin(b);
  const double width = 2 * kPi / N, start = 2 * kPi * phase / (N * NS) + width * k;
  std::array<double, kSteps> cos_w, sin_w, edge;  // edge: sine of the angle to the nearer sector edge
  for (int q = 0; q < kSteps; ++q) {
    const double w = (q + 0.5) / kSteps * width;
    cos_w[q] = std::cos(start + w), sin_w[q] = std::sin(start + w), edge[q] = std::sin(std::min(w, width - w));
  }
  for (double rho = 2 + m; rho <= kRingOuter - m; rho += 0.5 / b)
    for (int q = 0; q < kSteps; ++q) {
      if (rho * b * edge[q] < kEdgePx) continue;
      double x, y;
      aff.Map(rho, cos_w[q], sin_w[q], &x, &y);
      if (!f(x, y)) return;
    }
}

// The pixels [*x0, *x1] of row y with Rho2 <= r2 of an Affine, clipped to 0..width−1; false if
// none. Rho2 along the row is α·dx² + 2β·dx + γ with dx = x − cx, so the bounds are
// cx + (−β ∓ √(β² − α(γ − r2)))/α rounded inwards.
class RowSpans {
 public:
  explicit RowSpans(const Affine& a)
      : cx_(a.cx), cy_(a.cy), alpha_(a.i00 * a.i00 + a.i10 * a.i10), inv_alpha_(1 / alpha_),
        beta_(a.i00 * a.i01 + a.i10 * a.i11), gamma_(a.i01 * a.i01 + a.i11 * a.i11) {}
  bool operator()(int y, double r2, int width, int* x0, int* x1) const {
    const double dy = y - cy_;
    const double beta = beta_ * dy, gamma = gamma_ * dy * dy;
    const double disc = beta * beta - alpha_ * (gamma - r2);
    if (!(disc >= 0)) return false;
    const double root = std::sqrt(disc);
    *x0 = std::max(0, Round<true>(-beta - root));
    *x1 = std::min(width - 1, Round<false>(-beta + root));
    return *x0 <= *x1;
  }

 private:
  // ⌈cx + s/α⌉ (up) or ⌊cx + s/α⌋ exactly as with the division, without dividing per row:
  // below 1e6 px cx + s·(1/α) is within 1e-9 px of cx + s/α (a few ulps), so its integer part
  // decides unless it lies within kDoubt of an integer; then the division is done.
  template <bool up>
  int Round(double s) const {
    constexpr double kDoubt = 1e-7;
    const double v = cx_ + s * inv_alpha_;
    if (std::abs(v) < 1e6) {
      const int i = static_cast<int>(v) - (static_cast<int>(v) > v);  // ⌊v⌋
      const double f = v - i;  // exact
      if (f > kDoubt && f < 1 - kDoubt) return up ? i + 1 : i;
    }
    const double exact = cx_ + s / alpha_;
    return static_cast<int>(up ? std::ceil(exact) : std::floor(exact));
  }
  double cx_, cy_, alpha_, inv_alpha_, beta_, gamma_;
};

// The k-th smallest (0-based) of n < 2^bits unsigned integer keys, decided bit by bit from the
// top: the largest t with at most k keys below it; above the keys' highest differing bit all
// agree. Branch-free inner loops: a quickselect on noisy samples mispredicts about every other
// comparison, which cost most of the background's time. (Splitting the keys on each bit and
// keeping the side holding rank k was slower on the ring profiles: 0.59 against 0.45 µs a call.)
// Below the lowest differing bit all agree too: 16-bit pixels of a sensor with fewer bits, shifted
// up, cost no more than their sensor's depth. Bits below `lowest` are not decided: 0, or the
// ones all keys share.
template <typename Key>
inline Key SelectKey(const Key* key, int n, int k, int lowest = 0) {
  Key all_or = 0, all_and = static_cast<Key>(~Key{0});
  for (int i = 0; i < n; ++i) all_or |= key[i], all_and &= key[i];
  const Key differ = all_or ^ all_and;
  if (differ == 0) return all_and;
  const auto bits_below = [](int b) { return static_cast<Key>((std::uint64_t{1} << b) - 1); };
  const int top = 31 - __builtin_clz(differ), bottom = __builtin_ctz(differ);
  Key ans = static_cast<Key>(all_and & (~bits_below(top + 1) | (bits_below(bottom) & ~bits_below(lowest))));
  for (int b = top; b >= std::max(lowest, bottom); --b) {
    const Key t = static_cast<Key>(ans | (Key{1} << b));
    Key below = 0;  // in the keys' width: 16-bit lanes vectorise 8 at a time
    for (int i = 0; i < n; ++i) below += key[i] < t;
    if (static_cast<int>(below) <= k) ans = t;
  }
  return ans;
}

#ifdef __SSE2__
// 16 pixels: bit i set where row[i] > thr[i] (saturating difference non-zero).
inline unsigned Above16(const std::uint8_t* row, const std::uint8_t* thr) {
  const __m128i d = _mm_subs_epu8(_mm_loadu_si128(reinterpret_cast<const __m128i*>(row)),
                                  _mm_loadu_si128(reinterpret_cast<const __m128i*>(thr)));
  return ~static_cast<unsigned>(_mm_movemask_epi8(_mm_cmpeq_epi8(d, _mm_setzero_si128()))) & 0xffffu;
}
inline unsigned Above16(const std::uint16_t* row, const std::uint16_t* thr) {
  const auto not_above8 = [&](int k) {
    const __m128i d = _mm_subs_epu16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(row + k)),
                                     _mm_loadu_si128(reinterpret_cast<const __m128i*>(thr + k)));
    return _mm_cmpeq_epi16(d, _mm_setzero_si128());
  };
  return ~static_cast<unsigned>(_mm_movemask_epi8(_mm_packs_epi16(not_above8(0), not_above8(8)))) & 0xffffu;
}
#endif

// True if all K (a multiple of 16) pixels from row are <= t: the test for dark blocks, against
// their lowest threshold, costs no per-pixel threshold.
template <int K>
inline bool AllAtMost(const std::uint8_t* row, std::uint16_t t) {
#ifdef __SSE2__
  const __m128i v = _mm_set1_epi8(static_cast<char>(t));
  __m128i any = _mm_setzero_si128();
  for (int k = 0; k < K; k += 16)
    any = _mm_or_si128(any, _mm_subs_epu8(_mm_loadu_si128(reinterpret_cast<const __m128i*>(row + k)), v));
  return _mm_movemask_epi8(_mm_cmpeq_epi8(any, _mm_setzero_si128())) == 0xffff;
#else
  return std::all_of(row, row + K, [t](std::uint8_t p) { return p <= t; });
#endif
}
template <int K>
inline bool AllAtMost(const std::uint16_t* row, std::uint16_t t) {
#ifdef __SSE2__
  const __m128i v = _mm_set1_epi16(static_cast<short>(t));
  __m128i any = _mm_setzero_si128();
  for (int k = 0; k < K; k += 8)
    any = _mm_or_si128(any, _mm_subs_epu16(_mm_loadu_si128(reinterpret_cast<const __m128i*>(row + k)), v));
  return _mm_movemask_epi8(_mm_cmpeq_epi16(any, _mm_setzero_si128())) == 0xffff;
#else
  return std::all_of(row, row + K, [t](std::uint16_t p) { return p <= t; });
#endif
}

// Bit i set where row[i] > thr[i], for i < n <= 64; bits from n on are 0.
template <typename T>
inline std::uint64_t AboveMask(const T* row, const T* thr, int n) {
  int i = 0;
  std::uint64_t m = 0;
#ifdef __SSE2__
  if (n == 64)
    return Above16(row, thr) | std::uint64_t{Above16(row + 16, thr + 16)} << 16 |
           std::uint64_t{Above16(row + 32, thr + 32)} << 32 | std::uint64_t{Above16(row + 48, thr + 48)} << 48;
  for (; i + 16 <= n; i += 16) m |= std::uint64_t{Above16(row + i, thr + i)} << i;
#endif
  for (; i < n; ++i) m |= static_cast<std::uint64_t>(row[i] > thr[i]) << i;
  return m;
}

using detail::RampPiece;

template <typename T>
inline int ThresholdAt(const RampPiece& q, int x, float top) {
  return static_cast<T>(static_cast<int>(std::min(top, q.v0 + q.slope * (x - q.x0))));
}

// out[x] for x in [xa, xb) of piece q (vectorises: no aliasing state).
template <typename T>
void Ramp(T* out, int xa, int xb, RampPiece q, float top) {
  for (int x = xa; x < xb; ++x) out[x] = static_cast<T>(ThresholdAt<T>(q, x, top));
}

// j mod n for 0 <= j < 2n (ring indices run less than one turn past the end), without the
// integer division of j % n, which the phase search does 448 times per ring.
inline int Wrap(int j, int n) { return j < n ? j : j - n; }

// Rank of the median as Percentile(·, 0.5) takes it.
inline int MedianRank(std::size_t n) { return static_cast<int>(0.5 * (n - 1) + 0.5); }

// The median of 9 values by a network of 19 compare-exchanges (min and max, no branch): with
// nth_element, whose comparisons mispredict, a 2448×2048 frame took about 6 % longer.
inline float Median9(float* p) {
  const auto sort2 = [p](int i, int j) {
    const float lo = std::min(p[i], p[j]), hi = std::max(p[i], p[j]);
    p[i] = lo, p[j] = hi;
  };
  sort2(1, 2), sort2(4, 5), sort2(7, 8), sort2(0, 1), sort2(3, 4), sort2(6, 7), sort2(1, 2);
  sort2(4, 5), sort2(7, 8), sort2(0, 3), sort2(5, 8), sort2(4, 7), sort2(3, 6), sort2(1, 4);
  sort2(2, 5), sort2(4, 7), sort2(4, 2), sort2(6, 4), sort2(4, 2);
  return p[4];
}

// The element of rank round(q·(n − 1)), exactly as nth_element finds it, selected on
// order-preserving integer keys of the floats (nth_element's mispredictions cost ring reading a
// third of its time). The top 16 bits of the keys (sign, exponent, 7 bits of mantissa) are decided
// over all keys, the rest only over the few keys that share them: 0.37 against 0.54 µs a call on
// the ring profiles of the samples. Overwrites the range.
float Percentile(float* begin, float* end, double q) {
  if (begin == end) return 0.f;
  const int n = static_cast<int>(end - begin), k = static_cast<int>(q * (n - 1) + 0.5);
  std::uint32_t* key = reinterpret_cast<std::uint32_t*>(begin);
  for (int i = 0; i < n; ++i) {
    std::uint32_t b;
    std::memcpy(&b, begin + i, 4);
    key[i] = (b >> 31) ? ~b : b | 0x80000000u;  // negative floats reversed, below the positive ones
  }
  const std::uint32_t hi = SelectKey(key, n, k, 16) >> 16;
  int m = 0, below = 0;
  for (int i = 0; i < n; ++i) {  // keys with other top bits are all below or all above rank k
    const std::uint32_t v = key[i];
    below += (v >> 16) < hi;
    key[m] = v;
    m += (v >> 16) == hi;
  }
  std::uint32_t ans = SelectKey(key, m, k - below);
  ans = (ans >> 31) ? ans & 0x7fffffffu : ~ans;
  float out;
  std::memcpy(&out, &ans, 4);
  return out;
}

// Around a measured blob: kAround points on its ellipse grown by `gap` px, (a + gap, b + gap) at
// angles 2πj/kAround; false if one is outside the frame.
constexpr int kAround = 32;
const std::array<double, 2 * kAround>& AroundUnit() {  // cos, then sin, of the angles
  static const auto u = [] {
    std::array<double, 2 * kAround> v{};
    for (int j = 0; j < kAround; ++j) v[j] = std::cos(2 * kPi * j / kAround), v[kAround + j] = std::sin(2 * kPi * j / kAround);
    return v;
  }();
  return u;
}

bool AroundPoints(const Target& t, double gap, int width, int height, double* x, double* y) {
  const double ra = t.a + gap, rb = t.b + gap;  // a >= b: the circle of radius ra holds the ellipse
  if (t.x - ra < 0 || t.y - ra < 0 || t.x + ra > width - 1 || t.y + ra > height - 1) return false;
  const auto& unit = AroundUnit();
  const double c = std::cos(t.angle_rad), s = std::sin(t.angle_rad);
  const double cu = c * ra, su = s * ra, cv = c * rb, sv = s * rb;
  for (int j = 0; j < kAround / 2; ++j) {  // the point half a turn on is the mirror image
    const double dx = cu * unit[j] - sv * unit[kAround + j], dy = su * unit[j] + cv * unit[kAround + j];
    x[j] = t.x + dx, y[j] = t.y + dy;
    x[j + kAround / 2] = t.x - dx, y[j + kAround / 2] = t.y - dy;
  }
  return true;
}

// A target's image is a bright disk on a background at least as bright as the local one; an
// opaque thing in front (not retro-reflective) is darker. An eighth of the ellipse grown by
// `gap` px (beyond the reach of the blur) darker than the background by 3σ on average, or under
// half of it and 1.5σ under it, means the blob may be cut: a ring sector whose dot is hidden, a
// dot partly covered (its centre is off). Rendered frames: the worst eighth of fully visible
// targets ≥ −1.6σ and ≥ 0.8 of the background, of cut ring segments ≤ −3.8σ. The second decides
// in dim frames only: 3σ under a ground of 1 DN (σ at its floor) is below 0, and pieces of rings
// beside a dark occluder (0.04–0.45 of the ground) were reported as dots. Half alone is noise on a
// black background (its ground 0–1 DN, the read noise cut at 0): it lost 4–6 % of the targets.
template <typename T>
bool NextToOccluder(const ImageView<T>& im, const Target& t, double gap, double sigma) {
  double x[kAround], y[kAround];
  if (!AroundPoints(t, gap, im.width, im.height, x, y)) return false;  // at the frame border: not known
  // Bilinear: the nearest pixels alone (4 per eighth, some shared) rejected a clean dot on a
  // cluster of noise (1 in 10⁵ fully visible targets).
  const double bg = t.background, level = std::max(bg - 3 * sigma, std::min(0.5 * bg, bg - 1.5 * sigma));
  float v[4];
  for (int j = 0; j < kAround; j += 4) {
    Sample4(im, x + j, y + j, v);
    if (v[0] + v[1] + v[2] + v[3] < 4 * level) return true;
  }
  return false;
}

// Adds harmonic m of kAround samples at AroundPoints' angles to (*cm, *sm).
inline void AddHarmonic(const float* v, int m, double* cm, double* sm) {
  const auto& unit = AroundUnit();
  for (int j = 0; j < kAround; ++j) {
    const int k = (m * j) % kAround;
    *cm += v[j] * unit[k], *sm += v[j] * unit[kAround + k];
  }
}

// A blurred disk's image is point-symmetric about its centre (the image of a circle is an
// ellipse, the blur is symmetric), at any view angle: its skirt, 1 px outside the half-maximum
// ellipse, has no odd harmonics. Glints (stars, triangles, hooks, crescents) do; harmonics 3 and
// 5 are tested (1 also follows a shading gradient and centre error). Their amplitude over 32
// samples has a noise of about 0.25σ per coefficient. Rendered fully visible targets and the
// samples ≤ 0.016 of the contrast, the star glints that passed the edge test 0.065.
template <typename T>
bool SkirtAsymmetric(const ImageView<T>& im, const Target& t, double sigma) {
  constexpr double kGapPx = 1.0, kMaxOdd = 0.03;
  double x[kAround], y[kAround];
  if (!AroundPoints(t, kGapPx, im.width, im.height, x, y)) return false;
  float v[kAround];
  for (int j = 0; j < kAround; j += 4) Sample4(im, x + j, y + j, v + j);
  double power = 0;
  for (const int m : {3, 5}) {
    double cm = 0, sm = 0;
    AddHarmonic(v, m, &cm, &sm);
    power += cm * cm + sm * sm;
  }
  const double amplitude = 2.0 / kAround * std::sqrt(power);
  return amplitude > std::max(kMaxOdd * (t.peak - t.background), 3 * sigma);
}

// A ring sector is wider at its outer end than at its inner one (3 : 2), and at 16–20 bits it is
// about as long as wide: one whose dot is hidden or not measured passes as a plain dot. The image
// of a disk is point-symmetric (above); the taper is a third harmonic of the levels across the
// blob's edge, the same at −0.5, 0 and 0.5 px from the half-maximum ellipse, so the three are
// summed before the amplitude is taken (the noise adds up less). Rendered fully visible plain dots
// (36000 at N 14–20) and the samples' dots: ≤ 0.009 of the contrast and ≤ 1.25σ; the seven
// sectors reported as dots in 6000 frames at 18 and 20 bits (two of them before Split's rule):
// ≥ 0.034 and ≥ 2.7σ. Sectors of rings with a 3.5 px dot, blurred by σ 0.8 px, have 0.013–0.023:
// some of those still pass.
template <typename T>
bool Tapered(const ImageView<T>& im, const Target& t, double sigma) {
  constexpr double kGapsPx[3] = {-0.5, 0.0, 0.5}, kMaxThird = 0.02, kMaxSigmas = 2.0;
  double cm = 0, sm = 0;
  for (const double gap : kGapsPx) {
    double x[kAround], y[kAround];
    if (!AroundPoints(t, gap, im.width, im.height, x, y)) return false;
    float v[kAround];
    for (int j = 0; j < kAround; j += 4) Sample4(im, x + j, y + j, v + j);
    AddHarmonic(v, 3, &cm, &sm);
  }
  const double amplitude = 2.0 / kAround * std::hypot(cm, sm) / 3;
  return amplitude > std::max(kMaxThird * (t.peak - t.background), kMaxSigmas * sigma);
}

// Calls f(i, j) at the core of sector k of a ring read at `phase`: its samples i = 2..5 of the 8
// per sector (the two at each end take the blur of the sectors beside), j indexing a profile of
// 8N samples.
template <class F>
void ForCoreSamples(int N, int phase, int k, F&& f) {
  constexpr int NS = 8;
  for (int i = 2; i < NS - 2; ++i) f(i, Wrap(phase + NS * k + i, N * NS));
}

// Calls f(x, y) at the core samples of sector k of a read ring, at directions cos, sin, on the
// three ring profiles, until f returns false.
template <class F>
void ForCorePoints(const Affine& aff, const double* cos, const double* sin, int N, int phase, int k, F&& f) {
  bool more = true;
  ForCoreSamples(N, phase, k, [&](int, int j) {
    for (int p = 0; p < 3 && more; ++p) {
      double x, y;
      aff.Map(kProfileRho[p], cos[j], sin[j], &x, &y);
      more = f(x, y);
    }
  });
}

// Each ring profile's samples summed over each sector's core (ForCoreSamples), the samples left
// out not counted: Decode's bit test takes them once, the tests after it read them. A sector
// with no sample at 2.5r is unknown; neither test reads an unknown sector.
struct CoreSums {
  double sum[3][32];  // N <= 20 (Check)
  int n[3][32];
  double Mean(int p, int k) const { return sum[p][k] / n[p][k]; }
};

// Whether something lit lies over a read 0 sector, in front of it or on it. An occluder that is
// not retro-reflective but lit by the flash (a grey one: brighter than the background, darker
// than the ring's mid) hides the 1 sectors under it as 0s, and is not darker than the background,
// as OccluderLevel needs. It lifts what should be the target's dark:
// - where its chord crosses the annulus in front of the sectors it hides, where no part of the
//   pattern is bright, so little blur reaches. The mean of the annulus (1.5r) and the inner
//   profile (1.5 px inside the ring) over each read 0 sector's core is tested: fully visible
//   rings lie under 0.032 of the contrast (b 4–6 px), 0.013 (b ≥ 6), 0.047 (b 3–4); the wrong
//   reads at 0.026–0.13 (b ≥ 5.2). 0.04 of the contrast is scaled by (5 px / b)² for small
//   dots, where the blur of the dot and of the sectors beside reaches closer ((4 px / b)² refused
//   a fully visible ring of b = 3.3 px in 1000 frames of row 2).
// - on the hidden sectors themselves, seen where a read 0 sector has 0 sectors on both sides, so
//   that no blur of the pattern reaches its core: the mean of its core on the three ring
//   profiles is tested. Its limit is 0.025 of the contrast, scaled as in front, or 2σ (a mean of
//   12 samples). Fully visible rings reach 0.6 of it (200 frames each at 14 and 20 bits, b 3–15
//   px: 0.012 of the contrast, 0.026 for 20084's 9131 at b = 3.8 px); the five wrong reads left
//   by the test in front (at 0.12 of full scale, 400 frames) lay at 0.068–0.15 (session 13).
//   Session 13's limit, 0.04 of the contrast over the median of the annulus and the outside,
//   let wide occluders 6–8 DN over the ground (contrast about 190, their edge across the
//   annulus) through: 61 wrong IDs in 8640 synthetic cases at r = 7 px, none now (session 14).
//   Beside a 1 sector the blur reaches up to 0.13 (20 bits, b 3–5 px): there only a model of
//   the blur would tell.
// Both are above the ground: the lower quartile of the annulus and the outside (Decode). In 200
// rendered frames with 12 occluders at 0.12 of full scale (background 0.047) the two tests, with
// the per-profile edge test below, took all 19 wrong IDs, and all 10 at 0.25. An occluder as
// bright as the background shows nothing here.
bool LitOverZeros(const float* ring, const std::uint8_t* mask, const CoreSums& cores, int N, int phase,
                  std::uint32_t ones, double ground, double background, double contrast, double noise_sigma, double b) {
  constexpr int kMinSamples = 4;
  const int NA = N * 8;
  const double small = std::max(1.0, 5.0 / b);
  // In front: the darker of the ground and the background around the target. On the sectors: the
  // ground, which can be lighter than the background around (by about 5 DN, for a contrast of 149,
  // under a fully visible ring at 20 bits that the darker one refused).
  const double in_front = std::min(ground, background) + std::max(4.0 * noise_sigma, 0.04 * small * small * contrast);
  const double on = ground + std::max(2.0 * noise_sigma, 0.025 * small * small * contrast);
  for (int k = 0; k < N; ++k) {
    if ((ones >> k) & 1) continue;
    double sum = 0;  // the annulus and the inner profile
    int n = 0;
    ForCoreSamples(N, phase, k, [&](int, int j) {
      for (const int p : {3, kProfiles})
        if (!mask || !mask[p * NA + j]) sum += ring[p * NA + j], ++n;  // left out: not counted
    });
    if (n >= kMinSamples && sum > in_front * n) return true;
    const int before = k ? k - 1 : N - 1, after = k + 1 < N ? k + 1 : 0;
    if (((ones >> before) & 1) || ((ones >> after) & 1)) continue;
    sum = 0, n = 0;  // the three ring profiles
    for (int p = 0; p < 3; ++p) sum += cores.sum[p][k], n += cores.n[p][k];
    if (n >= kMinSamples && sum > on * n) return true;
  }
  return false;
}

// Whether every level change of a read ring lies on a sector boundary, as in the image of a
// ring of sectors (the blur is symmetric). A plain target raised over the ring, its dot in the
// ring's band, reads as a 1 run while its dark ground hides the sectors beside it; at 16–20 bits
// the dot (1.25r across) spans 1.3–1.6 sectors, so its run's edges lie off the boundaries: by
// 0.24 and 0.26 of a sector in the two wrong IDs of 2400 rendered frames at 18 bits, against at
// most 0.07 in 24000 fully visible rings read right (N 14–20) and 0.025 on the samples. The edge
// of an occluder as bright as the ring's dark cuts a 1 sector along a chord, at another angle on
// each profile: so each profile is tested, not only their mean (session 12). At each boundary
// between a known 1 and a known 0 sector, the crossing nearest the boundary (between the last
// core sample before it and the first after it: one exists) of the level halfway between the two
// sectors' cores is interpolated on each of the three profiles; a profile's mean over the
// boundaries is its sub-sample phase. Halfway between the cores, not the ring's mid: that is
// taken from the brightest tenth of the ring, which at 20 bits is the edges of 1025's only two 1
// sectors, so every edge of that code lay up to 0.15 of a sector outwards (session 13). Boundaries with
// a sample left out (a neighbour's sticker) are not tested.
bool EdgesOnBoundaries(const float* ring, const std::uint8_t* mask, const CoreSums& cores, int N, int phase,
                       std::uint32_t word, std::uint32_t unknown) {
  constexpr int NS = 8;
  constexpr double kMaxOffset = 0.15;  // sectors
  const int NA = N * NS;
  double offset[32][3];  // N <= 20 (Check)
  int n = 0;
  for (int k = 0; k < N; ++k) {
    const int k2 = k + 1 < N ? k + 1 : 0;
    if (((unknown >> k) & 1) || ((unknown >> k2) & 1) || ((word >> k) & 1) == ((word >> k2) & 1)) continue;
    const int first = phase + NS * (k + 1);  // sector k2's first sample; the boundary is 0.5 before
    bool shown = true;
    for (int p = 0; p < 3 && shown; ++p) {
      const float* v = ring + p * NA;
      if (!cores.n[p][k] || !cores.n[p][k2]) {
        shown = false;
        break;
      }
      const double mid = 0.5 * (cores.Mean(p, k) + cores.Mean(p, k2));
      double nearest = NS;
      for (int d = -3; d <= 2; ++d) {
        const int j0 = Wrap(first + d, NA), j1 = Wrap(first + d + 1, NA);
        if (mask && (mask[p * NA + j0] || mask[p * NA + j1])) {
          shown = false;
          break;
        }
        if ((v[j0] - mid) * (v[j1] - mid) > 0 || v[j0] == v[j1]) continue;
        const double x = d + 0.5 + (v[j0] - mid) / (v[j0] - v[j1]);
        if (std::abs(x) < std::abs(nearest)) nearest = x;
      }
      offset[n][p] = nearest;
    }
    n += shown;
  }
  for (int p = 0; p < 3; ++p) {
    double phase_residual = 0;
    for (int i = 0; i < n; ++i) phase_residual += offset[i][p] / n;
    for (int i = 0; i < n; ++i)
      if (std::abs(offset[i][p] - phase_residual) > kMaxOffset * NS) return false;
  }
  return true;
}

}  // namespace

Detector::Detector(const DetectionOptions& options) : options_(options) {
  options_.Check();
  std::sort(options_.known_codes.begin(), options_.known_codes.end());
  const int NA = 8 * options_.bits;  // 8 samples per sector, at the sample centres
  for (int j = 0; j < NA; ++j) {
    cos_.push_back(std::cos(2 * kPi * (j + 0.5) / NA));
    sin_.push_back(std::sin(2 * kPi * (j + 0.5) / NA));
  }
}

// A valid code and, given the field's codes, one of them.
bool Detector::Listed(std::uint32_t code) const {
  const auto& known = options_.known_codes;
  return IsValidCode(code, options_.bits) && (known.empty() || std::binary_search(known.begin(), known.end(), code));
}

const DetectionResult& Detector::Detect(const ImageView<std::uint8_t>& image) { return Process(image); }
const DetectionResult& Detector::Detect(const ImageView<std::uint16_t>& image) { return Process(image); }

DetectionResult DetectTargets(const ImageView<std::uint8_t>& image, const DetectionOptions& options) {
  return Detector(options).Detect(image);
}
DetectionResult DetectTargets(const ImageView<std::uint16_t>& image, const DetectionOptions& options) {
  return Detector(options).Detect(image);
}

template <>
std::vector<std::uint8_t>& Detector::ThresholdRow<std::uint8_t>() { return thr_row8_; }
template <>
std::vector<std::uint16_t>& Detector::ThresholdRow<std::uint16_t>() { return thr_row_; }

int Detector::Find(int i) {
  while (parent_[i] != i) {
    parent_[i] = parent_[parent_[i]];
    i = parent_[i];
  }
  return i;
}

// Too small to be a dot of min_radius_px at threshold, or too wide for one of max_radius_px.
bool Detector::OutOfSize(const Component& c) const {
  const double r_max = options_.max_radius_px;
  return c.area < 0.5 * kPi * options_.min_radius_px * options_.min_radius_px || c.x1 - c.x0 > 2 * r_max + 4 ||
         c.y1 - c.y0 > 2 * r_max + 4;
}

double Detector::BackgroundAt(double x, double y) const {
  const double cell = options_.cell_px;
  const double u = std::clamp(x / cell - 0.5 + 0.5 / cell, 0.0, grid_w_ - 1.0);
  const double v = std::clamp(y / cell - 0.5 + 0.5 / cell, 0.0, grid_h_ - 1.0);
  const int i = std::min(static_cast<int>(u), grid_w_ - 2 < 0 ? 0 : grid_w_ - 2);
  const int j = std::min(static_cast<int>(v), grid_h_ - 2 < 0 ? 0 : grid_h_ - 2);
  const int i1 = std::min(i + 1, grid_w_ - 1), j1 = std::min(j + 1, grid_h_ - 1);
  const double fu = u - i, fv = v - j;
  const float* g = grid_bg_.data();
  const double top = g[j * grid_w_ + i] * (1 - fu) + g[j * grid_w_ + i1] * fu;
  const double bot = g[j1 * grid_w_ + i] * (1 - fu) + g[j1 * grid_w_ + i1] * fu;
  return top * (1 - fv) + bot * fv;
}

template <typename T>
const DetectionResult& Detector::Process(const ImageView<T>& image) {
  PHOTOPOSE_CHECK(image.data != nullptr && image.width > 0 && image.height > 0, "empty image");
  PHOTOPOSE_CHECK(image.stride >= image.width, "stride ", image.stride, " < width ", image.width);
  result_.targets.clear();
  result_.summary = DetectionSummary();
  if (image.width < 8 || image.height < 8) return result_;

  Background(image);
  Segment(image);
  StickerGround(image);

  // Compact components first, then the deferred ones, each largest first: a dot with a code
  // ring claims the components after it inside its ring zone before they are measured, so ring
  // segments cost nothing and are never reported. Arcs of a ring can be larger than its dot;
  // being deferred, they are claimed rather than measured and split in vain.
  DetectionSummary& s = result_.summary;
  comp_order_.resize(comps_.size());
  for (std::size_t i = 0; i < comps_.size(); ++i) comp_order_[i] = static_cast<int>(i);
  std::sort(comp_order_.begin(), comp_order_.end(), [this](int p, int q) {
    const Component &a = comps_[p], &b = comps_[q];
    return a.deferred != b.deferred ? b.deferred : a.area > b.area;
  });
  cands_.clear();
  for (std::size_t i = 0; i < comp_order_.size(); ++i) {
    const Component& c = comps_[comp_order_[i]];
    if (c.suppressed) {
      ++s.ring_segments;
      continue;
    }
    if (OutOfSize(c)) {
      ++s.rejected_size;
      continue;
    }
    if (c.edge) {
      ++s.rejected_edge;
      continue;
    }
    Candidate cand;
    if (Measure(image, c, &cand)) {
      Accept(image, &cand, i + 1, 0);
    } else if (shape_rejected_) {
      Split(image, c, i + 1);
    }
  }
  DropRingSegments();
  ReadPastNeighbours(image);
  DropDoubtfulCodes(image);
  ring_contrasts_.clear();
  for (const Candidate& c : cands_)
    if (c.read) ring_contrasts_.push_back(static_cast<float>(c.ring_contrast));
  // As Decode tests a 0 sector's mean: σ of a mean of its 3 profiles' 4 core samples.
  const double ground = std::isnan(sticker_ground_) ? s.background_median : sticker_ground_;
  s.occluder_level_dn =
      ring_contrasts_.empty()
          ? std::numeric_limits<double>::quiet_NaN()
          : OccluderLevel(ground, Percentile(ring_contrasts_.data(), ring_contrasts_.data() + ring_contrasts_.size(), 0.5),
                          s.noise_sigma / std::sqrt(12.0));
  for (Candidate& c : cands_) {
    s.rings_unread += c.t.coded && options_.decode && c.t.id < 0;
    // Something bright in the window (a neighbour's ring reaching in, a cable tie) pulls the
    // centroid off the conic centre: up to 0.33 px for a target half behind a raised one, whose
    // conic centre is then right (≤ 0.01 px); beyond 1 px (cable ties: 1.2–1.5 px) neither is.
    // Centroid reports the conic centre when the shift exceeds max_centre_shift_px.
    if (Centroid(image, &c) > 1.0) {
      ++s.rejected_context;
      continue;
    }
    if (options_.correct_perspective && c.t.id >= 0) CorrectPerspective(image, &c);
    result_.targets.push_back(c.t);
    if (c.t.id >= 0) ++s.coded;
  }
  std::sort(result_.targets.begin(), result_.targets.end(),
            [](const Target& p, const Target& q) { return p.y < q.y || (p.y == q.y && p.x < q.x); });
  s.targets = static_cast<int>(result_.targets.size());
  return result_;
}

// Two ways for a ring to give a valid, wrong code that no test of its own samples sees (5 of
// 2000 rendered frames before this test):
// - A raised target in front hides part of the ring behind its sticker, dark like a 0 sector.
//   To flip a 1 unseen the sticker (to 3r coded, 2r plain, as rendered) must cover a sector's
//   whole core, the profiles at 2.25r..2.75r (Decode), so reach inside kHiddenRho. Such a
//   sector's bit is unknown unless the rest of the sector, outside the sticker, shows it
//   (Confirmed) or the image shows the ring in front of that target (InFront). (On the samples
//   neighbours' rings come closer than 3r without overlapping.)
// - Something bright across a 0 sector (a cable tie, a glint) makes it a 1. Such things go on
//   beyond the ring: the bit of a 1 sector that is still bright at kBeyondRho, where no other
//   target's pattern explains it, is unknown.
// The ring keeps an ID only if exactly one valid code agrees with its known bits; that code may
// differ from the word read (a hidden 1 sector, completed by the others).
template <typename T>
void Detector::DropDoubtfulCodes(const ImageView<T>& im) {
  const auto& unit = AroundUnit();  // kAround directions around the other target's sticker
  constexpr double kHiddenRho = 2.4, kBeyondRho = 3.3;
  const int N = options_.bits;
  for (Candidate& c : cands_) {
    if (!c.read) continue;
    const Affine aff(c.t);
    const double reach = kBeyondRho * c.t.a;
    std::uint32_t unknown = c.unknown;  // sectors whose bit the image may not show
    for (const Candidate& o : cands_) {
      if (&o == &c) continue;
      const double extent = StickerRho(o.t) * o.t.a;  // the largest sticker o may have
      if (std::abs(o.t.x - c.t.x) > reach + extent || std::abs(o.t.y - c.t.y) > reach + extent) continue;
      const bool ringed = o.t.coded && (o.read || RingSeenOutside(im, o, c));
      const double sticker = ringed ? kRingOuter : kPlainGround;
      const Affine other(o.t);
      bool reaches = aff.Rho(o.t.x, o.t.y) < kHiddenRho;
      for (int k = 0; k < kAround && !reaches; ++k) {
        double x, y;
        other.Map(sticker, unit[k], unit[kAround + k], &x, &y);
        reaches = aff.Rho(x, y) < kHiddenRho;
      }
      // Only a sector whose core samples all lie inside the sticker (1 px of blur added) can be
      // flipped: partly covered, the rest shows the true bit and the consistency test fails.
      const double extent_rho = sticker + 1.0 / o.t.b;
      std::uint32_t covered = 0;  // sectors whose core o's sticker may hide (and not yet unknown)
      for (int k = 0; k < N && reaches; ++k) {
        if ((unknown >> k) & 1) continue;
        bool core = true;
        ForCorePoints(aff, cos_.data(), sin_.data(), N, c.phase, k, [&](double x, double y) {
          return core = other.Rho2(x, y) < extent_rho * extent_rho;
        });
        if (core && !Confirmed(im, c, o, k)) covered |= 1u << k;
      }
      if (covered && !InFront(im, c, o, ringed)) unknown |= covered;
    }
    std::uint32_t crossed = 0;  // 1 sectors still bright beyond the ring, unexplained
    for (int k = 0; k < N; ++k) {
      if (!((c.word >> k) & 1) || ((unknown >> k) & 1)) continue;
      ForCoreSamples(N, c.phase, k, [&](int, int j) {
        if ((crossed >> k) & 1) return;
        double x, y;
        aff.Map(kBeyondRho, cos_[j], sin_[j], &x, &y);
        if (!InFrame(im, x, y) || Sample(im, x, y) <= c.ring_mid) return;
        bool explained = false;
        for (const Candidate& o : cands_) {
          if (&o == &c || std::abs(o.t.x - x) > kRingOuter * o.t.a || std::abs(o.t.y - y) > kRingOuter * o.t.a) continue;
          const double rho = Affine(o.t).Rho(x, y);
          explained = explained || rho < (o.t.coded ? kRingOuter + 0.1 : 1.5);  // its ring or its dot
        }
        if (!explained) crossed |= 1u << k;
      });
    }
    unknown |= crossed | OverlaidSectors(im, c, crossed);
    // Valid codes have an even number of bits, so one unknown sector (a glint across the ring,
    // a sector hidden by a neighbour) always leaves one; two often leave two. The code comes
    // from the final word, which ShownBit may have completed after Decode.
    bool doubtful = __builtin_popcount(unknown) > 8;
    if (!doubtful) {
      std::uint32_t code = 0;
      int valid = 0;
      for (std::uint32_t s = unknown; valid < 2; s = (s - 1) & unknown) {
        const std::uint32_t w = CodeFromWord((c.word & ~unknown) | s, N);
        if (Listed(w) && (!valid || w != code)) code = w, ++valid;
        if (!s) break;
      }
      doubtful = valid != 1;
      if (!doubtful) c.t.id = code;
      else if (!unknown && IsValidCode(CodeFromWord(c.word, N), N)) ++result_.summary.codes_unlisted;
    }
    if (doubtful) c.t.id = -1;
  }
}

// What crosses the ring beyond a 1 sector may also lie along it inside the band and make 0
// sectors 1 there that are not bright beyond it (a cable tie tangent to the ring did, a wrong ID
// in 6000 frames at 18 bits). Where it lies over the ring it adds to it, and where it lies alone
// it need not match the ring: from a crossed sector brighter than the dot's peak (the same
// material) by kOverlaid of the peak over the dark, the 1 sectors next to it that are as bright
// are unknown too. (The ring's median 1 level is no reference: the tie may cover half the 1s.
// The whole run of every crossed sector cost 3 and 6 fully visible IDs in 300 frames: plain dots
// behind a ring touching its arc.)
template <typename T>
std::uint32_t Detector::OverlaidSectors(const ImageView<T>& im, const Candidate& c, std::uint32_t crossed) const {
  if (!crossed) return 0;
  constexpr double kOverlaid = 0.1;
  const int N = options_.bits, NS = 8;
  const Affine aff(c.t);
  double level[32];  // mean of each 1 sector's core samples
  for (int k = 0; k < N; ++k) {
    level[k] = 0;
    if (!((c.word >> k) & 1)) continue;
    ForCorePoints(aff, cos_.data(), sin_.data(), N, c.phase, k, [&](double x, double y) {
      level[k] += Sample(im, x, y);  // the whole ring is in the frame (Decode)
      return true;
    });
    level[k] /= 3 * (NS - 4);
  }
  const double dark = c.ring_mid - 0.5 * c.ring_contrast;
  const double limit = c.t.peak + kOverlaid * (c.t.peak - dark);
  std::uint32_t overlaid_sectors = 0;
  for (int k = 0; k < N; ++k) {
    if (!((crossed >> k) & 1) || level[k] <= limit) continue;
    const auto overlaid = [&](int j) { return ((c.word >> j) & 1) && level[j] > limit; };
    for (int q = 1; q < N && overlaid((k + q) % N); ++q) overlaid_sectors |= 1u << ((k + q) % N);
    for (int q = 1; q < N && overlaid((k + N - q) % N); ++q) overlaid_sectors |= 1u << ((k + N - q) % N);
  }
  return overlaid_sectors;
}

// A ring that Decode could not read, with another target's sticker reaching into it, is read
// again without the samples that sticker may cover (Decode). A sector left unknown gets its bit
// back where the image shows it between the stickers (ShownBit); all rings are re-read before
// any bit is given back, so no result depends on the order of the candidates.
template <typename T>
void Detector::ReadPastNeighbours(const ImageView<T>& im) {
  if (!options_.decode) return;
  const auto gather = [&](std::size_t i) {
    const Candidate& c = cands_[i];
    const double reach = kProfileRho[4] * c.t.a;
    near_.clear();
    for (std::size_t j = 0; j < cands_.size(); ++j) {
      const Target& o = cands_[j].t;
      const double extent = StickerRho(o) * o.a + 2;
      if (j != i && std::abs(o.x - c.t.x) < reach + extent && std::abs(o.y - c.t.y) < reach + extent)
        near_.push_back(static_cast<int>(j));
    }
  };
  for (std::size_t i = 0; i < cands_.size(); ++i) {
    Candidate& c = cands_[i];
    if (!c.t.coded || c.read || c.t.b < options_.min_decode_radius_px) continue;
    gather(i);
    if (near_.empty()) continue;
    Decode(im, &c, near_.data(), static_cast<int>(near_.size()));
  }
  for (std::size_t i = 0; i < cands_.size(); ++i) {
    Candidate& c = cands_[i];
    if (!c.read || !c.unknown) continue;  // only a re-read leaves sectors unknown
    gather(i);
    for (int k = 0; k < options_.bits; ++k) {
      if (!((c.unknown >> k) & 1)) continue;
      const int bit = ShownBit(im, c, k);
      if (bit >= 0) c.shown |= 1u << k, c.shown_word |= static_cast<std::uint32_t>(bit) << k;
    }
  }
  for (Candidate& c : cands_) c.word |= c.shown_word, c.unknown &= ~c.shown;
}

// The bit of sector k of c's ring, which neighbours' stickers (near_) may cover, from points
// well inside it (ForSectorPoints): outside every sticker (kEdgePx of blur added) the image
// shows c whichever target is in front, bright or dark; inside the known dark of every sticker
// over the point (a neighbour's annulus or read 0 sector), bright shows c in front with a 1
// there, while dark shows nothing. kMinShown points must show the bit and none the other.
// Returns 0 or 1, or −1 if the image does not show it (or more than kMaxNear targets are near).
template <typename T>
int Detector::ShownBit(const ImageView<T>& im, const Candidate& c, int k) const {
  constexpr int kMinShown = 4, kMaxNear = 8;
  const int N = options_.bits;
  const Affine aff(c.t);
  std::array<Pattern, kMaxNear> near;
  std::array<double, kMaxNear> beyond;
  int n = 0;
  for (const int j : near_) {
    const Candidate& o = cands_[j];
    if (n == kMaxNear) return -1;
    near[n] = PatternOf(o, N);
    beyond[n++] = StickerRho(o.t) + kEdgePx / o.t.b;
  }
  const double margin = 0.2 * c.ring_contrast;
  const double occluded = OccluderLevel(c.t.background, c.ring_contrast, result_.summary.noise_sigma);
  int ones = 0, zeros = 0;
  ForSectorPoints(aff, c.t.b, N, c.phase, k, [&](double x, double y) {
    if (!InFrame(im, x, y)) return true;
    bool under = false, on_dark = true;
    for (int i = 0; i < n; ++i) {
      double rho;
      const int level = near[i].At(x, y, &rho);
      if (rho >= beyond[i]) continue;
      under = true;
      on_dark = on_dark && level < 0;
    }
    const double v = Sample(im, x, y);
    if (v > c.ring_mid + margin) ones += !under || on_dark;
    else if (!under && v < c.ring_mid - margin && v > occluded) ++zeros;
    return !(ones && zeros);
  });
  if (ones && zeros) return -1;
  return ones >= kMinShown ? 1 : zeros >= kMinShown ? 0 : -1;
}

// Whether the part of sector k of c's ring outside o's sticker shows the bit read in its core
// (which o's sticker covers): then the bit is right whichever target is in front. Points well
// inside the sector (kEdgePx from its edges and beyond o's sticker) must show it at
// kMinConfirm points, and none the other level.
template <typename T>
bool Detector::Confirmed(const ImageView<T>& im, const Candidate& c, const Candidate& o, int k) const {
  constexpr int kMinConfirm = 4;
  const Affine aff(c.t), other(o.t);
  const double beyond = StickerRho(o.t) + kEdgePx / o.t.b;
  const double margin = 0.2 * c.ring_contrast;
  const double occluded = OccluderLevel(c.t.background, c.ring_contrast, result_.summary.noise_sigma);
  const bool bit = (c.word >> k) & 1;
  int confirm = 0;
  bool contradicted = false;
  ForSectorPoints(aff, c.t.b, options_.bits, c.phase, k, [&](double x, double y) {
    if (!InFrame(im, x, y) || other.Rho(x, y) < beyond) return true;
    const double v = Sample(im, x, y);
    contradicted = bit ? v < c.ring_mid - margin : v > c.ring_mid + margin;
    confirm += bit ? v > c.ring_mid + margin : (v < c.ring_mid - margin && v > occluded);
    return !contradicted;
  });
  return !contradicted && confirm >= kMinConfirm;
}

// Whether `o`, found to have a ring but not read, has one of its own: the ring test (Decode)
// also passes for a plain dot next to c's ring, on c's sectors. Its ring must show bright (c's
// mid + 20 % of c's contrast) at kMinShown samples of the three profiles outside c's ring. A
// plain dot raised over a ring at 3.3r, taken for a ring behind it, hid two 1 sectors (a wrong
// ID); one behind a ring, cut by its sticker, was taken to hide sectors it does not reach.
template <typename T>
bool Detector::RingSeenOutside(const ImageView<T>& im, const Candidate& o, const Candidate& c) const {
  constexpr int kMinShown = 4;
  const int NA = options_.bits * 8;
  const Affine ao(o.t), ac(c.t);
  const double outside_rho = kRingOuter + EdgeMargin(c.t.b), bright = c.ring_mid + 0.2 * c.ring_contrast;
  int shown = 0;
  for (int p = 0; p < 3; ++p)
    for (int j = 0; j < NA; ++j) {
      double x, y;
      ao.Map(kProfileRho[p], cos_[j], sin_[j], &x, &y);
      if (InFrame(im, x, y) && ac.Rho(x, y) >= outside_rho && Sample(im, x, y) > bright && ++shown == kMinShown) return true;
    }
  return false;
}

// Whether the image shows `front` (its ring read) in front of `back` where their stickers
// overlap. Front's pattern is known there (its dot, dark annulus and read sectors); well inside
// them (blur) the image must match it nowhere the other way by 20 % of the ring's contrast —
// else an occluder, a glint or back itself lies over front. Evidence that back is not in front,
// any of:
// - front's bright over back's dark (its annulus, a read 0 sector) is bright, at kMinShown
//   pixels and at 3 of 4 such pixels (a glint or a third object covers few);
// - kMinSplit radial segments across back's ring (ρ 2..3) hold both front's bright and front's
//   dark: were back in front, each would lie in one of its sectors, all bright or all dark,
//   whatever its code;
// - back's ring, whole, would not read as a valid code at any phase that fits its visible part.
// The last two only if back has a ring of its own (back_ringed: see RingSeenOutside).
template <typename T>
bool Detector::InFront(const ImageView<T>& im, const Candidate& front, const Candidate& back, bool back_ringed) const {
  constexpr int kMinShown = 4, kMinSplit = 8;
  const int N = options_.bits, NS = 8, NA = N * NS;
  const Pattern pat_f = PatternOf(front, N), pat_b = PatternOf(back, N);
  const Affine &af = pat_f.aff, &ab = pat_b.aff;
  const double back_outer = back_ringed ? kRingOuter : kPlainGround;
  const double ef = kRingOuter * front.t.a, eb = back_outer * back.t.a;
  const int x0 = std::max(0, static_cast<int>(std::ceil(std::max(front.t.x - ef, back.t.x - eb))));
  const int y0 = std::max(0, static_cast<int>(std::ceil(std::max(front.t.y - ef, back.t.y - eb))));
  const int x1 = std::min(im.width - 1, static_cast<int>(std::min(front.t.x + ef, back.t.x + eb)));
  const int y1 = std::min(im.height - 1, static_cast<int>(std::min(front.t.y + ef, back.t.y + eb)));
  const double thr_f = front.ring_mid, margin_f = 0.2 * front.ring_contrast;
  const double thr_b = back.read ? back.ring_mid : back.half_level;
  int shown = 0, hidden = 0;
  for (int y = y0; y <= y1; ++y)
    for (int x = x0; x <= x1; ++x) {
      if (ab.Rho(x, y) >= back_outer) continue;  // first: At's sector lookup costs an atan2
      const int pf = pat_f.At(x, y);
      if (pf == 0) continue;
      const int pb = pat_b.At(x, y);
      const double v = im.data[static_cast<std::ptrdiff_t>(y) * im.stride + x];
      if (pf > 0 ? v < thr_f - margin_f : v > thr_f + margin_f) return false;
      if (pb != -pf) continue;
      if (pf < 0 && v > thr_b) return false;
      if (pf > 0) ++(v > thr_f ? shown : hidden);
    }
  if (shown >= kMinShown && shown >= 3 * hidden) return true;
  if (!back_ringed) return false;
  const double m = EdgeMargin(back.t.b), step = 0.5 / back.t.b;
  // Darker than this is an occluder, not front's dark.
  const double occluded = OccluderLevel(front.t.background, front.ring_contrast, result_.summary.noise_sigma);
  int split = 0;
  for (int j = 0; j < NA && split < kMinSplit; ++j) {
    bool bright = false, dark = false;
    for (double rho = 2 + m; rho <= kRingOuter - m; rho += step) {
      double x, y;
      ab.Map(rho, cos_[j], sin_[j], &x, &y);
      if (!InFrame(im, x, y)) continue;
      const double v = Sample(im, x, y);
      bright = bright || v > thr_f + margin_f;
      dark = dark || (v < thr_f - margin_f && v > occluded && pat_f.At(x, y) < 0);
    }
    split += bright && dark;
  }
  if (split >= kMinSplit) return true;
  // Were back in front, its whole ring would show a valid code (a listed one, given the field's
  // codes): at its true phase every sector, 1 sample in from its edges, all bright or all dark.
  // Evidence that it is not: some phase fits back's ring outside front's sticker, and at every
  // such phase the samples inside front's sticker (front's pattern, checked above) break a sector
  // or make the word no valid code. A third thing on back's visible ring breaks every phase
  // outside too: no evidence.
  std::array<signed char, 3 * 8 * 20> level;  // +1 bright, −1 dark, 0 neither; ×2 inside front
  const double inside_rho = kRingOuter + EdgeMargin(front.t.b);
  for (int p = 0; p < 3; ++p)
    for (int j = 0; j < NA; ++j) {
      double x, y;
      ab.Map(kProfileRho[p], cos_[j], sin_[j], &x, &y);
      signed char l = 0;
      if (InFrame(im, x, y)) {
        const double v = Sample(im, x, y);
        l = v > thr_f + margin_f ? 1 : (v < thr_f - margin_f && v > occluded) ? -1 : 0;
      }
      level[p * NA + j] = static_cast<signed char>(af.Rho(x, y) < inside_rho ? 2 * l : l);
    }
  bool fits_outside = false;
  for (int o = 0; o < NS; ++o) {
    bool outside_ok = true, all_ok = true, known = true;
    std::uint32_t word = 0;
    for (int k = 0; k < N && outside_ok; ++k) {
      int seen_out = 0, seen_all = 0;  // bit 1: bright seen, bit 2: dark seen
      for (int p = 0; p < 3; ++p)
        for (int i = 1; i < NS - 1; ++i) {
          const int l = level[p * NA + Wrap(o + NS * k + i, NA)];
          const int bit = l > 0 ? 1 : l < 0 ? 2 : 0;
          seen_all |= bit;
          if (l == 1 || l == -1) seen_out |= bit;
        }
      outside_ok = seen_out != 3;
      all_ok = all_ok && seen_all != 3;
      known = known && seen_all != 0;
      if (seen_all == 1) word |= 1u << k;
    }
    if (!outside_ok) continue;
    if (all_ok && (!known || Listed(CodeFromWord(word, N)))) return false;
    fits_outside = true;
  }
  return fits_outside;
}

// Reads the ring of a measured dot and keeps it, unless it is a plain dot tapered like a ring
// sector (returns whether kept); a dot with a ring claims the components after `next` in
// comp_order_ (and the split parts from `split_next`) that lie in its ring zone.
template <typename T>
bool Detector::Accept(const ImageView<T>& image, Candidate* cand, std::size_t next, std::size_t split_next) {
  Decode(image, cand);
  if (!cand->t.coded && Tapered(image, cand->t, result_.summary.noise_sigma)) {
    ++result_.summary.rejected_shape;
    return false;
  }
  cands_.push_back(*cand);
  if (!cand->t.coded) return true;
  const Affine aff(cand->t);
  const double zone = RingZone(cand->t), reach = zone * cand->t.a;
  const auto claim = [&](Component& e) {
    const double ex = e.sum_x / e.area, ey = e.sum_y / e.area;
    if (e.suppressed || std::abs(ex - cand->t.x) > reach || std::abs(ey - cand->t.y) > reach) return;
    const double rho = aff.Rho(ex, ey);
    e.suppressed = rho > 1.2 && rho < zone;
  };
  for (std::size_t j = next; j < comp_order_.size(); ++j) claim(comps_[comp_order_[j]]);
  for (std::size_t j = split_next; j < split_comps_.size(); ++j) claim(split_comps_[j]);
  return true;
}

// Ring segments that were measured as dots are dropped once all components are: a dot from a
// deferred or split component comes after the compact segments around it, and a segment split
// from a component that wraps around the dot (arcs on both sides: its centroid is near the
// centre, so it is not claimed) comes after the dot. Short sectors (16–20 bits) pass as dots,
// and one amid the ring's other segments may even find "a ring" around it: a smaller coded one
// without ID inside the zone of a ring read is dropped too.
void Detector::DropRingSegments() {
  for (const Candidate& c : cands_) {
    if (!c.t.coded) continue;
    const Affine aff(c.t);
    const double zone = RingZone(c.t), reach = zone * c.t.a;
    for (Candidate& o : cands_) {
      if (&o == &c || (o.t.coded && (c.t.id < 0 || o.t.id >= 0 || o.t.a >= c.t.a))) continue;
      if (std::abs(o.t.x - c.t.x) > reach || std::abs(o.t.y - c.t.y) > reach) continue;
      const double rho = aff.Rho(o.t.x, o.t.y);
      o.segment = o.segment || (rho > 1.2 && rho < zone);
    }
  }
  const auto kept = std::remove_if(cands_.begin(), cands_.end(), [](const Candidate& o) { return o.segment; });
  result_.summary.ring_segments += static_cast<int>(cands_.end() - kept);
  cands_.erase(kept, cands_.end());
}

template <typename T>
void Detector::Split(const ImageView<T>& image, const Component& c, std::size_t next) {
  const int wx0 = c.x0 - 1, wy0 = c.y0 - 1, ww = c.x1 - c.x0 + 3, wh = c.y1 - c.y0 + 3;
  split_mask_.assign(blob_mask_.begin(), blob_mask_.end());
  split_comps_.clear();
  const double min_area = kPi * options_.min_radius_px * options_.min_radius_px;
  for (int start = 0; start < ww * wh; ++start) {
    if (split_mask_[start] != 2) continue;
    pixels_.clear();
    stack_.clear();
    stack_.push_back(start);
    split_mask_[start] = 3;
    while (!stack_.empty()) {
      const int p = stack_.back();
      stack_.pop_back();
      pixels_.push_back(p);
      // The window has a 1-pixel margin around the component: neighbours are inside it.
      for (const int q : {p - ww - 1, p - ww, p - ww + 1, p - 1, p + 1, p + ww - 1, p + ww, p + ww + 1})
        if (split_mask_[q] == 2) split_mask_[q] = 3, stack_.push_back(q);
    }
    if (pixels_.size() < min_area) continue;
    std::sort(pixels_.begin(), pixels_.end());
    Component part{ww, -1, wh, -1, 0, 0, 0, static_cast<int>(order_.size()), 0, false, false};
    for (std::size_t k = 0; k < pixels_.size();) {
      const int y = pixels_[k] / ww, x0 = pixels_[k] % ww;
      std::size_t e = k + 1;
      while (e < pixels_.size() && pixels_[e] == pixels_[e - 1] + 1 && pixels_[e] / ww == y) ++e;
      const int x1 = x0 + static_cast<int>(e - k) - 1, len = x1 - x0 + 1;
      runs_.push_back({wy0 + y, wx0 + x0, wx0 + x1});
      order_.push_back(static_cast<int>(runs_.size()) - 1);
      ++part.run_count;
      part.x0 = std::min(part.x0, wx0 + x0), part.x1 = std::max(part.x1, wx0 + x1);
      part.y0 = std::min(part.y0, wy0 + y), part.y1 = std::max(part.y1, wy0 + y);
      part.area += len;
      part.sum_x += 0.5 * (2 * (wx0 + x0) + len - 1) * len;
      part.sum_y += static_cast<double>(wy0 + y) * len;
      k = e;
    }
    split_comps_.push_back(part);
  }
  if (split_comps_.size() < 2) return;
  std::sort(split_comps_.begin(), split_comps_.end(), [](const Component& p, const Component& q) { return p.area > q.area; });
  const std::size_t first = cands_.size();
  int misshapen = 0;  // parts that are no ellipse, or tapered like a ring sector
  for (std::size_t k = 0; k < split_comps_.size(); ++k) {
    if (split_comps_[k].suppressed) continue;
    Candidate cand;
    if (Measure(image, split_comps_[k], &cand)) misshapen += !Accept(image, &cand, next, k + 1);
    else misshapen += shape_rejected_;
  }
  // A plain dot joined above threshold to another plain dot or to something misshapen: the
  // grounds of plain targets keep their dots apart from all but what lies over them, whereas
  // adjacent sectors of a 16-20-bit ring whose dot is not measured split like this, and so do a
  // dot cut by a lit occluder and the pieces of its ring.
  const auto plain = [](const Candidate& o) { return !o.t.coded; };
  if (std::count_if(cands_.begin() + first, cands_.end(), plain) + misshapen >= 2)
    for (auto o = cands_.begin() + first; o != cands_.end(); ++o) o->segment = o->segment || plain(*o);
}

// Background per grid cell: the median of a sparse sample (targets cover a small part of a cell),
// placed within its integer bin, then a 3x3 median over cells so that a cell filled by one large
// target still gets the background around it. Noise σ: the smaller of two medians over cells, of
// the levels' 1.4826·MAD and of 1.4826·median |h| / 2, h = p(x,y) − p(x+1,y) − p(x,y+1) +
// p(x+1,y+1) at the same samples (σ_h = 2σ for white noise), in at most 256 cells spread over the
// frame: their median needs no more, and h's second row costs memory traffic. Each errs high in its
// own way: the MAD counts what covers a cell (a ring and an occluder over half of a one-cell frame
// made σ up to 13 times the noise, and every test in units of σ as much weaker); h cancels flat
// areas and slopes but not edges, and its integer median steps by 0.74 DN. The floor, 0.4 DN:
// rounding alone is 0.29 DN and a dim 8-bit frame's MAD is 0; with 0.5 DN occluders 2 DN under the
// ground of a frame exposed at a fifth were not seen (docs/detection.md). Samples are integers, so
// the medians are found bit by bit (SelectKey), without quickselect's branches.
template <typename T>
void Detector::Background(const ImageView<T>& im) {
  const int cell = options_.cell_px;
  const int step = std::max(1, cell / 8);
  grid_w_ = (im.width + cell - 1) / cell;
  grid_h_ = (im.height + cell - 1) / cell;
  grid_bg_.resize(grid_w_ * grid_h_);
  noise_.resize(grid_w_ * grid_h_);
  cell_samples_.resize((cell / step + 1) * (cell / step + 1));
  int diff_step = 1;  // h in every diff_step-th cell in x and y, at most 256 cells
  while (((grid_w_ + diff_step - 1) / diff_step) * ((grid_h_ + diff_step - 1) / diff_step) > 256) ++diff_step;
  noise_diff_.clear();
  // Samples in the pixels' width: 8-bit keys are counted 16 at a time (n <= 15² < 256 per cell).
  T* v = reinterpret_cast<T*>(cell_samples_.data());
  for (int gy = 0; gy < grid_h_; ++gy) {
    for (int gx = 0; gx < grid_w_; ++gx) {
      int n = 0;
      const int y1 = std::min(im.height, (gy + 1) * cell), x1 = std::min(im.width, (gx + 1) * cell);
      for (int y = gy * cell + step / 2; y < y1; y += step)
        for (int x = gx * cell + step / 2; x < x1; x += step) v[n++] = im(x, y);
      if (n == 0) v[n++] = im(std::min(gx * cell, im.width - 1), std::min(gy * cell, im.height - 1));
      const int med = SelectKey(v, n, MedianRank(n));
      // The median within its bin of width q, the samples' step, taken as spread evenly over it: an
      // integer median is up to q/2 off, a whole σ in a dim frame (ground 2.4 DN, median 2).
      int below = 0, at = 0, step_bits = 0;
      for (int k = 0; k < n; ++k) below += v[k] < med, at += v[k] == med, step_bits |= v[k] ^ med;
      const int q = step_bits ? step_bits & -step_bits : 1;
      grid_bg_[gy * grid_w_ + gx] = med + q * ((0.5f * n - below) / at - 0.5f);
      for (int k = 0; k < n; ++k) v[k] = static_cast<T>(std::abs(v[k] - med));
      noise_[gy * grid_w_ + gx] = 1.4826f * SelectKey(v, n, MedianRank(n));
      if (gx % diff_step || gy % diff_step) continue;
      // |h| beyond T's range is clamped: only their median is wanted.
      n = 0;
      const int x_end = std::min(x1, im.width - 1);
      for (int y = gy * cell + step / 2; y < y1; y += step) {
        const T* r0 = im.data + std::min(y, im.height - 2) * im.stride;
        const T* r1 = r0 + im.stride;
        for (int x = gx * cell + step / 2; x < x_end; x += step)
          v[n++] = static_cast<T>(
              std::min<int>(std::abs(r0[x] - r0[x + 1] - r1[x] + r1[x + 1]), std::numeric_limits<T>::max()));
      }
      if (n) noise_diff_.push_back(0.7413f * SelectKey(v, n, MedianRank(n)));
    }
  }
  grid_cell_.assign(grid_bg_.begin(), grid_bg_.end());
  for (int gy = 0; gy < grid_h_; ++gy) {
    for (int gx = 0; gx < grid_w_; ++gx) {
      float g[9];
      int n = 0;
      for (int j = std::max(0, gy - 1); j <= std::min(grid_h_ - 1, gy + 1); ++j)
        for (int i = std::max(0, gx - 1); i <= std::min(grid_w_ - 1, gx + 1); ++i) g[n++] = grid_cell_[j * grid_w_ + i];
      if (n == 9) {
        grid_bg_[gy * grid_w_ + gx] = Median9(g);
      } else {  // the frame's border cells
        std::nth_element(g, g + MedianRank(n), g + n);
        grid_bg_[gy * grid_w_ + gx] = g[MedianRank(n)];
      }
    }
  }
  grid_cell_.assign(grid_bg_.begin(), grid_bg_.end());
  result_.summary.background_median = Percentile(grid_cell_.data(), grid_cell_.data() + grid_cell_.size(), 0.5);
  const float levels = Percentile(noise_.data(), noise_.data() + noise_.size(), 0.5);
  const float diffs =
      noise_diff_.empty() ? levels : Percentile(noise_diff_.data(), noise_diff_.data() + noise_diff_.size(), 0.5);
  result_.summary.noise_sigma = std::max(0.4f, std::min(levels, diffs));
}

// Threshold, run-length encoding and union-find in one pass over the rows. The threshold
// row is re-interpolated every 16 rows (the grid varies over tens of rows). A block of 64
// pixels all at most the block's lowest threshold is skipped at once; others are compared
// into a bit mask (SSE2, baseline on x86-64) and runs read off its bit transitions.
template <typename T>
void Detector::Segment(const ImageView<T>& im) {
  const int W = im.width, H = im.height, cell = options_.cell_px;
  const double offset = std::max(options_.threshold_sigma * result_.summary.noise_sigma, options_.min_contrast);
  const double maxval = std::numeric_limits<T>::max();
  thr_row_f_.resize(grid_w_);
  runs_.clear();
  parent_.clear();
  int prev_begin = 0, prev_end = 0;
  std::vector<T>& thr_row = ThresholdRow<T>();
  thr_row.resize(W);
  for (int y = 0; y < H; ++y) {
    if (y % 16 == 0) {
      const double v = std::clamp((y + 8.0) / cell - 0.5, 0.0, grid_h_ - 1.0);
      const int j = std::min(static_cast<int>(v), std::max(0, grid_h_ - 2));
      const int j1 = std::min(j + 1, grid_h_ - 1);
      const float fv = static_cast<float>(v - j);
      for (int i = 0; i < grid_w_; ++i)
        thr_row_f_[i] = grid_bg_[j * grid_w_ + i] * (1 - fv) + grid_bg_[j1 * grid_w_ + i] * fv + static_cast<float>(offset);
      // Piecewise linear between cell centres x_i = (i + ½)·cell − ½, constant beyond the ends.
      // Only the pieces' parameters now; a block's thresholds are computed when a row needs them.
      ramps_.clear();
      const float half = 0.5f * cell - 0.5f;
      const int first = std::min(W, static_cast<int>(std::ceil(half)));
      ramps_.push_back({0, first, thr_row_f_[0], 0, 0});
      int x = first;
      for (int i = 0; i + 1 < grid_w_ && x < W; ++i) {
        const float xi = i * cell + half;
        const int xe = std::min(W, static_cast<int>(std::ceil(xi + cell)));
        ramps_.push_back({x, xe, thr_row_f_[i], (thr_row_f_[i + 1] - thr_row_f_[i]) / cell, xi});
        x = xe;
      }
      ramps_.push_back({x, W, thr_row_f_[grid_w_ - 1], 0, 0});
      // Each piece is monotonic, so a block's lowest threshold is at the ends of its pieces; one
      // less, against rounding.
      block_min_.resize((W + 63) / 64);
      block_ready_.assign(block_min_.size(), 0);
      std::size_t r = 0;
      for (int b = 0; b * 64 < W; ++b) {
        const int xa = b * 64, xb = std::min(W, xa + 64);
        while (ramps_[r].xb <= xa) ++r;
        int lowest = std::numeric_limits<int>::max();
        for (std::size_t q = r; q < ramps_.size() && ramps_[q].xa < xb; ++q) {
          if (ramps_[q].xa >= ramps_[q].xb) continue;
          for (const int e : {std::max(xa, ramps_[q].xa), std::min(xb, ramps_[q].xb) - 1})
            lowest = std::min(lowest, ThresholdAt<T>(ramps_[q], e, static_cast<float>(maxval)));
        }
        block_min_[b] = static_cast<std::uint16_t>(std::max(0, lowest - 1));
      }
    }
    // The thresholds of block b, computed once per band.
    const auto block_thresholds = [&](int b) {
      if (block_ready_[b]) return;
      const int xa = b * 64, xb = std::min(W, xa + 64);
      for (const RampPiece& q : ramps_)
        if (q.xa < xb && q.xb > xa) Ramp(thr_row.data(), std::max(xa, q.xa), std::min(xb, q.xb), q, static_cast<float>(maxval));
      block_ready_[b] = 1;
    };
    const T* row = im.data + y * im.stride;
    const T* thr = thr_row.data();
    const int cur_begin = static_cast<int>(runs_.size());
    // Which blocks have a pixel above their lowest threshold is found 64 blocks at a time without
    // branches (a branch per block mispredicted at each target); only those blocks are compared
    // pixel by pixel. A run open at a block's end stops there if the next block is dark.
    int run_x0 = -1, run_end = 0;  // a run from run_x0 still open at run_end, a block's end
    const auto close_run = [&](int x1) {
      runs_.push_back({y, run_x0, x1});
      parent_.push_back(static_cast<int>(parent_.size()));
      run_x0 = -1;
    };
    const int n_blocks = (W + 63) / 64, n_full = W / 64;
    for (int b0 = 0; b0 < n_blocks; b0 += 64) {
      const int nb = std::min(64, n_blocks - b0), full = std::min(nb, n_full - b0);
      std::uint64_t live = full < nb ? std::uint64_t{1} << full : 0;  // a last, partial block
      for (int i = 0; i < full; ++i)
        live |= std::uint64_t{!AllAtMost<64>(row + 64 * (b0 + i), block_min_[b0 + i])} << i;
      for (; live; live &= live - 1) {
        const int x = 64 * (b0 + __builtin_ctzll(live));
        if (run_x0 >= 0 && x != run_end) close_run(run_end - 1);
        block_thresholds(x / 64);
        std::uint64_t m = AboveMask(row + x, thr + x, std::min(64, W - x));
        // Runs are the 1-stretches of m; one open at bit 0 continues the previous block's.
        for (;;) {
          if (run_x0 < 0) {
            if (m == 0) break;
            const int s = __builtin_ctzll(m);
            run_x0 = x + s;
            m |= (std::uint64_t{1} << s) - 1;  // fill below s: the run's end is the first 0 of m
          }
          if (m == ~std::uint64_t{0}) break;  // runs on into the next block
          const int e = __builtin_ctzll(~m);
          close_run(x + e - 1);
          m &= ~std::uint64_t{0} << e;
        }
        run_end = x + 64;
      }
    }
    if (run_x0 >= 0) close_run(run_end - 1);
    const int cur_end = static_cast<int>(runs_.size());
    // 8-connected: runs touch if their x ranges overlap after growing one of them by 1.
    int p = prev_begin;
    for (int r = cur_begin; r < cur_end; ++r) {
      while (p < prev_end && runs_[p].x1 < runs_[r].x0 - 1) ++p;
      for (int q = p; q < prev_end && runs_[q].x0 <= runs_[r].x1 + 1; ++q) {
        const int a = Find(r), b = Find(q);
        if (a != b) parent_[std::max(a, b)] = std::min(a, b);
      }
    }
    prev_begin = cur_begin;
    prev_end = cur_end;
  }

  // Components, with their runs grouped (counting sort by label).
  const int n_runs = static_cast<int>(runs_.size());
  label_.assign(n_runs, -1);
  comps_.clear();
  for (int i = 0; i < n_runs; ++i) {
    const int root = Find(i);
    if (label_[root] < 0) {
      label_[root] = static_cast<int>(comps_.size());
      comps_.push_back({runs_[i].x0, runs_[i].x1, runs_[i].y, runs_[i].y, 0, 0, 0, 0, 0, false, false});
    }
    const int l = label_[root];
    label_[i] = l;
    Component& c = comps_[l];
    const Run& r = runs_[i];
    c.x0 = std::min(c.x0, r.x0);
    c.x1 = std::max(c.x1, r.x1);
    c.y1 = r.y;
    const int len = r.x1 - r.x0 + 1;
    c.area += len;
    c.sum_x += 0.5 * (r.x0 + r.x1) * len;
    c.sum_y += static_cast<double>(r.y) * len;
    // Σ x² over x0..x1 = S(x1) − S(x0 − 1), S(n) = n(n + 1)(2n + 1)/6.
    const auto s2 = [](double n) { return n * (n + 1) * (2 * n + 1) / 6; };
    c.sum_xx += s2(r.x1) - s2(r.x0 - 1);
    c.sum_xy += static_cast<double>(r.y) * 0.5 * (r.x0 + r.x1) * len;
    c.sum_yy += static_cast<double>(r.y) * r.y * len;
    ++c.run_count;
    c.edge = c.edge || r.x0 == 0 || r.x1 == W - 1 || r.y == 0 || r.y == H - 1;
  }
  int offset_runs = 0;
  for (Component& c : comps_) {
    // A filled ellipse has area = 4π·sqrt(det Σ) (Σ its second moments, plus 1/12 for pixels);
    // ring arcs, a dot merged with its ring or a glint have far less.
    const double n = static_cast<double>(c.area), mx = c.sum_x / n, my = c.sum_y / n;
    const double vxx = c.sum_xx / n - mx * mx + 1.0 / 12, vyy = c.sum_yy / n - my * my + 1.0 / 12;
    const double vxy = c.sum_xy / n - mx * my;
    c.deferred = n < kMinMomentFill * 4 * kPi * std::sqrt(std::max(0.0, vxx * vyy - vxy * vxy));
    c.run_begin = offset_runs;
    offset_runs += c.run_count;
    c.run_count = 0;
  }
  order_.resize(n_runs);
  for (int i = 0; i < n_runs; ++i) {
    Component& c = comps_[label_[i]];
    order_[c.run_begin + c.run_count++] = i;
  }
  result_.summary.components = static_cast<int>(comps_.size());
}

// A black sticker on a lighter part is darker than the surface around it, which the background
// grid measures; against that background every sticker would pass for an occluder beside its dot
// (NextToOccluder) and over its 0 sectors (Decode), and no target would be found. A component's
// surround is sampled on a circle of 1.4 times its radius at threshold (16 pixels: inside a plain
// target's sticker, which reaches 2r, and in a coded one's annulus): the mean of the middle 8,
// if the circle is dark all round (its 13th within 3σ of that; not for ring sectors, whose
// circles cross their neighbours).
template <typename T>
double Detector::Surround(const ImageView<T>& im, const Component& c) const {
  static_assert(kAround == 32, "the circle takes every other of AroundUnit's directions");
  const auto& u = AroundUnit();
  const double n = static_cast<double>(c.area), cx = c.sum_x / n, cy = c.sum_y / n, rho = 1.4 * std::sqrt(n / kPi);
  if (cx - rho < 0 || cy - rho < 0 || cx + rho > im.width - 1 || cy + rho > im.height - 1)
    return std::numeric_limits<double>::quiet_NaN();
  float v[16];
  for (int k = 0; k < 16; ++k)
    v[k] = im(static_cast<int>(std::lround(cx + rho * u[2 * k])), static_cast<int>(std::lround(cy + rho * u[kAround + 2 * k])));
  std::nth_element(v, v + 4, v + 16);
  std::nth_element(v + 5, v + 12, v + 16);  // v[4..11]: the middle 8
  double sum = 0;
  for (int k = 4; k < 12; ++k) sum += v[k];
  const double middle = sum / 8;
  return v[12] - middle > 3 * result_.summary.noise_sigma ? std::numeric_limits<double>::quiet_NaN() : middle;
}

// The stickers' ground. The surrounds of about 64 compact components (every k-th: each circle's
// pixels are out of the cache) are compared with the background there; where a third of them, 5
// or more, lie 1.5σ under it, the stickers are darker than the part, and their ground is the
// median of those (glints and cable ties lie on the part, and ring sectors have no surround). On
// a uniform ground a surround (a mean of 8 pixels) is 1.5σ under the background once in about
// 4000. Each target's background is then its own surround, kept within 3σ of that ground (an
// occluder over part of its circle, a neighbour's ring across it) and not above the background
// (Measure).
template <typename T>
void Detector::StickerGround(const ImageView<T>& im) {
  DetectionSummary& s = result_.summary;
  sticker_ground_ = std::numeric_limits<double>::quiet_NaN();
  s.sticker_ground_dn = sticker_ground_;
  surrounds_.clear();
  int n_surrounds = 0;
  const std::size_t stride = std::max<std::size_t>(1, comps_.size() / 64);
  for (std::size_t i = 0; i < comps_.size(); i += stride) {
    const Component& c = comps_[i];
    if (c.deferred || c.edge || OutOfSize(c)) continue;
    const double v = Surround(im, c);
    if (std::isnan(v)) continue;
    ++n_surrounds;
    if (v < BackgroundAt(c.sum_x / c.area, c.sum_y / c.area) - 1.5 * s.noise_sigma) surrounds_.push_back(static_cast<float>(v));
  }
  const int n_dark = static_cast<int>(surrounds_.size());
  if (n_dark < 5 || 3 * n_dark < n_surrounds) return;
  sticker_ground_ = s.sticker_ground_dn = Percentile(surrounds_.data(), surrounds_.data() + n_dark, 0.5);
}

// Shape of one component: the half-maximum level between its local background and its peak,
// sub-pixel edge points where that level is crossed between 4-neighbours, and a least-squares
// conic through them. Rejects what is not a clean ellipse.
template <typename T>
bool Detector::Measure(const ImageView<T>& im, const Component& c, Candidate* out) {
  DetectionSummary& s = result_.summary;
  shape_rejected_ = false;
  const int wx0 = c.x0 - 1, wy0 = c.y0 - 1;
  const int ww = c.x1 - c.x0 + 3, wh = c.y1 - c.y0 + 3;
  blob_mask_.assign(static_cast<std::size_t>(ww) * wh, 0);
  int peak_dn = 0;  // integer max over the runs: vectorises
  for (int k = 0; k < c.run_count; ++k) {
    const Run& r = runs_[order_[c.run_begin + k]];
    const T* row = im.data + r.y * im.stride;
    for (int x = r.x0; x <= r.x1; ++x) peak_dn = std::max(peak_dn, static_cast<int>(row[x]));
  }
  const double peak = peak_dn;
  double bg = BackgroundAt(0.5 * (c.x0 + c.x1), 0.5 * (c.y0 + c.y1));
  if (!std::isnan(sticker_ground_)) {  // stickers darker than the part (StickerGround)
    const double own = Surround(im, c), tol = 3 * s.noise_sigma;
    bg = std::min(bg, std::isnan(own) ? sticker_ground_ : std::clamp(own, sticker_ground_ - tol, sticker_ground_ + tol));
  }
  const double half = bg + 0.5 * (peak - bg);
  // Half-maximum set (mask value 2) and its moments; a pixel is >= half iff it is >= ceil(half).
  const int half_px = static_cast<int>(std::ceil(half));
  std::int64_t n_px = 0, sx_px = 0, sy_px = 0;
  for (int k = 0; k < c.run_count; ++k) {  // over the component's runs, not its bounding box
    const Run& r = runs_[order_[c.run_begin + k]];
    const T* row = im.data + r.y * im.stride;
    std::uint8_t* m = blob_mask_.data() + (r.y - wy0) * ww - wx0;
    for (int x = r.x0; x <= r.x1; ++x)
      if (row[x] >= half_px) {
        m[x] = 2;
        ++n_px;
        sx_px += x - wx0;
        sy_px += r.y - wy0;
      }
  }
  const double n = static_cast<double>(n_px), sx = static_cast<double>(sx_px), sy = static_cast<double>(sy_px);
  const double r_min = options_.min_radius_px;
  if (n < kPi * r_min * r_min) {
    ++s.rejected_size;
    return false;
  }
  const double mx = sx / n, my = sy / n, scale = std::sqrt(n / kPi);
  // Sub-pixel edge points, centred on the centroid and scaled by the equivalent radius.
  edge_x_.clear();
  edge_y_.clear();
  static const int kDx[4] = {1, -1, 0, 0}, kDy[4] = {0, 0, 1, -1};
  for (int k = 0; k < c.run_count; ++k) {
    const Run& r = runs_[order_[c.run_begin + k]];
    const int y = r.y - wy0;
    for (int x = r.x0 - wx0; x <= r.x1 - wx0; ++x) {
      if (blob_mask_[y * ww + x] != 2) continue;
      const double ip = im(wx0 + x, wy0 + y);
      for (int d = 0; d < 4; ++d) {
        const int qx = x + kDx[d], qy = y + kDy[d];
        if (blob_mask_[qy * ww + qx] == 2) continue;
        const double iq = im(wx0 + qx, wy0 + qy);
        const double t = ip > iq ? std::clamp((ip - half) / (ip - iq), 0.0, 1.0) : 0.5;
        edge_x_.push_back((x + t * kDx[d] - mx) / scale);
        edge_y_.push_back((y + t * kDy[d] - my) / scale);
      }
    }
  }
  const int ne = static_cast<int>(edge_x_.size());
  if (ne < 8) {
    ++s.rejected_shape;
    return false;
  }
  // Conic A x² + B xy + C y² + D x + E y = 1 (least squares; coordinates are O(1)).
  // The normal equations of rows (x², xy, y², x, y) hold 14 distinct moments; summed as scalars
  // (a generic rank update per point cost 10x more).
  double m40 = 0, m31 = 0, m22 = 0, m13 = 0, m04 = 0, m30 = 0, m21 = 0, m12 = 0, m03 = 0;
  double m20 = 0, m11 = 0, m02 = 0, m10 = 0, m01 = 0;
  for (int k = 0; k < ne; ++k) {
    const double x = edge_x_[k], y = edge_y_[k], xx = x * x, xy = x * y, yy = y * y;
    m40 += xx * xx, m31 += xx * xy, m22 += xx * yy, m13 += xy * yy, m04 += yy * yy;
    m30 += xx * x, m21 += xx * y, m12 += x * yy, m03 += yy * y;
    m20 += xx, m11 += xy, m02 += yy, m10 += x, m01 += y;
  }
  Eigen::Matrix<double, 5, 5> N;
  N << m40, m31, m22, m30, m21,
       m31, m22, m13, m21, m12,
       m22, m13, m04, m12, m03,
       m30, m21, m12, m20, m11,
       m21, m12, m03, m11, m02;
  const Eigen::Matrix<double, 5, 1> rhs(m20, m11, m02, m10, m01);
  const Eigen::Matrix<double, 5, 1> q = N.ldlt().solve(rhs);
  const double A = q[0], B = q[1], C = q[2], D = q[3], E = q[4];
  const double disc = 4 * A * C - B * B;
  if (!(disc > 1e-12) || !std::isfinite(disc)) {
    ++s.rejected_shape;
    return false;
  }
  // Centre: gradient zero. Then (p−c)ᵀ M (p−c) = 1 + cᵀ M c with M = [[A, B/2], [B/2, C]].
  const double ex = (B * E - 2 * C * D) / disc, ey = (B * D - 2 * A * E) / disc;
  const double k = 1 + A * ex * ex + B * ex * ey + C * ey * ey;
  if (!(k > 0)) {
    ++s.rejected_shape;
    return false;
  }
  const double tr = A + C, dif = std::sqrt((A - C) * (A - C) + B * B);
  const double l_small = 0.5 * (tr - dif), l_big = 0.5 * (tr + dif);
  if (!(l_small > 0)) {
    ++s.rejected_shape;
    return false;
  }
  const double a = scale * std::sqrt(k / l_small), b = scale * std::sqrt(k / l_big);
  // Major axis: eigenvector of M for the small eigenvalue.
  double angle = 0.5 * std::atan2(B, A - C) + 0.5 * kPi;
  if (angle > 0.5 * kPi) angle -= kPi;
  const double r_eq = std::sqrt(a * b);
  // Distance of edge points from the conic, approximately (ρ − 1)·r in px.
  double ss = 0;
  for (int i = 0; i < ne; ++i) {
    const double x = edge_x_[i] - ex, y = edge_y_[i] - ey;
    const double rho = std::sqrt(std::max(0.0, (A * x * x + B * x * y + C * y * y) / k));
    ss += (rho - 1) * (rho - 1);
  }
  const double edge_rms_px = std::sqrt(ss / ne) * r_eq;
  const double limit = std::max(options_.edge_rms_floor_px, options_.max_edge_rms * r_eq);
  const double fill = n / (kPi * a * b);
  if (b < r_min || r_eq > options_.max_radius_px) {
    ++s.rejected_size;
    return false;
  }
  if (edge_rms_px > limit || a > options_.max_axis_ratio * b || fill < 0.8 || fill > 1.25) {
    ++s.rejected_shape;
    shape_rejected_ = true;
    return false;
  }
  Target& t = out->t;
  t = Target();
  t.x = wx0 + mx + scale * ex;
  t.y = wy0 + my + scale * ey;
  t.a = a;
  t.b = b;
  t.angle_rad = angle;
  t.area = n;
  t.peak = peak;
  t.background = bg;
  t.quality = std::clamp(1.0 - edge_rms_px / limit, 0.0, 1.0);
  // Shape tests that need the ellipse: an occluder next to the blob; and, when the edge is
  // ragged (quality < 0.5: no rendered or sample target, ≥ 0.79 at the 1st percentile), a skirt
  // that is not point-symmetric.
  if ((options_.occluder_gap_px > 0 && NextToOccluder(im, t, options_.occluder_gap_px, s.noise_sigma)) ||
      (t.quality < 0.5 && SkirtAsymmetric(im, t, s.noise_sigma))) {
    ++s.rejected_context;
    return false;
  }
  out->half_level = half;
  out->phase = 0;
  out->word = 0;
  out->ring_contrast = 0;
  out->ring_mid = 0;
  return true;
}

// Reads the code ring in the dot's normalised frame. Three concentric profiles (2.25r, 2.5r,
// 2.75r) of 8 samples per sector; the sector phase is the one whose sector cores are furthest
// from the mid level. A bit is accepted only if the 4 core samples of all three profiles are
// on its side of mid (the middle two by a margin), no sample of the annulus (1.5r) or of the
// ring is darker than the background (an occluder), the annulus is dark all round and, in front
// of the 0 sectors and on them, as dark as the ground (LitOverZeros: a grey occluder). The
// dark level is the median of the annulus and the outside (3.45r), the ground their lower
// quartile; the outside itself may hold parts of a neighbour's ring (targets on the samples are
// that close) or an occluder next to the target, so it is not tested.
// With neighbours (`near`, indices into cands_), the samples inside their stickers (1.5 px of
// blur added) are left out: outside them the image shows this ring whichever is in front, or
// with both patterns drawn over each other. A sector with under kMinShown of its 12 core
// samples left, or none at 2.5r, is unknown (cand->unknown): DropDoubtfulCodes completes it.
// Without neighbours nothing is left out.
template <typename T>
void Detector::Decode(const ImageView<T>& im, Candidate* cand, const int* near, int n_near) {
  constexpr int kMinShown = 4;
  Target& t = cand->t;
  const int N = options_.bits, NS = 8, NA = N * NS;
  ring_.resize((kProfiles + 1) * NA);  // and one by the ring's inner edge (below)
  const Affine aff(t);
  // Nothing bright in the annulus, up to 1.5 px inside the ring: a plain target raised over the
  // ring, its dot in the ring's band, reads as a 1 sector (a wrong ID in 3000 fresh frames).
  const double rho_in = std::max(kProfileRho[3], 2.0 - 1.5 / t.b);
  const std::uint8_t* mask = nullptr;  // per sample of ring_: left out
  if (n_near > 0) {
    ring_mask_.assign((kProfiles + 1) * NA, 0);
    bool any = false;
    for (int i = 0; i < n_near; ++i) {
      const Target& o = cands_[near[i]].t;
      const Affine other(o);
      const double ext = StickerRho(o) + 1.5 / o.b;
      for (int p = 0; p <= kProfiles; ++p)
        for (int j = 0; j < NA; ++j) {
          double x, y;
          aff.Map(p < kProfiles ? kProfileRho[p] : rho_in, cos_[j], sin_[j], &x, &y);
          const bool covered = other.Rho2(x, y) < ext * ext;
          ring_mask_[p * NA + j] |= covered;
          any = any || covered;
        }
    }
    if (!any) return;
    mask = ring_mask_.data();
  }
  const auto shown = [&](int p, int j) { return !mask || !mask[p * NA + j]; };
  // The whole code ring (to 3r) must be in the frame to be read; samples further out may not be.
  const auto within = [&](double rho) {
    const double ex = rho * std::hypot(aff.m00, aff.m01), ey = rho * std::hypot(aff.m10, aff.m11);
    return t.x - ex >= 0 && t.y - ey >= 0 && t.x + ex <= im.width - 1 && t.y + ey <= im.height - 1;
  };
  const bool inside = within(3.0);
  // Ring present: the brightest tenth of the 2.5r profile is well above background, relative
  // to the dot's own brightness (same retro-reflective material).
  float* prof = ring_.data() + NA;
  samples_.resize(std::max<std::size_t>(samples_.size(), NA * 4));  // the annulus and the outside, twice
  int m = 0;
  float brightest = -std::numeric_limits<float>::infinity();
  for (int j = 0; j < NA; j += 4) {  // NA = 8N; points outside the frame are sampled at (0, 0) and dropped
    double x[4], y[4];
    bool ok[4];
    for (int k = 0; k < 4; ++k) {
      aff.Map(kProfileRho[1], cos_[j + k], sin_[j + k], &x[k], &y[k]);
      ok[k] = inside || InFrame(im, x[k], y[k]);
      if (!ok[k]) x[k] = y[k] = 0;
    }
    float v[4];
    Sample4(im, x, y, v);
    for (int k = 0; k < 4; ++k) {
      prof[j + k] = v[k];
      if (ok[k] && shown(1, j + k)) brightest = std::max(brightest, samples_[m++] = v[k]);
    }
  }
  if (m < NA / 4) return;
  const double dot = t.peak - t.background;
  // No ring if even the brightest sample is too dark (most plain dots): no percentile needed.
  if (!(dot > 0) || brightest - t.background < options_.min_ring_contrast * dot) return;
  const double ring_hi = Percentile(samples_.data(), samples_.data() + m, 0.9);
  if (ring_hi - t.background < options_.min_ring_contrast * dot) return;
  t.coded = true;
  DetectionSummary& s = result_.summary;
  if (!options_.decode || !inside || t.b < options_.min_decode_radius_px) return;
  const bool outside_in = within(kProfileRho[4]);
  static const int kRest[4] = {0, 2, 3, 4};
  for (int j = 0; j < NA; ++j) {
    double x[4], y[4];
    for (int k = 0; k < 4; ++k) aff.Map(kProfileRho[kRest[k]], cos_[j], sin_[j], &x[k], &y[k]);
    const bool out_ok = outside_in || InFrame(im, x[3], y[3]);  // the outside may leave the frame
    if (!out_ok) x[3] = y[3] = 0;
    float v[4];
    Sample4(im, x, y, v);
    for (int k = 0; k < 4; ++k) ring_[kRest[k] * NA + j] = v[k];
    if (!out_ok) ring_[4 * NA + j] = std::numeric_limits<float>::quiet_NaN();
  }
  m = 0;
  for (int j = 0; j < 2 * NA; ++j)  // the annulus and the outside
    if (!std::isnan(ring_[3 * NA + j]) && shown(3, j)) samples_[m++] = ring_[3 * NA + j];
  if (m < NA / 4) return;
  float* const copy = samples_.data() + m;  // Percentile overwrites its range
  std::copy(samples_.data(), copy, copy);
  const double dark = Percentile(samples_.data(), copy, 0.5);
  // The sticker's ground for LitOverZeros: the median is above it where the blur of the dot and
  // the ring reaches the annulus and the outside (a synthetic ring of b = 3.9 px and contrast
  // 186: median 18.1, lower quartile 15.6, background 12.0), and a grey occluder over part of the
  // outside lifts the median further.
  const double ground = Percentile(copy, copy + m, 0.25);
  const double contrast = ring_hi - dark, mid = 0.5 * (ring_hi + dark);
  // Occluders in front of the target (not retro-reflective) are darker than the background
  // around it: the annulus (beyond 3r is not the target's) or a sector clearly below the local
  // background means the ring may be partly hidden, whole sectors included, so it is not read.
  // Not single samples: one sample 4σ low took 1 ring in 10⁴ (rendered frames). The annulus is
  // averaged over arcs of 2 px; a sector is hidden if a quarter of its core is below (not its
  // mean: the blur of a bright sliver beside the occluder lifts it).
  const double hidden = OccluderLevel(t.background, contrast, s.noise_sigma);
  float* annulus = ring_.data() + 3 * NA;
  const int arc = std::clamp(static_cast<int>(std::ceil(2.0 * NA / (2 * kPi * 1.5 * t.b))), 1, NA / 4);
  float* inner = ring_.data() + kProfiles * NA;
  for (int j = 0; j < NA; j += 4) {
    double x[4], y[4];
    for (int k = 0; k < 4; ++k) aff.Map(rho_in, cos_[j + k], sin_[j + k], &x[k], &y[k]);
    Sample4(im, x, y, inner + j);
  }
  if (mask)  // left out: neither bright nor an occluder
    for (int j = 0; j < NA; ++j) {
      if (mask[3 * NA + j]) annulus[j] = static_cast<float>(dark);
      if (mask[kProfiles * NA + j]) inner[j] = static_cast<float>(dark);
    }
  const double bright = dark + 0.3 * contrast;
  double run = 0;
  for (int j = 0; j < NA + arc; ++j) {
    const float v = annulus[Wrap(j, NA)];
    if (j < NA && (v > bright || inner[j] > bright)) return;
    run += v - (j >= arc ? annulus[j - arc] : 0.0f);
    if (j >= arc - 1 && run < arc * hidden) return;
  }
  // Phase: sector k covers samples [o + NS k, o + NS (k+1)); its core skips 2 at each end.
  int best_o = 0;
  double best_score = -1;
  for (int o = 0; o < NS; ++o) {
    double score = 0;
    for (int k = 0; k < N; ++k) {
      double sum = 0;
      int n = 0;
      ForCoreSamples(N, o, k, [&](int, int j) {
        if (shown(1, j)) sum += prof[j], ++n;
      });
      if (n) score += std::abs(sum / n - mid);
    }
    if (score > best_score) best_score = score, best_o = o;
  }
  const double margin = 0.2 * contrast;
  std::uint32_t word = 0, unknown = 0;
  CoreSums cores;
  for (int k = 0; k < N; ++k) {
    int below = 0, core = 0;
    double core_sum = 0;
    bool against_1 = false, against_0 = false;  // a sample on the wrong side for a 1, for a 0
    for (int p = 0; p < 3; ++p) {
      double& sum_p = cores.sum[p][k];
      int& n_p = cores.n[p][k];
      sum_p = 0, n_p = 0;
      ForCoreSamples(N, best_o, k, [&](int i, int j) {
        if (!shown(p, j)) return;
        const double v = ring_[p * NA + j];
        const double m = (i == 2 || i == NS - 3) ? 0.0 : margin;  // core ends: right side of mid
        against_1 = against_1 || v < mid + m;
        against_0 = against_0 || v > mid - m;
        below += v < hidden;
        sum_p += v, ++n_p;
      });
      core += n_p;
      core_sum += sum_p;
    }
    if (!cores.n[1][k]) {
      unknown |= 1u << k;
      continue;
    }
    const bool bit = cores.Mean(1, k) > mid;
    if (bit ? against_1 : against_0) return;
    if (below && 4 * below >= core) return;
    // A 0 sector's mean under OccluderLevel, with the σ of a mean of its samples, is hidden too. In
    // a dim frame a dark occluder is 1-2 DN under the ground, within one sample's 4σ but not a
    // mean's (2537 at gain 0.2: three sectors at 0.6-0.8 DN over 12 samples on a ground of 2.0,
    // 2 of 12 samples under 0.4). So are two of its profiles' means: an occluder's edge along the
    // band leaves a sliver of a 1 sector inside it that lifts the core's mean (72888 at gain 0.1:
    // 1.6 DN at 2.25r, 0 at 2.5r and 2.75r, on a ground of 1.0). Not one profile: its 4 samples
    // are close and 8-bit, and at gain 0.15 noise took one 4σ under in 2 of 36336 rings.
    if (!bit) {
      const auto hidden_mean = [&](double sum, int n) {
        return n && sum < n * OccluderLevel(t.background, contrast, s.noise_sigma / std::sqrt(n));
      };
      if (hidden_mean(core_sum, core)) return;
      int dark_profiles = 0;
      for (int p = 0; p < 3; ++p) dark_profiles += hidden_mean(cores.sum[p][k], cores.n[p][k]);
      if (dark_profiles >= 2) return;
    }
    if (core < kMinShown) unknown |= 1u << k;
    else if (bit) word |= 1u << k;
  }
  if (LitOverZeros(ring_.data(), mask, cores, N, best_o, word | unknown, ground, t.background, contrast, s.noise_sigma,
                   t.b))
    return;
  if (!EdgesOnBoundaries(ring_.data(), mask, cores, N, best_o, word, unknown)) return;
  const std::uint32_t code = CodeFromWord(word, N);
  if (!unknown && !IsValidCode(code, N)) return;
  if (!unknown) t.id = code;
  cand->unknown = unknown;
  cand->read = true;
  cand->phase = best_o;
  cand->word = word;
  cand->ring_contrast = contrast;
  cand->ring_mid = mid;
}

// Gray-weighted centroid: weights I − b over the pixels inside 1.5× the half-maximum ellipse
// (the middle of the dark annulus of a coded target) or, for a plain dot, a window that also
// takes in the blur tail; b is the mean of the annulus just outside the window. Twice, the
// window re-centred on the previous estimate. Returns the centroid's distance from the ellipse
// centre: for a blurred disk both are its centre (≤ 0.035 px on rendered frames and samples);
// further than max_centre_shift_px, the ellipse centre is kept even with centre_method "centroid".
template <typename T>
double Detector::Centroid(const ImageView<T>& im, Candidate* cand) {
  Target& t = cand->t;
  const double ellipse_x = t.x, ellipse_y = t.y;
  const double rho_w = t.coded ? 1.5 : 1.0 + std::max(0.5, 2.5 / t.b);
  const double rho_b = t.coded ? 1.8 : rho_w + std::max(0.3, 1.5 / t.b);
  Target w = t;
  for (int iter = 0; iter < 2; ++iter) {
    const Affine aff(w);
    const RowSpans row_span(aff);
    const double ext = rho_b * w.a + 1;
    const int y0 = std::max(0, static_cast<int>(std::floor(w.y - ext)));
    const int y1 = std::min(im.height - 1, static_cast<int>(std::ceil(w.y + ext)));
    const double w2 = rho_w * rho_w, b2 = rho_b * rho_b;
    // Per row, the window ρ ≤ ρ_w and the annulus ρ_w < ρ ≤ ρ_b are pixel intervals: s[0..1] the
    // annulus's outer bounds, s[2..3] the window, each empty as first > last. All rows' first:
    // rows are independent, so their square roots overlap instead of waiting for each other.
    window_spans_.resize(4 * std::max(0, y1 - y0 + 1));
    int* span = window_spans_.data();
    for (int y = y0; y <= y1; ++y) {
      int* s = span + 4 * (y - y0);
      if (!row_span(y, b2, im.width, &s[0], &s[1])) {
        s[0] = 1, s[1] = 0, s[2] = 1, s[3] = 0;  // the window, inside, is empty too
        continue;
      }
      if (!row_span(y, w2, im.width, &s[2], &s[3])) s[2] = s[1] + 1, s[3] = s[1];
    }
    std::int64_t bsum = 0, bn = 0;
    for (int y = y0; y <= y1; ++y) {
      const int* s = span + 4 * (y - y0);
      const int ob = s[0], oe = s[1], ib = s[2], ie = s[3];
      if (ob > oe) continue;
      const T* row = im.data + y * im.stride;
      for (int x = ob; x < std::min(ib, oe + 1); ++x) bsum += row[x];
      for (int x = std::max(ob, ie + 1); x <= oe; ++x) bsum += row[x];
      bn += (oe - ob + 1) - (std::min(ie, oe) - std::max(ib, ob) + 1);
    }
    const double bg = bn > 0 ? static_cast<double>(bsum) / bn : t.background;
    // Weights I − bg, the negative ones clipped (measured better on the samples than unclipped:
    // 0.0118 vs 0.0128 px); pixels are integers, so I > bg is I > floor(bg) and the sums are exact.
    const int floor_bg = static_cast<int>(std::floor(bg));
    double sw = 0, swx = 0, swy = 0;
    for (int y = y0; y <= y1; ++y) {
      const int ib = span[4 * (y - y0) + 2], ie = span[4 * (y - y0) + 3];
      if (ib > ie) continue;
      const T* row = im.data + y * im.stride;
      // 32-bit sums with x from the span's start vectorise; Σ v·dx needs 64 bits for 16-bit pixels.
      using Moment = std::conditional_t<sizeof(T) == 1, std::int32_t, std::int64_t>;
      std::int32_t n = 0, si = 0, sdx = 0;
      Moment sdxi = 0;
      for (int dx = 0; dx <= ie - ib; ++dx) {
        const std::int32_t v = row[ib + dx], on = v > floor_bg;
        n += on, si += on * v, sdx += on * dx, sdxi += static_cast<Moment>(on * v) * dx;
      }
      const double row_w = si - bg * n;
      const double sx = sdx + static_cast<double>(ib) * n, sxi = sdxi + static_cast<double>(ib) * si;
      sw += row_w, swx += sxi - bg * sx, swy += row_w * y;
    }
    if (!(sw > 0)) break;
    w.x = swx / sw;
    w.y = swy / sw;
    t.background = bg;
  }
  const double shift = std::sqrt((w.x - ellipse_x) * (w.x - ellipse_x) + (w.y - ellipse_y) * (w.y - ellipse_y));
  if (options_.centre_method == "centroid" && !(shift > options_.max_centre_shift_px)) {
    t.x = w.x;
    t.y = w.y;
  } else {
    t.x = ellipse_x;
    t.y = ellipse_y;
  }
  return shift;
}

// Under perspective the image of a circle of radius ρ·r is an ellipse whose centre is off the
// image of the circle's centre by ≈ ρ²·d (to first order). The dot (ρ = 1) gives c₁ = c₀ + d;
// the code ring's inner edge (ρ = 2) is centred at c₁ + 3d, its outer edge (ρ = 3) at c₁ + 8d.
// Along a ray from c₁ in the normalised frame the edges are crossed at t₂ ≈ 2s₂ + 3·(δ·e) and
// t₃ ≈ 3s₃ + 8·(δ·e) (s₂, s₃ absorb scale errors of the dot's ellipse, δ = A⁻¹d); rays through
// the cores of the bright sectors give s₂, s₃ and δ by least squares (rays off by more than
// 3σ dropped once: a neighbour's ring reaching in), and the centre reported is c₀ = c₁ − A·δ.
template <typename T>
void Detector::CorrectPerspective(const ImageView<T>& im, Candidate* cand) {
  Target& t = cand->t;
  const Affine aff(t);
  const int N = options_.bits;
  constexpr double kStep = 0.05;
  // The level crossing between rho_a (on the side of value va) and rho_b, stepping from rho_a.
  const auto crossing = [&](double cp, double sp, double rho_a, double rho_b, double va, double level) {
    const double dir = rho_b > rho_a ? 1 : -1;
    const bool rising = level > va;
    double prev = va, x, y;
    for (int step = 1; step * kStep <= std::abs(rho_b - rho_a) + 1e-9; ++step) {
      const double rho = rho_a + dir * kStep * step;
      aff.Map(rho, cp, sp, &x, &y);
      const double v = Sample(im, x, y);
      if (rising ? v >= level : v <= level) return rho - dir * kStep * (v - level) / (v - prev);
      prev = v;
    }
    return -1.0;
  };
  rays_.clear();
  for (int k = 0; k < N; ++k) {
    if (!((cand->word >> k) & 1)) continue;
    ForCoreSamples(N, cand->phase, k, [&](int, int j) {
      const double cp = cos_[j], sp = sin_[j];
      double x, y;
      aff.Map(1.5, cp, sp, &x, &y);
      const double lo = Sample(im, x, y);
      aff.Map(2.5, cp, sp, &x, &y);
      const double hi = Sample(im, x, y);
      aff.Map(3.5, cp, sp, &x, &y);
      const bool out_in = InFrame(im, x, y);
      const double out = out_in ? Sample(im, x, y) : hi;
      if (hi - lo >= 0.5 * cand->ring_contrast) {
        const double t2 = crossing(cp, sp, 1.5, 2.5, lo, 0.5 * (lo + hi));
        if (t2 > 0) rays_.push_back({t2, {2, 0, 3 * cp, -3 * sp}});
      }
      if (hi - out >= 0.5 * cand->ring_contrast) {
        const double t3 = crossing(cp, sp, 3.5, 2.5, out, 0.5 * (out + hi));
        if (t3 > 0) rays_.push_back({t3, {0, 3, 8 * cp, -8 * sp}});
      }
    });
  }
  Eigen::Vector4d sol = Eigen::Vector4d::Zero();
  for (int pass = 0; pass < 2; ++pass) {
    Eigen::Matrix4d normal = Eigen::Matrix4d::Zero();
    Eigen::Vector4d rhs = Eigen::Vector4d::Zero();
    int n = 0;
    double limit = std::numeric_limits<double>::infinity();
    if (pass == 1) {
      double ss = 0;
      for (const EdgeRay& r : rays_) ss += std::pow(r.t - Eigen::Vector4d(r.row).dot(sol), 2);
      limit = 3 * std::sqrt(ss / std::max<std::size_t>(1, rays_.size()));
    }
    for (const EdgeRay& r : rays_) {
      const Eigen::Vector4d row(r.row);
      if (std::abs(r.t - row.dot(sol)) > limit) continue;
      normal += row * row.transpose();
      rhs += row * r.t;
      ++n;
    }
    if (n < 12 || normal(0, 0) == 0 || normal(1, 1) == 0) return;
    Eigen::SelfAdjointEigenSolver<Eigen::Matrix4d> eig(normal);
    if (!(eig.eigenvalues()[0] > 0.05 * n)) return;  // bright sectors all on one side
    sol = normal.ldlt().solve(rhs);
  }
  const double dx = aff.m00 * sol[2] + aff.m01 * sol[3], dy = aff.m10 * sol[2] + aff.m11 * sol[3];
  if (!(std::hypot(dx, dy) < 0.25)) return;  // beyond any plausible bias: leave c₁
  t.x -= dx;
  t.y -= dy;
}

}  // namespace photopose
