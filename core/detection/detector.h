#pragma once
// Detection of retro-reflective targets (bright elliptical dots, optionally ring-coded per
// SPEC.md §3) in 8- or 16-bit mono frames, with sub-pixel centres.
//
// Pipeline per frame (docs/detection.md):
//   1. background grid: per cell a low percentile of a sparse sample, smoothed; noise σ
//   2. threshold T(x, y) = background + max(k·σ, min_contrast), bilinear over the grid
//   3. one pass of run-length encoding + union-find (8-connected components)
//   4. per component: half-max contour from sub-pixel edge points, ellipse, shape tests
//   5. ring-code reading in the affine-normalised frame of the dot's ellipse
//   6. gray-weighted centroid with local background removal
// A Detector keeps every buffer between frames: no heap allocation per frame once it has
// seen a frame of the same size and a similar number of blobs.

#include <cstddef>
#include <cstdint>
#include <limits>
#include <string>
#include <vector>

namespace photopose {

struct DetectionOptions {
  int bits = 14;                   // N of the ring code, even, 8..20 (SPEC.md §3)
  bool decode = true;              // read ring codes at all
  int cell_px = 64;                // background grid cell size
  double threshold_sigma = 8.0;    // segmentation threshold above background, in noise σ
  double min_contrast = 0.0;       // absolute floor of the threshold above background, DN
  double min_radius_px = 1.5;      // smallest dot (equivalent radius at half maximum)
  double max_radius_px = 150.0;    // largest dot
  double max_axis_ratio = 4.0;     // a / b; steeper views are rejected
  double max_edge_rms = 0.035;     // RMS of the edge points' distance to the ellipse, in units of
                                   // sqrt(a b), above which a blob is not an ellipse
  double edge_rms_floor_px = 0.12; // ... but never stricter than this many px
  double occluder_gap_px = 2.5;    // a blob with something darker than the background (an occluder) this
                                   // many px outside its half-maximum ellipse may be cut: rejected (0: off)
  double max_centre_shift_px = 0.15;  // gray-weighted centroid further from the ellipse centre: something
                                      // else bright in the window; the ellipse centre is reported (beyond 1 px: rejected)
  double min_decode_radius_px = 2.5;  // smaller dots are not decoded (reported plain)
  double min_ring_contrast = 0.35;    // ring brightness / dot brightness to count as a ring
  bool correct_perspective = false;   // of coded targets, from the code ring's inner edge (docs/detection.md: too noisy yet)
  std::string centre_method = "centroid";  // "centroid" (gray-weighted) or "ellipse" (edge fit)
  // The codes that can be in view (a field file's), each valid for `bits`; empty: any valid code.
  // A ring read as another code gets no ID, and bits the image does not show are completed
  // only to listed codes. Only if the list is complete: an unlisted target whose code differs
  // from a listed one in hidden sectors only would be given the listed one.
  std::vector<std::uint32_t> known_codes;

