// The thread split shared by jaxgran's native kernels (hertz_pairs.cc, integrate.cc):
// `run_pieces` runs the pieces of one call on XLA's intra-op pool; and `in_place`.
#ifndef JAXGRAN_PIECES_H_
#define JAXGRAN_PIECES_H_

#include <algorithm>
#include <atomic>
#include <cstdint>
#include <memory>
#include <thread>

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

// Until `done` reaches `count` (spinning, then yielding).
inline void await_pieces(const std::atomic<int64_t>& done, int64_t count) {
  for (int spins = 0; done.load(std::memory_order_acquire) < count; ++spins) {
    if (spins > 1000) std::this_thread::yield();
  }
}

// `work` on the calling thread and on up to count - 1 tasks of the pool.
template <typename Work>
void hand_off(xla::ffi::ThreadPool* pool, int64_t count, const Work& work) {
  const int64_t helpers = std::min<int64_t>(count, pool->num_threads()) - 1;
  for (int64_t t = 0; t < helpers; ++t) pool->Schedule([work] { work(); });
  work();
}

// Runs body(p) for p in [0, count): the calling thread and up to count - 1 tasks on XLA's
// pool take piece numbers from a shared counter until none are left. Which thread runs a
// piece changes nothing (each writes only its own outputs); the caller returns once every
// piece is done. A task that starts late finds no piece and touches nothing of the caller's
// (the counters live in a shared_ptr), and the caller never waits for a task to start, so a
// busy or absent pool only costs the parallelism.
template <typename Body>
void run_pieces(xla::ffi::ThreadPool* pool, int64_t count, const Body& body) {
  if (count <= 1 || pool == nullptr) {
    for (int64_t p = 0; p < count; ++p) body(p);
    return;
  }
  struct Counters {
    std::atomic<int64_t> next{0}, done{0};
  };
  auto counters = std::make_shared<Counters>();
  const Body* shared_body = &body;
  hand_off(pool, count, [counters, shared_body, count]() {
    take_pieces(counters->next, counters->done, count, *shared_body);
  });
  await_pieces(counters->done, count);
}

// Runs first(p) for p in [0, count), then, once every one of those is done, second(p) for p
// in [0, count), with one hand-off to the pool for both (a wake-up of the pool's threads costs
// microseconds, as much as a short phase): each thread takes phase-one pieces while there
// are any, waits until all are done, then takes phase-two pieces. The same guarantees as
// `run_pieces`: which thread runs a piece changes nothing, a late task finds no piece and
// touches nothing of the caller's, and the caller returns once every piece of both phases
// is done.
template <typename First, typename Second>
void run_two_phases(xla::ffi::ThreadPool* pool, int64_t count, const First& first,
                    const Second& second) {
  if (count <= 1 || pool == nullptr) {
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
  hand_off(pool, count, [counters, first_body, second_body, count]() {
    take_pieces(counters->next_first, counters->done_first, count, *first_body);
    // (a late task sees every phase-one piece done and no phase-two piece left)
    await_pieces(counters->done_first, count);
    take_pieces(counters->next_second, counters->done_second, count, *second_body);
  });
  await_pieces(counters->done_second, count);
}

}  // namespace jaxgran

#endif  // JAXGRAN_PIECES_H_
