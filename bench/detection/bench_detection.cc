// Detection speed, centre accuracy and memory, side by side in one run with OpenCV's
// SimpleBlobDetector and with threshold + findContours + fitEllipse, on the shared samples
// (2448x2048, 8-bit, with truth), on a 4096x3000 mosaic of them and on 16-bit versions
// (Mono12 and Mono16 range, and Mono12 with noise in the low bits). One thread. The methods
// run interleaved (one run of each in turn), so a load change on the shared machine hits all
// of them alike, and speed-ups are medians of per-round ratios; besides the wall time each
// run's thread CPU time is taken, which waiting for a core does not inflate.
// Usage: bench_detection [SAMPLES_DIR] [runs]
#include <malloc.h>
#include <sys/resource.h>
#include <time.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cmath>
#include <cstdio>
#include <cstdlib>
#include <fstream>
#include <functional>
#include <new>
#include <sstream>
#include <string>
#include <vector>

#include <opencv2/core.hpp>
#include <opencv2/features2d.hpp>
#include <opencv2/imgcodecs.hpp>
#include <opencv2/imgproc.hpp>

#include "detection/detector.h"

// Every heap allocation of the process is counted, and the bytes in use tracked (with their
// peak), to show that none happens per frame and what the detector holds.
static std::atomic<long> g_allocations{0};
static std::atomic<long> g_heap_bytes{0}, g_heap_peak{0};
static void Track(void* p, long sign) {
  const long now = g_heap_bytes += sign * static_cast<long>(malloc_usable_size(p));
  long peak = g_heap_peak.load();
  while (now > peak && !g_heap_peak.compare_exchange_weak(peak, now)) {
  }
}
void* operator new(std::size_t n) {
  ++g_allocations;
  if (void* p = std::malloc(n ? n : 1)) {
    Track(p, 1);
    return p;
  }
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) { return operator new(n); }
// Not inlined: GCC 12 would see its free() meet a pointer from operator new and warn
// (-Wmismatched-new-delete), though this pair is malloc/free by construction.
__attribute__((noinline)) void operator delete(void* p) noexcept {
  if (p) Track(p, -1);
  std::free(p);
}
void operator delete[](void* p) noexcept { operator delete(p); }
void operator delete(void* p, std::size_t) noexcept { operator delete(p); }
void operator delete[](void* p, std::size_t) noexcept { operator delete(p); }

using namespace photopose;

namespace {

struct Point {
  double x, y;
};

// The x, y of every target per image of truth.json (a minimal reader for that one file).
std::vector<std::pair<std::string, std::vector<Point>>> ReadTruth(const std::string& path) {
  std::ifstream f(path);
  std::stringstream ss;
  ss << f.rdbuf();
  const std::string s = ss.str();
  std::vector<std::pair<std::string, std::vector<Point>>> out;
  std::size_t pos = 0;
  while ((pos = s.find("\"image\": \"", pos)) != std::string::npos) {
    pos += 10;
    const std::size_t end = s.find('"', pos);
    out.push_back({s.substr(pos, end - pos), {}});
    const std::size_t next = s.find("\"image\": \"", end);
    std::size_t p = end;
    while ((p = s.find("\"x\": ", p)) != std::string::npos && p < next) {
      const double x = std::atof(s.c_str() + p + 5);
      p = s.find("\"y\": ", p);
      const double y = std::atof(s.c_str() + p + 5);
      out.back().second.push_back({x, y});
      ++p;
    }
    pos = end;
  }
  return out;
}

// RMS distance of the nearest detection within 1.5 px of each true centre, and how many matched.
std::pair<double, int> Accuracy(const std::vector<Point>& found, const std::vector<Point>& truth) {
  double ss = 0;
  int n = 0;
  for (const Point& t : truth) {
    double best = 1.5;
    for (const Point& f : found) best = std::min(best, std::hypot(f.x - t.x, f.y - t.y));
    if (best < 1.5) ss += best * best, ++n;
  }
  return {n ? std::sqrt(ss / n) : NAN, n};
}

double Median(std::vector<double> v) {
  std::sort(v.begin(), v.end());
  return v.empty() ? NAN : v[v.size() / 2];
}

double ThreadCpuMs() {
  timespec ts;
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return ts.tv_sec * 1e3 + ts.tv_nsec * 1e-6;
}

// Wall and thread-CPU times of repeated runs of one method.
struct Timing {
  std::vector<double> wall_ms, cpu_ms;
  void Run(const std::function<void()>& fn) {
    const double c0 = ThreadCpuMs();
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    wall_ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
    cpu_ms.push_back(ThreadCpuMs() - c0);
  }
  double wall() const { return Median(wall_ms); }
  double cpu() const { return Median(cpu_ms); }
};

// `runs` rounds; each round runs every method once, in turn (`every[i]`: method i only every
// so many rounds, for the slow SimpleBlobDetector). One warm-up round first.
std::vector<Timing> Interleaved(const std::vector<std::function<void()>>& fns, const std::vector<int>& every, int runs) {
  for (const auto& fn : fns) fn();
  std::vector<Timing> t(fns.size());
  for (int r = 0; r < runs; ++r)
    for (std::size_t i = 0; i < fns.size(); ++i)
      if (r % every[i] == 0) t[i].Run(fns[i]);
  return t;
}

const DetectionResult& Detect(Detector& det, const cv::Mat& im) {
  if (im.depth() == CV_16U)
    return det.Detect(ImageView<std::uint16_t>{im.ptr<std::uint16_t>(), im.cols, im.rows, static_cast<std::ptrdiff_t>(im.step1())});
  return det.Detect(ImageView<std::uint8_t>{im.ptr<std::uint8_t>(), im.cols, im.rows, static_cast<std::ptrdiff_t>(im.step)});
}

std::vector<Point> Ours(Detector& det, const cv::Mat& im) {
  const DetectionResult& r = Detect(det, im);
  std::vector<Point> out;
  for (const Target& t : r.targets) out.push_back({t.x, t.y});
  return out;
}

cv::Ptr<cv::SimpleBlobDetector> MakeBlobDetector() {
  cv::SimpleBlobDetector::Params p;  // OpenCV defaults, for bright blobs of target sizes
  p.blobColor = 255;
  p.minArea = 8;
  p.maxArea = 20000;
  return cv::SimpleBlobDetector::create(p);
}

std::vector<Point> Blob(const cv::Ptr<cv::SimpleBlobDetector>& d, const cv::Mat& im) {
  std::vector<cv::KeyPoint> kp;
  d->detect(im, kp);
  std::vector<Point> out;
  for (const auto& k : kp) out.push_back({k.pt.x, k.pt.y});
  return out;
}

// Global threshold halfway between the samples' background (~12 DN) and the dimmest dots
// (scaled for 16-bit frames, whose binary image findContours needs as 8 bit).
std::vector<Point> Contours(const cv::Mat& im, double scale) {
  cv::Mat bin;
  cv::threshold(im, bin, 60 * scale, 255, cv::THRESH_BINARY);
  if (bin.depth() != CV_8U) bin.convertTo(bin, CV_8U);
  std::vector<std::vector<cv::Point>> contours;
  cv::findContours(bin, contours, cv::RETR_EXTERNAL, cv::CHAIN_APPROX_NONE);
  std::vector<Point> out;
  for (const auto& c : contours) {
    if (c.size() < 6) continue;
    const cv::RotatedRect e = cv::fitEllipse(c);
    if (e.size.width < 3 || e.size.height < 3) continue;
    out.push_back({e.center.x, e.center.y});
  }
  return out;
}

long PeakRssKb() {
  rusage u;
  getrusage(RUSAGE_SELF, &u);
  return u.ru_maxrss;
}

}  // namespace