  void Check() const;
};

struct Target {
  std::int64_t id = -1;     // code value, or -1 for a plain dot / an unread ring
  double x = 0, y = 0;      // centre, px (centre of the top-left pixel is (0, 0))
  double a = 0, b = 0;      // semi-axes of the half-maximum ellipse, px, a >= b
  double angle_rad = 0;     // direction of a from +x towards +y (image axes), (-π/2, π/2]
  double area = 0;          // px above half maximum
  double peak = 0;          // highest pixel value, DN
  double background = 0;    // local background, DN
  double quality = 0;       // 0..1: 1 is a perfect, well-exposed ellipse (docs/detection.md)
  bool coded = false;       // a code ring was seen (read or not)
};

struct DetectionSummary {
  int components = 0;        // connected components above threshold
  int rejected_size = 0;
  int rejected_edge = 0;     // touching the frame border
  int rejected_shape = 0;    // not elliptic (glints, merged blobs, arcs, ties) or tapered (sectors)
  int rejected_context = 0;  // elliptic, but next to an occluder or with something bright in its window
  int ring_segments = 0;     // components suppressed as parts of a code ring
  int rings_unread = 0;      // rings seen but not read (cut, occluded, ambiguous, invalid, unlisted)
  int codes_unlisted = 0;    // ... of which read whole as a valid code not in known_codes
  int targets = 0;
  int coded = 0;             // targets with an ID
  double noise_sigma = 0;    // DN
  double background_median = 0;  // DN
  // A read 0 sector whose mean is under this is taken as hidden by an occluder, at the median
  // background (or the stickers' ground, below) and the median contrast of the rings read; NaN if
  // none was. At or under 0 a dark occluder cannot be seen (docs/detection.md, "On a black or dim
  // ground").
  double occluder_level_dn = std::numeric_limits<double>::quiet_NaN();
  // The stickers' ground where it is clearly darker than the part around the targets (the
  // background): each target's background is then its own surround (StickerGround); NaN where not.
  double sticker_ground_dn = std::numeric_limits<double>::quiet_NaN();
};

struct DetectionResult {
  std::vector<Target> targets;
  DetectionSummary summary;
};

// A row-major image; stride in pixels.
template <typename T>
struct ImageView {
  const T* data = nullptr;
  int width = 0;
  int height = 0;
  std::ptrdiff_t stride = 0;
  T operator()(int x, int y) const { return data[y * stride + x]; }
};

namespace detail {
// One linear piece of a threshold row: T(x) = min(top, v0 + slope·(x − x0)) on [xa, xb).
struct RampPiece {
  int xa, xb;
  float v0, slope, x0;
};
}  // namespace detail

class Detector {
 public:
  explicit Detector(const DetectionOptions& options = {});
  const DetectionOptions& options() const { return options_; }

  // The returned reference stays valid until the next call.
  const DetectionResult& Detect(const ImageView<std::uint8_t>& image);
  const DetectionResult& Detect(const ImageView<std::uint16_t>& image);

 private:
  struct Run {
    int y, x0, x1;  // inclusive
  };
  struct Component {
    int x0, x1, y0, y1;
    std::int64_t area;
    double sum_x, sum_y;
    int run_begin, run_count;
    bool edge;
    bool suppressed;  // inside the ring zone of a coded target
    double sum_xx = 0, sum_xy = 0, sum_yy = 0;
    bool deferred = false;  // far from a filled ellipse: measured after the compact components
  };
  struct Candidate {
    Target t;
    double half_level;
    int phase;              // of the read ring: sample index where sector 0 starts
    std::uint32_t word;     // the bits as read, sector 0 first
    double ring_contrast;   // DN
    double ring_mid;        // DN, between the ring's dark and bright levels
    bool read = false;      // the ring was read (its ID may be dropped or completed later)
    std::uint32_t unknown = 0;  // sectors a neighbour's pattern may cover, left unread (see Decode)
    bool segment = false;       // a plain one inside a coded one's ring zone (DropRingSegments)
    std::uint32_t shown = 0, shown_word = 0;  // unknown sectors ShownBit gave back, and their bits
  };

