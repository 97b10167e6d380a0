// The thread split shared by jaxgran's native kernels (hertz_pairs.cc, integrate.cc):
// `run_pieces` runs the pieces of one call on the threads of `Workers` (jaxgran's own team of
// helpers where one was started, else XLA's intra-op pool); and `in_place`.
#ifndef JAXGRAN_PIECES_H_
#define JAXGRAN_PIECES_H_

#include <algorithm>
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <cstdint>
#include <functional>
#include <memory>
#include <mutex>
#include <system_error>
#include <thread>
#if defined(__linux__)
#include <pthread.h>
#endif
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace jaxgran {

// The operand's values in the result's buffer where XLA did not alias the two: the kernels
// that update an array in place (the drift's state, the pair springs) ask for the alias
// (`input_output_aliases` on the Python side), and a caller that does not still gets the
// right results.
inline void in_place(const xla::ffi::Buffer<xla::ffi::F64>& operand,
                     xla::ffi::ResultBuffer<xla::ffi::F64>& result) {
  if (operand.typed_data() != result->typed_data())
    std::copy(operand.typed_data(), operand.typed_data() + operand.element_count(),
              result->typed_data());
}

// The pieces of one phase: piece numbers from `next` until none are left, each counted in
// `done` once run.
template <typename Body>
void take_pieces(std::atomic<int64_t>& next, std::atomic<int64_t>& done, int64_t count,
                 const Body& body) {
  for (int64_t p; (p = next.fetch_add(1)) < count;) {
    body(p);
    done.fetch_add(1, std::memory_order_release);
  }
}

// A spin-wait's pause: it leaves the core's resources to the other hardware thread, where
// two share a core (a cloud machine's vCPUs may be the two threads of one core).
inline void cpu_relax() {
#if defined(__x86_64__) || defined(__i386__)
  __builtin_ia32_pause();
#elif defined(__aarch64__)
  asm volatile("yield");
#endif
}

// Until `done` reaches `count` (spinning, then yielding).
inline void await_pieces(const std::atomic<int64_t>& done, int64_t count) {
  for (int spins = 0; done.load(std::memory_order_acquire) < count; ++spins) {
    cpu_relax();
    if (spins > 1000) std::this_thread::yield();
  }
}

// jaxgran's own helper threads: `helpers` threads that wait for a job, run it once, and wait
// for the next. Started once per process by `JaxgranStartTeam` (`process.threads` does so
// where it gives XLA's CPU runtime a single thread: the XLA program then never moves between
// threads, and the kernels' pieces run on the helpers). A job is run by each helper at most
// once; one caller at a time has the team (a second caller meanwhile gets no helpers and runs
// its pieces itself: the same results, as a piece's result does not depend on its thread).
class Team {
 public:
  // (as many helpers as the system lets it start, up to `helpers`: a thread that cannot be
  // started ends the list, and the caller sees the count in `helpers()`)
  explicit Team(int64_t helpers) {
    try {
      for (int64_t t = 0; t < helpers; ++t) {
        threads_.emplace_back([this, t] { serve(t); });
#if defined(__linux__)
        // named here, not by the helper itself: the name is there (`top -H`, /proc) once the
        // team exists, however late the helper first runs on a loaded machine
        pthread_setname_np(threads_.back().native_handle(), "jaxgran-team");
#endif
      }
    } catch (const std::system_error&) {
    }
  }
  int64_t helpers() const { return static_cast<int64_t>(threads_.size()); }
  // In a child process made by fork() the helpers do not exist, and one of them may have held
  // `mutex_` at the fork: the child's calls then run their pieces themselves, without
  // touching the mutex (`pthread_atfork` handler in `JaxgranStartTeam`). Same pieces, same bits.
  std::atomic<bool> forked{false};
  // How many hand-offs found the team busy with another caller (`JaxgranTeamRefusals`).
  std::atomic<int64_t> refusals{0};
  // How long a helper keeps looking for the next job before it sleeps (a wake-up costs
  // microseconds, as much as a short piece): set by `JaxgranTeamSpin`
  std::atomic<int64_t> spin_us{50};

  // Hands `job` to the first `wanted` helpers (the others let it pass: a call of fewer
  // pieces than the team has threads wakes no more of them than it has pieces for); false
  // (nothing handed) where another caller has the team.
  bool start(std::shared_ptr<const std::function<void()>> job, int64_t wanted) {
    if (forked.load(std::memory_order_relaxed)) return false;
    if (busy_.exchange(true, std::memory_order_acquire)) {
      refusals.fetch_add(1, std::memory_order_relaxed);
      return false;
    }
    std::lock_guard<std::mutex> lock(mutex_);
    job_ = std::move(job);
    wanted_.store(wanted, std::memory_order_relaxed);  // (published by the generation's store)
    generation_.fetch_add(1, std::memory_order_release);
    if (sleepers_ > 0) wake_.notify_all();
    return true;
  }
  // The caller is done with the team (its job's pieces are all done).
  void finish() { busy_.store(false, std::memory_order_release); }

 private:
  // Helper number `index` (0, 1, ...): runs each job it is among the `wanted` of.
  void serve(int64_t index) {
    uint64_t seen = 0;
    for (;;) {
      const auto until =
          std::chrono::steady_clock::now() + std::chrono::microseconds(spin_us.load());
      for (int polls = 0;; ++polls) {
        const uint64_t now = generation_.load(std::memory_order_acquire);
        // a job that does not want this helper passes it without the mutex
        if (now != seen && index >= wanted_.load(std::memory_order_relaxed)) seen = now;
        if (now != seen) break;
        cpu_relax();
        if ((polls & 63) == 63 && std::chrono::steady_clock::now() > until) break;
      }
      std::shared_ptr<const std::function<void()>> job;
      {
        std::unique_lock<std::mutex> lock(mutex_);
        ++sleepers_;
        wake_.wait(lock, [&] { return generation_.load(std::memory_order_acquire) != seen; });
        --sleepers_;
        seen = generation_.load(std::memory_order_acquire);
        if (index < wanted_.load(std::memory_order_relaxed)) job = job_;
      }
      if (job) (*job)();
    }
  }
  std::vector<std::thread> threads_;
  std::mutex mutex_;
  std::condition_variable wake_;
  std::atomic<uint64_t> generation_{0};
  std::shared_ptr<const std::function<void()>> job_;
  int64_t sleepers_ = 0;
  std::atomic<int64_t> wanted_{0};
  std::atomic<bool> busy_{false};
};

// The process's team, null until started (one per library: an inline function's static).
inline std::atomic<Team*>& team_slot() {
  static std::atomic<Team*> team{nullptr};
  return team;
}

// The threads a kernel's pieces run on: the team where one was started, else XLA's pool.
class Workers {
 public:
  explicit Workers(xla::ffi::ThreadPool* pool)
      : pool_(pool), team_(team_slot().load(std::memory_order_acquire)) {}
  // the threads a call may use, the caller's included: one piece per thread by default
  int64_t num_threads() const {
    if (team_ != nullptr) return team_->helpers() + 1;
    return pool_ != nullptr ? std::max<int64_t>(1, pool_->num_threads()) : 1;
  }
  // `work` on the calling thread and on up to count - 1 other threads: the team's first
  // helpers (each finds the pieces left, if any), or tasks of XLA's pool.
  template <typename Work>
  void hand_off(int64_t count, const Work& work) {
    if (team_ != nullptr) {
      const bool started =
          team_->start(std::make_shared<const std::function<void()>>(work), count - 1);
      work();
      if (started) team_->finish();
      return;
    }
    if (pool_ != nullptr) {
      const int64_t helpers = std::min<int64_t>(count, pool_->num_threads()) - 1;
      for (int64_t t = 0; t < helpers; ++t) pool_->Schedule([work] { work(); });
    }
    work();
  }

 private:
  xla::ffi::ThreadPool* pool_;
  Team* team_;
};

// Runs body(p) for p in [0, count): the calling thread and the other threads of `pool` (the
// team's helpers, or up to count - 1 tasks on XLA's pool) take piece numbers from a shared
// counter until none are left. Which thread runs a
// piece changes nothing (each writes only its own outputs); the caller returns once every
// piece is done. A task that starts late finds no piece and touches nothing of the caller's
// (the counters live in a shared_ptr), and the caller never waits for a task to start, so a
// busy or absent pool only costs the parallelism.
template <typename Body>
void run_pieces(Workers* pool, int64_t count, const Body& body) {
  if (count <= 1 || pool->num_threads() <= 1) {
    for (int64_t p = 0; p < count; ++p) body(p);
    return;
  }
  struct Counters {
    std::atomic<int64_t> next{0}, done{0};
  };
  auto counters = std::make_shared<Counters>();
  const Body* shared_body = &body;
  pool->hand_off(count, [counters, shared_body, count]() {
    take_pieces(counters->next, counters->done, count, *shared_body);
  });
  await_pieces(counters->done, count);
}

// Runs first(p) for p in [0, count), then, once every one of those is done, second(p) for p
// in [0, count), with one hand-off to the other threads for both (a wake-up of a sleeping
// thread costs microseconds, as much as a short phase): each thread takes phase-one pieces while there
// are any, waits until all are done, then takes phase-two pieces. The same guarantees as
// `run_pieces`: which thread runs a piece changes nothing, a late task finds no piece and
// touches nothing of the caller's, and the caller returns once every piece of both phases
// is done.
template <typename First, typename Second>
void run_two_phases(Workers* pool, int64_t count, const First& first,
                    const Second& second) {
  if (count <= 1 || pool->num_threads() <= 1) {
    for (int64_t p = 0; p < count; ++p) first(p);
    for (int64_t p = 0; p < count; ++p) second(p);
    return;
  }
  struct Counters {
    std::atomic<int64_t> next_first{0}, done_first{0}, next_second{0}, done_second{0};
  };
  auto counters = std::make_shared<Counters>();
  const First* first_body = &first;
  const Second* second_body = &second;
  pool->hand_off(count, [counters, first_body, second_body, count]() {
    take_pieces(counters->next_first, counters->done_first, count, *first_body);
    // (a late task sees every phase-one piece done and no phase-two piece left)
    await_pieces(counters->done_first, count);
    take_pieces(counters->next_second, counters->done_second, count, *second_body);
  });
  await_pieces(counters->done_second, count);
}

}  // namespace jaxgran

#endif  // JAXGRAN_PIECES_H_
