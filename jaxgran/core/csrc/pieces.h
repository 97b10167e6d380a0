// The thread split shared by jaxgran's native kernels (hertz_pairs.cc, integrate.cc,
// integrate_vjp.cc): `run_pieces` runs the pieces of one call on the calling thread and on
// helper threads.
//
// The helpers are jaxgran's own (`HelperPool`), not XLA's intra-op pool, whose size still
// decides how many there are. Why: a step makes several short parallel calls (the halves,
// the pair forces) with XLA's own work between them, tens of microseconds apart at 10^4
// particles. XLA's pool threads go to sleep in between, and waking a sleeping thread costs
// microseconds on bare metal and far more on a virtual machine, where an idle virtual CPU is
// handed back to the host. So after a piece the helpers here keep polling for the next call
// for a short while (`JAXGRAN_SPIN_US` microseconds, default 200; 0: sleep at once) before
// sleeping; the measurement is in benchmarks/RESULTS.md ("Helpers that stay awake").
// `JAXGRAN_HELPERS=xla` uses XLA's pool instead, as before.
#ifndef JAXGRAN_PIECES_H_
#define JAXGRAN_PIECES_H_

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <memory>
#include <mutex>
#include <thread>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace jaxgran {

// One call's pieces: taken from a shared counter by whichever thread comes first. The caller
// keeps the job alive until every piece is done; a helper that comes late holds its own
// reference, finds no piece left and touches nothing of the caller's.
struct PieceJob {
  std::atomic<int64_t> next{0}, done{0};
  int64_t count = 0;
  const void* body = nullptr;
  void (*call)(const void*, int64_t) = nullptr;

  void work() {
    for (int64_t p; (p = next.fetch_add(1, std::memory_order_relaxed)) < count;) {
      call(body, p);
      done.fetch_add(1, std::memory_order_release);
    }
  }
};

inline int64_t spin_microseconds() {
  const char* value = std::getenv("JAXGRAN_SPIN_US");
  return value == nullptr || *value == '\0' ? 200 : std::max<int64_t>(0, std::atoll(value));
}

inline bool use_xla_pool() {
  const char* value = std::getenv("JAXGRAN_HELPERS");
  return value != nullptr && std::strcmp(value, "xla") == 0;
}

// Helper threads that poll for a published job for `spin_microseconds()` after each one, then
// sleep on a condition variable until the next. One pool per process (the function-local
// static below is shared by every kernel of the library), grown to the most helpers asked
// for, never destroyed (its threads are detached: nothing to join at exit).
class HelperPool {
 public:
  static HelperPool& get() {
    static HelperPool* pool = new HelperPool();
    return *pool;
  }

  // Runs `job` on the caller and on up to `helpers` helper threads; returns when it is done.
  void run(const std::shared_ptr<PieceJob>& job, int64_t helpers) {
    grow(helpers);
    {
      std::lock_guard<std::mutex> lock(mutex_);
      current_ = job;
      generation_.fetch_add(1, std::memory_order_release);
    }
    if (sleepers_.load(std::memory_order_acquire) > 0) wake_.notify_all();
    job->work();
    for (int spins = 0; job->done.load(std::memory_order_acquire) < job->count; ++spins) {
      if (spins > 1000) std::this_thread::yield();
    }
  }

 private:
  HelperPool() : spin_(std::chrono::microseconds(spin_microseconds())) {}

  void grow(int64_t helpers) {
    if (static_cast<int64_t>(started_.load(std::memory_order_acquire)) >= helpers) return;
    std::lock_guard<std::mutex> lock(grow_mutex_);
    while (static_cast<int64_t>(started_.load()) < helpers) {
      std::thread([this] { loop(); }).detach();
      started_.fetch_add(1, std::memory_order_release);
    }
  }

  void loop() {
    uint64_t seen = generation_.load(std::memory_order_acquire);
    for (;;) {
      wait_for_new(seen);
      std::shared_ptr<PieceJob> job;
      {
        std::lock_guard<std::mutex> lock(mutex_);
        job = current_;
        seen = generation_.load(std::memory_order_acquire);
      }
      if (job) job->work();
    }
  }

  // Returns once the generation differs from `seen`: polling for `spin_`, then asleep.
  void wait_for_new(uint64_t seen) {
    const auto until = std::chrono::steady_clock::now() + spin_;
    for (int checks = 0; generation_.load(std::memory_order_acquire) == seen; ++checks) {
      if ((checks & 63) == 63 && std::chrono::steady_clock::now() >= until) {
        std::unique_lock<std::mutex> lock(mutex_);
        sleepers_.fetch_add(1, std::memory_order_acq_rel);
        wake_.wait(lock, [&] { return generation_.load(std::memory_order_acquire) != seen; });
        sleepers_.fetch_sub(1, std::memory_order_acq_rel);
        return;
      }
#if defined(__x86_64__) || defined(__i386__)
      __builtin_ia32_pause();
#endif
    }
  }

  const std::chrono::steady_clock::duration spin_;
  std::mutex mutex_, grow_mutex_;
  std::condition_variable wake_;
  std::shared_ptr<PieceJob> current_;
  std::atomic<uint64_t> generation_{0};
  std::atomic<int> sleepers_{0}, started_{0};
};

// Runs body(p) for p in [0, count): the calling thread and up to count - 1 helpers take piece
// numbers from a shared counter until none are left (as many helpers as XLA's pool has
// threads besides the caller's: the cores the process may use). Which thread runs a piece
// changes nothing (each writes only its own outputs); the caller returns once every piece is
// done, and never waits for a helper to start, so a busy or absent helper only costs the
// parallelism.
template <typename Body>
void run_pieces(xla::ffi::ThreadPool* pool, int64_t count, const Body& body) {
  if (count <= 1 || pool == nullptr || pool->num_threads() <= 1) {
    for (int64_t p = 0; p < count; ++p) body(p);
    return;
  }
  auto job = std::make_shared<PieceJob>();
  job->count = count;
  job->body = &body;
  job->call = [](const void* b, int64_t p) { (*static_cast<const Body*>(b))(p); };
  const int64_t helpers = std::min<int64_t>(count, pool->num_threads()) - 1;
  if (use_xla_pool()) {
    for (int64_t t = 0; t < helpers; ++t) pool->Schedule([job] { job->work(); });
    job->work();
    for (int spins = 0; job->done.load(std::memory_order_acquire) < count; ++spins) {
      if (spins > 1000) std::this_thread::yield();
    }
    return;
  }
  HelperPool::get().run(job, helpers);
}

}  // namespace jaxgran

#endif  // JAXGRAN_PIECES_H_