int main(int argc, char** argv) {
  // OpenCV allocates a binary image on every call (5-12 MB). Whether glibc serves it from the
  // heap or maps it afresh (page faults on each call) follows its dynamic mmap threshold, that is
  // the process's allocation history: the contour pipeline's time on one frame changed twofold
  // between two builds of this bench that differed only in the detector. Fixed thresholds above
  // the frames' sizes serve every such buffer from the heap, in every build.
  if (!mallopt(M_MMAP_THRESHOLD, 32 << 20) || !mallopt(M_TRIM_THRESHOLD, 256 << 20))
    std::fprintf(stderr, "mallopt failed: OpenCV's timings may depend on the allocation history\n");
  std::string dir = argc > 1 ? argv[1] : std::string(PHOTOPOSE_SOURCE_DIR) + "/../shared/samples";
  std::ifstream probe(dir + "/truth.json");
  if (!probe) dir = std::string(PHOTOPOSE_SOURCE_DIR) + "/../../shared/samples";
  const int runs = argc > 2 ? std::atoi(argv[2]) : 31;
  const auto truth = ReadTruth(dir + "/truth.json");
  if (truth.empty()) {
    std::fprintf(stderr, "bench_detection: no truth.json in %s\n", dir.c_str());
    return 1;
  }
  std::vector<cv::Mat> frames;
  for (const auto& t : truth) frames.push_back(cv::imread(dir + "/" + t.first, cv::IMREAD_UNCHANGED));
  // 4096x3000 mosaic of the two samples (targets cut at the seams are simply more blobs).
  cv::Mat big(3000, 4096, CV_8U, cv::Scalar(12));
  frames[0].copyTo(big(cv::Rect(0, 0, 2448, 2048)));
  frames[1](cv::Rect(800, 0, 1648, 2048)).copyTo(big(cv::Rect(2448, 0, 1648, 2048)));
  frames[1](cv::Rect(0, 1096, 2448, 952)).copyTo(big(cv::Rect(0, 2048, 2448, 952)));
  frames[0](cv::Rect(800, 1096, 1648, 952)).copyTo(big(cv::Rect(2448, 2048, 1648, 952)));

  // 16-bit frames: sample0 scaled to the Mono12 (x16) and Mono16 (x256) ranges, whose low 4 and
  // 8 bits are 0 as in a shifted-up sensor's, and a Mono12 one with noise in its low 4 bits, as a
  // 12-bit sensor's own pixels would have (the background's selection costs one step per bit of the
  // noise's range).
  cv::Mat mono12, mono16, mono12_noisy, dither(frames[0].size(), CV_16U);
  frames[0].convertTo(mono12, CV_16U, 16);
  frames[0].convertTo(mono16, CV_16U, 256);
  cv::RNG(7).fill(dither, cv::RNG::UNIFORM, 0, 16);
  mono12_noisy = mono12 + dither;

  Detector det;
  const auto blob = MakeBlobDetector();
  std::printf("detection benchmark: one thread, %d interleaved runs each (SimpleBlobDetector every 5th), OpenCV %s\n",
              runs, CV_VERSION);
  cv::setNumThreads(0);  // OpenCV on one thread too
  const long rss0 = PeakRssKb();

  struct Frame {
    std::string name;
    const cv::Mat* im;
    int truth;      // index into truth, or -1
    double scale;   // of the pixel values against the 8-bit samples
  };
  const std::vector<Frame> cases = {
      {truth[0].first + " 2448x2048", &frames[0], 0, 1},
      {truth[1].first + " 2448x2048", &frames[1], 1, 1},
      {"mosaic 4096x3000", &big, -1, 1},
      {"sample0 x16 uint16 (Mono12)", &mono12, 0, 16},
      {"sample0 x256 uint16 (Mono16)", &mono16, 0, 256},
      {"sample0 x16+noise (Mono12)", &mono12_noisy, 0, 16},
  };
  std::printf("\n%-29s %-10s %9s %8s %9s %8s %10s %8s %14s\n", "frame", "method", "median ms", "min ms", "cpu ms",
              "targets", "rms px", "matched", "ours faster");
  for (const Frame& f : cases) {
    const cv::Mat& im = *f.im;
    const bool blob_ok = im.depth() == CV_8U;  // SimpleBlobDetector takes 8-bit images only
    std::vector<Point> a, b, c;
    std::vector<std::function<void()>> fns = {[&] { a = Ours(det, im); }, [&] { c = Contours(im, f.scale); }};
    if (blob_ok) fns.push_back([&] { b = Blob(blob, im); });
    const std::vector<Timing> t = Interleaved(fns, {1, 1, 5}, runs);
    const auto acc = [&](const std::vector<Point>& p) {
      return f.truth < 0 ? std::pair<double, int>(NAN, 0) : Accuracy(p, truth[f.truth].second);
    };
    const int nt = f.truth < 0 ? 0 : static_cast<int>(truth[f.truth].second.size());
    // "ours faster": the median over rounds of the method's time over ours in the same round
    // (paired: a load change during the run hits both sides of a ratio alike).
    const auto paired = [&](const Timing& tm, int every, bool cpu) {
      std::vector<double> r;
      for (std::size_t k = 0; k < tm.wall_ms.size(); ++k)
        r.push_back(cpu ? tm.cpu_ms[k] / t[0].cpu_ms[k * every] : tm.wall_ms[k] / t[0].wall_ms[k * every]);
      return Median(r);
    };
    const auto row = [&](const char* name, const char* method, const Timing& tm, const std::vector<Point>& p, int every) {
      const auto r = acc(p);
      const double mn = *std::min_element(tm.wall_ms.begin(), tm.wall_ms.end());
      char faster[32] = "";
      if (every) std::snprintf(faster, sizeof faster, "%.1fx (cpu %.1fx)", paired(tm, every, false), paired(tm, every, true));
      std::printf("%-29s %-10s %9.2f %8.2f %9.2f %8zu %10.4f %4d/%-3d %14s\n", name, method, tm.wall(), mn, tm.cpu(), p.size(),
                  r.first, r.second, nt, faster);
    };
    row(f.name.c_str(), "photopose", t[0], a, 0);
    if (blob_ok) row("", "blob", t[2], b, 5);
    row("", "contours", t[1], c, 1);
  }

  // Memory: a fresh Detector grows its buffers on the first frames of each size, then holds
  // them; in steady state it allocates nothing.
  const long heap0 = g_heap_bytes.load();
  g_heap_peak = heap0;
  long allocations = 0;
  {
    Detector fresh;
    const std::vector<const cv::Mat*> mix = {&frames[0], &frames[1], &big, &mono12};
    for (const cv::Mat* im : mix) Detect(fresh, *im);
    const long held = g_heap_bytes.load() - heap0;
    const long before = g_allocations.load();
    for (int i = 0; i < 10; ++i)
      for (const cv::Mat* im : mix) Detect(fresh, *im);
    allocations = g_allocations.load() - before;
    std::printf("\nheap allocations in 40 steady-state frames (2448x2048 and 4096x3000, 8 and 16 bit): %ld\n", allocations);
    std::printf("heap held by the detector: %.2f MB; peak heap of detection: %.2f MB\n", held / 1048576.0,
                (g_heap_peak.load() - heap0) / 1048576.0);
  }
  std::printf("peak RSS of the process: %.1f MB (%.1f MB before the first detection: OpenCV, images)\n",
              PeakRssKb() / 1024.0, rss0 / 1024.0);
  return allocations == 0 ? 0 : 1;
}
