// Work over independent points on a few threads (the batch entry points of the
// core: a descent's evaluations, a sweep of speeds). Each point is computed alone,
// so results do not depend on the thread count, bit for bit.
#pragma once

#include <algorithm>
#include <atomic>
#include <thread>
#include <vector>

#include "ambopt/types.hpp"

namespace ambopt {

// Throws InvalidArgument unless 0 <= threads <= 1024 (0: one per hardware thread).
void check_threads(int threads);

// Calls work(i) for i in [0, n) on min(threads, n) threads (0: one per hardware
// thread). `work` must not throw: callers catch per point and record the error.
template <class Work>
void parallel_for(Index n, int threads, const Work& work) {
  check_threads(threads);
  // (hardware_concurrency() reads /sys on Linux, an open/read/close per call: 6 %
  // of a descent's evaluation on the flywheel: asked once)
  static const int hardware =
      static_cast<int>(std::max(1u, std::thread::hardware_concurrency()));
  const int workers = static_cast<int>(
      std::min<Index>(threads == 0 ? hardware : threads, std::max<Index>(n, 1)));
  std::atomic<Index> next{0};
  const auto run = [&]() {
    for (Index i = next++; i < n; i = next++) work(i);
  };
  if (workers <= 1) {
    run();
    return;
  }
  std::vector<std::thread> pool;
  for (int w = 0; w < workers; ++w) pool.emplace_back(run);
  for (auto& t : pool) t.join();
}

}  // namespace ambopt
