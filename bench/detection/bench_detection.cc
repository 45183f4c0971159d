// Detection speed, centre accuracy and memory, side by side in one run with OpenCV's
// SimpleBlobDetector and with threshold + findContours + fitEllipse, on the shared samples
// (2448x2048, 8-bit, with truth) and on a 4096x3000 mosaic of them. One thread.
// Usage: bench_detection [SAMPLES_DIR] [runs]
#include <malloc.h>
#include <sys/resource.h>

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

// Every heap allocation of the process is counted, to show none happens per frame.
static std::atomic<long> g_allocations{0};
void* operator new(std::size_t n) {
  ++g_allocations;
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) { return operator new(n); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }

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

// Median (and, in g_min_ms, the fastest) of `runs` timings: the machine may be shared.
double g_min_ms = 0;
double MedianMs(const std::function<void()>& fn, int runs) {
  fn();  // warm-up: buffers, caches
  std::vector<double> ms;
  for (int i = 0; i < runs; ++i) {
    const auto t0 = std::chrono::steady_clock::now();
    fn();
    ms.push_back(std::chrono::duration<double, std::milli>(std::chrono::steady_clock::now() - t0).count());
  }
  std::sort(ms.begin(), ms.end());
  g_min_ms = ms.front();
  return ms[ms.size() / 2];
}

std::vector<Point> Ours(Detector& det, const cv::Mat& im) {
  const DetectionResult& r = det.Detect(ImageView<std::uint8_t>{im.ptr<std::uint8_t>(), im.cols, im.rows, static_cast<std::ptrdiff_t>(im.step)});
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

// Global threshold halfway between the samples' background (~12 DN) and the dimmest dots.
std::vector<Point> Contours(const cv::Mat& im) {
  cv::Mat bin;
  cv::threshold(im, bin, 60, 255, cv::THRESH_BINARY);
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

  Detector det;
  const auto blob = MakeBlobDetector();
  std::printf("detection benchmark: one thread, %d runs each (SimpleBlobDetector %d), OpenCV %s\n", runs,
              std::max(3, runs / 5), CV_VERSION);
  cv::setNumThreads(0);  // OpenCV on one thread too
  const long rss0 = PeakRssKb();

  std::printf("\n%-22s %-10s %9s %8s %9s %10s %8s %12s\n", "frame", "method", "median ms", "min ms", "targets", "rms px", "matched", "ours faster");
  for (std::size_t f = 0; f <= frames.size(); ++f) {
    const bool mosaic = f == frames.size();
    const cv::Mat& im = mosaic ? big : frames[f];
    const std::string name = mosaic ? "mosaic 4096x3000" : truth[f].first + " 2448x2048";
    std::vector<Point> a, b, c;
    const double t_ours = MedianMs([&] { a = Ours(det, im); }, runs), m_ours = g_min_ms;
    const double t_blob = MedianMs([&] { b = Blob(blob, im); }, std::max(3, runs / 5)), m_blob = g_min_ms;
    const double t_cont = MedianMs([&] { c = Contours(im); }, runs), m_cont = g_min_ms;
    const std::vector<Point> none;
    const auto acc = [&](const std::vector<Point>& p) { return mosaic ? std::pair<double, int>(NAN, 0) : Accuracy(p, truth[f].second); };
    const auto ra = acc(a), rb = acc(b), rc = acc(c);
    const int nt = mosaic ? 0 : static_cast<int>(truth[f].second.size());
    std::printf("%-22s %-10s %9.2f %8.2f %9zu %10.4f %4d/%-3d %12s\n", name.c_str(), "photopose", t_ours, m_ours, a.size(), ra.first, ra.second, nt, "");
    std::printf("%-22s %-10s %9.2f %8.2f %9zu %10.4f %4d/%-3d %11.1fx\n", "", "blob", t_blob, m_blob, b.size(), rb.first, rb.second, nt, t_blob / t_ours);
    std::printf("%-22s %-10s %9.2f %8.2f %9zu %10.4f %4d/%-3d %11.1fx\n", "", "contours", t_cont, m_cont, c.size(), rc.first, rc.second, nt, t_cont / t_ours);
  }

  // Steady state: the same Detector on frames it has seen sizes of allocates nothing.
  const long before = g_allocations.load();
  for (int i = 0; i < 10; ++i)
    for (const cv::Mat& im : frames) det.Detect(ImageView<std::uint8_t>{im.ptr<std::uint8_t>(), im.cols, im.rows, static_cast<std::ptrdiff_t>(im.step)});
  const long per_frame = g_allocations.load() - before;
  std::printf("\nheap allocations in 20 steady-state frames: %ld\n", per_frame);
  std::printf("peak RSS of the process: %.1f MB (%.1f MB before the first detection)\n", PeakRssKb() / 1024.0, rss0 / 1024.0);
  return per_frame == 0 ? 0 : 1;
}