  template <typename T> const DetectionResult& Process(const ImageView<T>& image);
  template <typename T> void Background(const ImageView<T>& image);
  template <typename T> void Segment(const ImageView<T>& image);
  template <typename T> void StickerGround(const ImageView<T>& image);
  template <typename T> double Surround(const ImageView<T>& image, const Component& c) const;
  template <typename T> bool Measure(const ImageView<T>& image, const Component& c, Candidate* out);
  template <typename T> void Decode(const ImageView<T>& image, Candidate* cand, const int* near = nullptr, int n_near = 0);
  template <typename T> bool Accept(const ImageView<T>& image, Candidate* cand, std::size_t next, std::size_t split_next);
  template <typename T> void Split(const ImageView<T>& image, const Component& c, std::size_t next);
  template <typename T> double Centroid(const ImageView<T>& image, Candidate* cand);
  template <typename T> void CorrectPerspective(const ImageView<T>& image, Candidate* cand);
  void DropRingSegments();
  template <typename T> void ReadPastNeighbours(const ImageView<T>& image);
  template <typename T> void DropDoubtfulCodes(const ImageView<T>& image);
  bool Listed(std::uint32_t code) const;
  template <typename T> bool RingSeenOutside(const ImageView<T>& image, const Candidate& o, const Candidate& c) const;
  template <typename T> bool InFront(const ImageView<T>& image, const Candidate& front, const Candidate& back, bool back_ringed) const;
  template <typename T> int ShownBit(const ImageView<T>& image, const Candidate& c, int k) const;
  template <typename T> std::uint32_t OverlaidSectors(const ImageView<T>& image, const Candidate& c, std::uint32_t crossed) const;
  template <typename T> bool Confirmed(const ImageView<T>& image, const Candidate& c, const Candidate& o, int k) const;
  double BackgroundAt(double x, double y) const;
  bool OutOfSize(const Component& c) const;
  int Find(int i);

  DetectionOptions options_;
  DetectionResult result_;
  // background grid
  int grid_w_ = 0, grid_h_ = 0;
  std::vector<float> grid_bg_, grid_cell_, samples_, noise_, noise_diff_;
  std::vector<std::uint16_t> cell_samples_;
  // segmentation
  std::vector<float> thr_row_f_;
  std::vector<std::uint8_t> thr_row8_;
  std::vector<std::uint16_t> thr_row_;
  template <typename T> std::vector<T>& ThresholdRow();
  std::vector<std::uint16_t> block_min_;  // lowest threshold of each 64-pixel block of the row
  std::vector<std::uint8_t> block_ready_;  // its thresholds are in the threshold row
  std::vector<detail::RampPiece> ramps_;
  std::vector<Run> runs_;
  std::vector<int> parent_, label_, order_, comp_order_;
  std::vector<Component> comps_;
  std::vector<Candidate> cands_;
  double sticker_ground_ = 0;  // the stickers' ground where darker than the part (StickerGround), else NaN
  std::vector<float> surrounds_;  // of StickerGround
  // per blob
  std::vector<std::uint8_t> blob_mask_, split_mask_;
  std::vector<int> pixels_, stack_;
  std::vector<Component> split_comps_;
  bool shape_rejected_ = false;
  std::vector<double> edge_x_, edge_y_;
  std::vector<float> ring_;
  std::vector<float> ring_contrasts_;  // of Process: the rings read, for occluder_level_dn
  std::vector<std::uint8_t> ring_mask_;  // of Decode: samples a neighbour's pattern may cover
  std::vector<int> near_;  // of ReadPastNeighbours and ShownBit: the candidates near one
  std::vector<double> cos_, sin_;  // ring sample directions
  struct EdgeRay {
    double t, row[4];  // crossing, and its row of the least-squares system
  };
  std::vector<EdgeRay> rays_;  // of CorrectPerspective
  std::vector<int> window_spans_;  // of Centroid: per row, the annulus's outer and the window's first and last pixel
};

// One-shot convenience (allocates a Detector).
DetectionResult DetectTargets(const ImageView<std::uint8_t>& image, const DetectionOptions& options = {});
DetectionResult DetectTargets(const ImageView<std::uint16_t>& image, const DetectionOptions& options = {});

// Ring codes (SPEC.md §3). word: bit k is sector k, counter-clockwise on the target's face.
std::uint32_t CodeFromWord(std::uint32_t word, int bits);  // minimum over the cyclic rotations
bool IsValidCode(std::uint32_t code, int bits);            // even popcount, an opposite pair, canonical
std::vector<std::uint32_t> ValidCodes(int bits);           // ascending

}  // namespace photopose
