// jaxgran's native CPU kernels, XLA FFI custom calls (Python side in jaxgran/core/native.py, which
// compiles this file): the grain-pair contact forces of one step in one pass over the half
// list (`JaxgranGrainForces`), their vjp (`JaxgranGrainForcesVjp`, the backward pass of
// jax.grad), the half list itself at a rebuild (`JaxgranHalfList`, further down), and where
// its pairs were in the old list (`JaxgranSpringSlots`). All take leading batch dimensions
// (jax.vmap, "broadcast_all").
//
// The same law as jaxgran/core/contact.py (`hertz_history`, LAMMPS `gran/hertz/history`,
// dampflag = 1), written once more as one loop because XLA's CPU compiler splits the JAX law
// into about 20 loops over the pair slots that each re-read the gathered inputs. Every line
// below mirrors a line of `hertz_history` and `forces.grain_forces`; the tests compare the two
// to rounding. GPUs use the JAX law.
//
// With del = x_i - x_j (minimum image), r = |del|, vr = v_i - v_j, spins w about z:
//   xi        = r_i + r_j - r                                 contact iff xi > 0
//   polyhertz = sqrt(xi r_i r_j / (r_i + r_j))
//   ccel      = polyhertz (k_n xi / r - m_eff gamma_n (vr . del) / r^2)       F_n = ccel del
//   vtr       = vr - del (vr . del) / r^2 + (r_i w_i + r_j w_j) / r (del_y, -del_x)
//   s        += vtr dt ;  s -= del (s . del) / r^2
//   F_t       = -polyhertz (k_t s + m_eff gamma_t vtr), capped at mu |F_n|
//   torque_i  = r_i t, torque_j = r_j t, t = (del_y F_t,x - del_x F_t,y) / r
// Force +F on i, -F on j; rows >= n_mobile (walls, padding) receive nothing.
//
// Threads: the pair slots are cut into P contiguous pieces (P = the threads of XLA's intra-op
// pool, fewer on short lists: `Split`); each piece runs the law over its slots and scatters
// into a private per-particle buffer (only the rows between its pairs' least and largest
// index, zeroed and summed), then the buffers are summed in piece order, split by particle rows. No atomics and no split that depends on timing: the result is a function of
// P only (bit-identical from run to run at one thread count; P = 1 is the serial code).

#include <algorithm>
#include <atomic>
#include <climits>
#include <cmath>
#include <cstdint>
#include <memory>
#include <thread>
#include <vector>

#include "pieces.h"
#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

using jaxgran::in_place;
using jaxgran::run_pieces;
using jaxgran::Workers;
using jaxgran::run_two_phases;

// How a loop over K slots is cut into pieces: piece p holds [begin(p), end(p)), boundaries
// on multiples of 64 slots (the half list's alignment: whole cache lines, and the same
// vectorized body for every piece). The cuts are placed within the first `total` slots (the
// filled ones: `filled_end`) and the last piece also takes the empty tail up to `slots`, so
// that the split, and with it every bit of the result, does not depend on the list's
// capacity (a scan's members share one, grown by any member's overflow).
struct Split {
  int64_t pieces, size, total, slots;
  int64_t begin(int64_t p) const { return std::min(total, p * size); }
  int64_t end(int64_t p) const {
    return p == pieces - 1 ? slots : std::min(total, (p + 1) * size);
  }
  // one past piece p's last filled slot: the slots after it (the last piece's, beyond the
  // list's filled part) hold no pair, and the law gives them zeros
  int64_t filled_end(int64_t p) const { return std::min(end(p), total); }
};

// `requested` pieces (0: one per thread of the pool), at most one per `min_slots` of the
// `total` filled slots, over `slots` slots in all.
Split split_slots(int64_t total, int64_t slots, int64_t pool_threads, int64_t requested,
                  int64_t min_slots) {
  int64_t pieces = requested > 0 ? requested : std::max<int64_t>(1, pool_threads);
  pieces = std::min(pieces, std::max<int64_t>(1, total / std::max<int64_t>(1, min_slots)));
  const int64_t align = 64;
  const int64_t size = ((total + pieces - 1) / pieces + align - 1) / align * align;
  return Split{pieces, std::max<int64_t>(size, 1), total, slots};
}

// One past the last slot that holds a pair (both indices particles, as `law_loop` reads
// them): the filled part of a list, whatever its capacity.
int64_t filled_end(const int32_t* pi, const int32_t* pj, int64_t n, int64_t k_total) {
  int64_t k = k_total;
  while (k > 0 && !(pi[k - 1] >= 0 && pi[k - 1] < n && pj[k - 1] >= 0 && pj[k - 1] < n)) --k;
  return k;
}

// The split of one member's pair list (pi, pj: [K] of N particles) over `pool_threads`.
Split member_split(const int32_t* pi, const int32_t* pj, int64_t n, int64_t k_total,
                   int64_t pool_threads, int64_t requested, int64_t min_slots) {
  return split_slots(filled_end(pi, pj, n, k_total), k_total, pool_threads, requested,
                     min_slots);
}

// Rows [begin, end) of `rows` rows cut into `pieces` contiguous ranges (for the reductions).
inline int64_t row_begin(int64_t rows, int64_t pieces, int64_t p) {
  return rows * p / pieces;
}

struct Law {
  double kn, kt, gamma_n, gamma_t, mu, dt, lx, ly, inv_lx, inv_ly;
};

// What the law gives for one pair: force on i, torque per radius, updated spring.
struct PairOut {
  double fx, fy, t, sx, sy;
};

// Per-pair law: inputs of slot k (and its spring sx, sy from the last step).
// Branch-free (selects only; the two options are template arguments) so that the compiler can
// vectorize the loop over slots. no-trapping-math, here and in law_loop (as in the vjp below):
// under trapping math GCC does not evaluate both sides of a floating-point select, so without
// AVX-512's masked operations (AVX2) it left the loop scalar. The values are the same; only
// the FP exception flags, which nothing reads, may differ.
template <bool periodic_y, bool update_spring>
__attribute__((optimize("no-trapping-math"), always_inline)) inline PairOut pair_law(const Law& law, double dx, double dy, double vrx, double vry, double wi,
                        double wj, double ri, double rj, double meff, double reduced,
                        bool cand, double sx, double sy) {
  // minimum image: x always, y for periodic_y boxes (round half to even, like jnp.round;
  // times 1/lx instead of / lx: the same integer unless |dx| is within an ulp of lx/2, which
  // no candidate pair comes near)
  dx = dx - law.lx * std::nearbyint(dx * law.inv_lx);
  if constexpr (periodic_y) dy = dy - law.ly * std::nearbyint(dy * law.inv_ly);

  double rsq = dx * dx + dy * dy;
  const double radsum = ri + rj;
  const bool touching = cand && (rsq < radsum * radsum);
  rsq = touching ? rsq : 1.0;
  const double r = std::sqrt(rsq);
  const double rinv = 1.0 / r;
  const double rsqinv = rinv * rinv;
  const double overlap = touching ? radsum - r : 0.0;

  // relative velocity: normal and tangential parts, spins with full radii
  const double vnnr = vrx * dx + vry * dy;
  const double vtx = vrx - dx * vnnr * rsqinv;
  const double vty = vry - dy * vnnr * rsqinv;
  const double wr = (ri * wi + rj * wj) * rinv;
  const double vtrx = vtx + dy * wr;
  const double vtry = vty - dx * wr;

  // normal force: polyhertz (k_n xi - m_eff gamma_n v_n) along del
  const double polyhertz = touching ? std::sqrt(overlap * reduced) : 0.0;
  const double damp = meff * law.gamma_n * vnnr * rsqinv;
  const double ccel = polyhertz * (law.kn * overlap * rinv - damp);

  // spring: accumulate the slip, then project onto the tangent
  if constexpr (update_spring) {
    sx = sx + vtrx * law.dt;
    sy = sy + vtry * law.dt;
  }
  const bool has_spring = sx * sx + sy * sy != 0.0;
  if constexpr (update_spring) {
    const double rsht = (sx * dx + sy * dy) * rsqinv;
    sx = sx - rsht * dx;
    sy = sy - rsht * dy;
  }

  // tangential force, capped at mu |F_n| (compared squared, as in contact.py)
  const double damp_t = meff * law.gamma_t;
  double fsx = -polyhertz * (law.kt * sx + damp_t * vtrx);
  double fsy = -polyhertz * (law.kt * sy + damp_t * vtry);
  const double fs_sq = fsx * fsx + fsy * fsy;
  const double fn = law.mu * std::fabs(ccel * r);
  const bool sliding = fs_sq > fn * fn;
  const double ratio = fn * (1.0 / std::sqrt(sliding ? fs_sq : 1.0));
  const double slip = meff * (law.gamma_t / law.kt);
  const double slipx = slip * vtrx;
  const double slipy = slip * vtry;
  const bool rescale = sliding && has_spring;
  sx = rescale ? ratio * (sx + slipx) - slipx : sx;
  sy = rescale ? ratio * (sy + slipy) - slipy : sy;
  const double scale = sliding ? (has_spring ? ratio : 0.0) : 1.0;
  fsx = fsx * scale;
  fsy = fsy * scale;

  return PairOut{touching ? dx * ccel + fsx : 0.0, touching ? dy * ccel + fsy : 0.0,
                 touching ? rinv * (dy * fsx - dx * fsy) : 0.0, touching ? sx : 0.0,
                 touching ? sy : 0.0};
}

// The law over slots [k_begin, k_end) into per-slot results, the springs [2, K] updated in
// place (each slot's from its own). Everything the loop touches is a restrict parameter (GCC
// trusts restrict on parameters only) and the loop stores nothing into the particles, so it
// vectorizes (AVX-512 gathers for the particle data).
template <bool periodic_y, bool update_spring>
__attribute__((optimize("no-trapping-math"))) void law_loop(const Law& law, const double* __restrict x, const double* __restrict v,
              const double* __restrict w, const int32_t* __restrict pi,
              const int32_t* __restrict pj,
              const double* __restrict rad_i, const double* __restrict rad_j,
              const double* __restrict meff, const double* __restrict red,
              double* __restrict spring, double* __restrict pair_fx, double* __restrict pair_fy,
              double* __restrict pair_t, int64_t n, int64_t k_total, int64_t k_begin,
              int64_t k_end, int64_t out_offset) {
  // (pair_fx, pair_fy, pair_t hold slots from out_offset on)
  const int32_t last = static_cast<int32_t>(n - 1);
  for (int64_t k = k_begin; k < k_end; ++k) {
    // a slot holds a pair iff both indices are particles (`ContactLists.candidate`, as
    // neighbors._pair_constants defines it; reading that bool array defeats vectorization);
    // empty slots hold N, clipped to N - 1 like jnp.take(mode="clip")
    const bool cand = (pi[k] <= last) & (pj[k] <= last);
    const int32_t i = pi[k] < 0 ? 0 : (pi[k] > last ? last : pi[k]);
    const int32_t j = pj[k] < 0 ? 0 : (pj[k] > last ? last : pj[k]);
    const PairOut out = pair_law<periodic_y, update_spring>(
        law, x[2 * i] - x[2 * j], x[2 * i + 1] - x[2 * j + 1], v[2 * i] - v[2 * j],
        v[2 * i + 1] - v[2 * j + 1], w[i], w[j], rad_i[k], rad_j[k], meff[k], red[k],
        cand, spring[k], spring[k_total + k]);
    spring[k] = out.sx;
    spring[k_total + k] = out.sy;
    pair_fx[k - out_offset] = out.fx;
    pair_fy[k - out_offset] = out.fy;
    pair_t[k - out_offset] = out.t;
  }
}

// Scatter of slots [k_begin, k_end) with mode="drop": only mobile rows receive force and
// torque. (Summing the sorted i side in registers was slower: its branch is unpredictable.)
// f [n_mobile, 2] and tq [n_mobile] (stride 2 and 1) or one [n_mobile, 3] buffer (f = buffer,
// tq = buffer + 2, stride 3).
inline void scatter_pairs(const int32_t* __restrict pi, const int32_t* __restrict pj,
                          const double* __restrict pair_fx, const double* __restrict pair_fy,
                          const double* __restrict pair_t, double* __restrict f,
                          double* __restrict tq,
                          int64_t f_stride, int64_t t_stride, int64_t n_mobile,
                          int64_t k_begin, int64_t k_end, int64_t out_offset) {
  // (pair_fx, pair_fy, pair_t hold slots from out_offset on)
  for (int64_t k = k_begin; k < k_end; ++k) {
    const int64_t si = pi[k], sj = pj[k];
    if (si >= 0 && si < n_mobile) {
      f[f_stride * si] += pair_fx[k - out_offset];
      f[f_stride * si + 1] += pair_fy[k - out_offset];
      tq[t_stride * si] += pair_t[k - out_offset];
    }
    if (sj >= 0 && sj < n_mobile) {
      f[f_stride * sj] -= pair_fx[k - out_offset];
      f[f_stride * sj + 1] -= pair_fy[k - out_offset];
      tq[t_stride * sj] += pair_t[k - out_offset];
    }
  }
}

// Slots per block of the law and its scatter (`grain_forces_one`): three results of 8 bytes
// per slot, 12 kB a block, well inside a core's L1.
constexpr int64_t kLawBlock = 512;

// The forces of one member (see GrainForcesImpl for the layouts), in `split.pieces` pieces
// on `pool`.
void grain_forces_one(const double* __restrict x, const double* __restrict v,
                      const double* __restrict w, const int32_t* __restrict pi, const int32_t* __restrict pj,
                      const double* __restrict rad_i, const double* __restrict rad_j,
                      const double* __restrict meff, const double* __restrict red,
                      const double* __restrict r, const double* __restrict s,
                      double* __restrict f, double* __restrict tq, double* __restrict sp,
                      int64_t n, int64_t k_total, int64_t n_mobile, bool periodic_y,
                      bool update_spring, const Split& split, Workers* pool) {
  // x, v [N, 2], w [N], pair slots [K], r (radii) [n_mobile], s (scalars) [8]; out: f
  // [n_mobile, 2], tq [n_mobile]; sp [2, K] the springs, in (the last step's) and out
  const Law law{s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], 1.0 / s[6], 1.0 / s[7]};

  static thread_local std::vector<double> scratch;
  const int64_t pieces = split.pieces;
  const size_t private_size = pieces > 1 ? 3 * static_cast<size_t>(n_mobile) : 0;
  scratch.resize((pieces - 1) * private_size);
  // [pieces - 1, n_mobile, 3] where pieces > 1: the buffers of pieces 1, 2, ... (piece 0
  // scatters into the outputs)
  double* __restrict own = scratch.data();
  auto loop = periodic_y ? (update_spring ? law_loop<true, true> : law_loop<true, false>)
                         : (update_spring ? law_loop<false, true> : law_loop<false, false>);
  // slots [k0, k1): the law into per-slot results (no stores to particles: vectorizable),
  // spring histories per slot (each piece writes its own slots), then their scatter into
  // fo, to (strides fs, ts), a block of slots at a time: the block's results stay in the
  // thread's L1 (over the whole list they went out to L2 or L3 and back). The same per-slot
  // values, scattered in the same order: the same bits as one pass of each.
  auto law_and_scatter_slots = [&](int64_t k0, int64_t k1, double* fo, double* to, int64_t fs,
                                   int64_t ts) {
    alignas(64) double block[3 * kLawBlock];
    for (int64_t b = k0; b < k1; b += kLawBlock) {
      const int64_t e = std::min(b + kLawBlock, k1);
      loop(law, x, v, w, pi, pj, rad_i, rad_j, meff, red, sp, block, block + kLawBlock,
           block + 2 * kLawBlock, n, k_total, b, e, b);
      scatter_pairs(pi, pj, block, block + kLawBlock, block + 2 * kLawBlock, fo, to, fs, ts,
                    n_mobile, b, e, b);
    }
  };

  // the law over the filled slots only: an empty slot's spring is zero, as the law gives it
  // (no pair, no contact), and it adds nothing to any particle
  const int64_t filled = split.total;
  std::fill(sp + filled, sp + k_total, 0.0);
  std::fill(sp + k_total + filled, sp + 2 * k_total, 0.0);
  if (pieces == 1) {  // the serial kernel: scatter straight into the outputs
    for (int64_t m = 0; m < 2 * n_mobile; ++m) f[m] = 0.0;
    for (int64_t m = 0; m < n_mobile; ++m) tq[m] = 0.0;
    law_and_scatter_slots(0, filled, f, tq, 2, 1);
    // torque_i = r_i t: summed per particle, times its radius once
    for (int64_t m = 0; m < n_mobile; ++m) tq[m] *= r[m];
    return;
  }
  // each piece: its slots' law, scattered into its own [n_mobile, 3] buffer, piece 0 into
  // the outputs themselves (as the serial kernel does); then (phase two) the other pieces'
  // buffers added in piece order, rows split over the pool.
  // Each piece zeros and fills only the rows its slots touch, [lo, hi): from the least to the
  // largest index of its pairs (slots are sorted by i and j < i, and with rows in spatial
  // order a piece's partners lie mostly near its own rows: 80% of all rows at two pieces on
  // dense packings). A row outside a piece's range gets nothing from it, so the sum skips it
  // there: the same bits as summing its zeros (a sum from +0.0 never becomes -0.0). For the
  // same reason piece 0's sums, made from +0.0 in the outputs, are the bits its buffer added
  // to zeros gave; phase two zeros the rows outside piece 0's range.
  static thread_local std::vector<int64_t> ranges;
  ranges.assign(2 * pieces, 0);
  int64_t* __restrict range = ranges.data();
  auto law_and_scatter = [&](int64_t p) {
    const int64_t k0 = split.begin(p), k1 = split.filled_end(p);
    int64_t lo = n_mobile, hi = n_mobile;
    if (k1 > k0) {  // (both sides of every slot: no reliance on the list's order)
      int32_t least = pi[k0], most = pi[k0];
      for (int64_t k = k0; k < k1; ++k) {
        const int32_t a = pi[k] < pj[k] ? pi[k] : pj[k], b = pi[k] < pj[k] ? pj[k] : pi[k];
        least = a < least ? a : least;
        most = b > most ? b : most;
      }
      lo = std::clamp<int64_t>(least, 0, n_mobile);
      hi = std::clamp<int64_t>(static_cast<int64_t>(most) + 1, lo, n_mobile);
    }
    range[2 * p] = lo;
    range[2 * p + 1] = hi;
    if (p == 0) {
      for (int64_t m = 2 * lo; m < 2 * hi; ++m) f[m] = 0.0;
      for (int64_t m = lo; m < hi; ++m) tq[m] = 0.0;
      law_and_scatter_slots(k0, k1, f, tq, 2, 1);
      return;
    }
    double* buffer = own + (p - 1) * private_size;
    for (int64_t m = 3 * lo; m < 3 * hi; ++m) buffer[m] = 0.0;
    law_and_scatter_slots(k0, k1, buffer, buffer + 2, 3, 3);
  };
  run_two_phases(pool, pieces, law_and_scatter, [&](int64_t p) {
    // rows [m0, m1): zeros outside piece 0's range, then each later piece's buffer added
    // over the rows of its range, in piece order (a row's sum is the same sequence of
    // additions from +0.0 as a loop over the pieces per row; the loops over whole ranges have
    // no branch and vectorize)
    const int64_t m0 = row_begin(n_mobile, pieces, p), m1 = row_begin(n_mobile, pieces, p + 1);
    const int64_t first_lo = std::clamp(range[0], m0, m1);
    const int64_t first_hi = std::clamp(range[1], first_lo, m1);
    for (int64_t m = 2 * m0; m < 2 * first_lo; ++m) f[m] = 0.0;
    for (int64_t m = 2 * first_hi; m < 2 * m1; ++m) f[m] = 0.0;
    for (int64_t m = m0; m < first_lo; ++m) tq[m] = 0.0;
    for (int64_t m = first_hi; m < m1; ++m) tq[m] = 0.0;
    for (int64_t q = 1; q < pieces; ++q) {
      const double* __restrict b = own + (q - 1) * private_size;
      const int64_t a = std::max(m0, range[2 * q]), e = std::min(m1, range[2 * q + 1]);
      for (int64_t m = a; m < e; ++m) {
        f[2 * m] += b[3 * m];
        f[2 * m + 1] += b[3 * m + 1];
        tq[m] += b[3 * m + 2];
      }
    }
    for (int64_t m = m0; m < m1; ++m) tq[m] *= r[m];
  });
}

ffi::Error GrainForcesImpl(ffi::ThreadPool xla_pool,
                           ffi::Buffer<ffi::F64> position,   // [N, 2]
                           ffi::Buffer<ffi::F64> velocity,   // [N, 2]
                           ffi::Buffer<ffi::F64> spin,       // [N]
                           ffi::Buffer<ffi::F64> spring,     // [2, K]
                           ffi::Buffer<ffi::S32> pair_i,     // [K]
                           ffi::Buffer<ffi::S32> pair_j,     // [K]
                           ffi::Buffer<ffi::F64> radius_i,   // [K]
                           ffi::Buffer<ffi::F64> radius_j,   // [K]
                           ffi::Buffer<ffi::F64> m_eff,      // [K]
                           ffi::Buffer<ffi::F64> reduced,    // [K]
                           ffi::Buffer<ffi::F64> radius,     // [N] (or [n_mobile])
                           ffi::Buffer<ffi::F64> scalars,    // [8] kn kt gn gt mu dt lx ly
                           ffi::ResultBuffer<ffi::F64> force,       // [n_mobile, 2]
                           ffi::ResultBuffer<ffi::F64> torque,      // [n_mobile]
                           ffi::ResultBuffer<ffi::F64> spring_out,  // [2, K]
                           int64_t periodic_y, int64_t update_spring, int64_t pieces,
                           int64_t min_slots) {
  Workers pool(&xla_pool);  // jaxgran's team where one was started, else XLA's pool
  // one member, or a batch under jax.vmap (vmap_method="broadcast_all": every operand gets
  // the same leading batch dimensions), each member split over the pool (pieces: 0 for one
  // per thread of the pool, at most one per min_slots slots)
  // the radii of every row (the first n_mobile are read): the whole array, so that a scan
  // of steps does not slice it anew at every step (XLA does not hoist the slice)
  const int64_t n = spin.dimensions().back();
  const int64_t k_total = pair_i.dimensions().back();
  const int64_t n_mobile = torque->dimensions().back();
  const int64_t radius_rows = radius.dimensions().back();
  if (n < 1) return ffi::Error::InvalidArgument("jaxgran native kernel: no particles");
  if (radius_rows < n_mobile)
    return ffi::Error::InvalidArgument("jaxgran native kernel: fewer radii than mobile rows");
  const int64_t batch = spin.element_count() / n;
  in_place(spring, spring_out);  // the springs are updated in place
  for (int64_t b = 0; b < batch; ++b) {
    const Split split = member_split(pair_i.typed_data() + b * k_total,
                                     pair_j.typed_data() + b * k_total, n, k_total,
                                     pool.num_threads(), pieces, min_slots);
    grain_forces_one(position.typed_data() + b * 2 * n, velocity.typed_data() + b * 2 * n,
                     spin.typed_data() + b * n, pair_i.typed_data() + b * k_total, pair_j.typed_data() + b * k_total,
                     radius_i.typed_data() + b * k_total, radius_j.typed_data() + b * k_total,
                     m_eff.typed_data() + b * k_total, reduced.typed_data() + b * k_total,
                     radius.typed_data() + b * radius_rows, scalars.typed_data() + b * 8,
                     force->typed_data() + b * 2 * n_mobile,
                     torque->typed_data() + b * n_mobile,
                     spring_out->typed_data() + b * 2 * k_total, n, k_total, n_mobile,
                     periodic_y != 0, update_spring != 0, split, &pool);
  }
  return ffi::Error::Success();
}

// ---------------------------------------------------------------------------------------
// The vjp of JaxgranGrainForces (`JaxgranGrainForcesVjp`): given the forward's inputs and the
// cotangents of its outputs (force, torque, spring), the cotangents of its float inputs, as
// jax.vjp of `forces.jax_grain_forces` gives them (the tests compare the two to rounding).
// Reverse mode by hand: each pair's forward is recomputed (nothing is stored between the two
// passes), then walked backwards; each block of adjoint lines is headed by the forward line
// it differentiates. Branches are the forward's: the derivative is that of the branch taken,
// as jnp.where gives (none through the conditions). With g_v the cotangent of v, backwards:
//   outputs where(touching, ., 0)     cotangents reach only the pairs that touch
//   F = del ccel + F_t                g_del += g_F ccel, g_ccel = g_F . del, g_F_t = g_F
//   t = (del_y F_t,x - del_x F_t,y) / r                          (torque per radius)
//   F_t = scale F_t0                  scale = ratio sliding with a spring, 0 sliding
//                                     without, 1 sticking: g_ratio only in the first case
//   s_out = ratio (s + slip) - slip   where rescaled, else s;  slip = m_eff gamma_t vtr / k_t
//   ratio = mu |ccel r| / |F_t0|      (where sliding; d|a|/da = +1 at 0, as JAX's abs)
//   F_t0 = -polyhertz (k_t s + m_eff gamma_t vtr)
//   s = s1 - del (s1 . del) / r^2, s1 = s0 + vtr dt    (update_spring; else s = s0)
//   ccel = polyhertz (k_n xi / r - m_eff gamma_n vnnr / r^2),  polyhertz = sqrt(xi R*)
//   vtr = vr - del vnnr / r^2 + (r_i w_i + r_j w_j) / r (del_y, -del_x),  vnnr = vr . del
//   xi = r_i + r_j - r, r = sqrt(del . del),  del = x_i - x_j - L round((x_i - x_j) / L)
// then the transpose of the gathers (scatters into particles) and of the force scatter (a
// gather of the particles' cotangents). The sums run in the forward's order, not JAX's
// transpose's: the results agree with JAX's to rounding, not bit for bit.

// Cotangents of one pair's inputs, and the forward torque per radius (for the radius
// cotangent of torque = r_m sum t).
struct PairGrad {
  double dx, dy, vrx, vry, wi, wj;       // gathered differences and spins
  double ri, rj, meff, red, sx, sy;      // per-slot inputs and the incoming spring
  double kn, kt, gamma_n, gamma_t, mu, dt, lx, ly;  // the scalars (summed over pairs)
  double t;                              // forward: torque per radius
};

// Per-pair adjoint of pair_law: the same inputs plus the cotangents of its outputs (force on
// i gfx, gfy; torque per radius gt; spring gsx, gsy). Branch-free like pair_law (bitwise `&`
// for the conditions, selects only). no-trapping-math, here and in law_vjp_loop only (the
// forward kernel is compiled as before): under trapping math GCC does not evaluate both
// sides of a floating-point select, and without AVX-512's masks the loop did not vectorize
// at all (the kernel 1.5x slower on an AVX2 CPU). The values are the same; only the FP
// exception flags, which nothing reads, may differ.
template <bool periodic_y, bool update_spring>
__attribute__((optimize("no-trapping-math"), always_inline)) inline PairGrad pair_law_vjp(
    const Law& law, double dx, double dy, double vrx, double vry, double wi, double wj,
    double ri, double rj, double meff, double reduced, bool cand, double sx0, double sy0,
    double gfx, double gfy, double gt, double gsx, double gsy) {
  // ---- forward, as pair_law, keeping the intermediates the adjoint needs
  const double image_x = std::nearbyint(dx * law.inv_lx);
  dx = dx - law.lx * image_x;
  double image_y = 0.0;
  if constexpr (periodic_y) {
    image_y = std::nearbyint(dy * law.inv_ly);
    dy = dy - law.ly * image_y;
  }
  double rsq = dx * dx + dy * dy;
  const double radsum = ri + rj;
  const bool touching = cand & (rsq < radsum * radsum);
  rsq = touching ? rsq : 1.0;
  const double r = std::sqrt(rsq);
  const double rinv = 1.0 / r;
  const double rsqinv = rinv * rinv;
  const double overlap = touching ? radsum - r : 0.0;
  const double vnnr = vrx * dx + vry * dy;
  const double vtx = vrx - dx * vnnr * rsqinv;
  const double vty = vry - dy * vnnr * rsqinv;
  const double spin_sum = ri * wi + rj * wj;
  const double wr = spin_sum * rinv;
  const double vtrx = vtx + dy * wr;
  const double vtry = vty - dx * wr;
  // the safe argument of contact.py: sqrt(1) where not touching, so its adjoint stays finite
  const double root = std::sqrt(touching ? overlap * reduced : 1.0);
  const double polyhertz = touching ? root : 0.0;
  const double damp = meff * law.gamma_n * vnnr * rsqinv;
  const double bracket = law.kn * overlap * rinv - damp;
  const double ccel = polyhertz * bracket;
  double s1x = sx0, s1y = sy0;  // after the slip is accumulated
  if constexpr (update_spring) {
    s1x = sx0 + vtrx * law.dt;
    s1y = sy0 + vtry * law.dt;
  }
  const bool has_spring = s1x * s1x + s1y * s1y != 0.0;
  double s2x = s1x, s2y = s1y, s_dot_del = 0.0, rsht = 0.0;  // after the projection
  if constexpr (update_spring) {
    s_dot_del = s1x * dx + s1y * dy;
    rsht = s_dot_del * rsqinv;
    s2x = s1x - rsht * dx;
    s2y = s1y - rsht * dy;
  }
  const double damp_t = meff * law.gamma_t;
  const double elastic_x = law.kt * s2x + damp_t * vtrx;
  const double elastic_y = law.kt * s2y + damp_t * vtry;
  const double fsx = -polyhertz * elastic_x;
  const double fsy = -polyhertz * elastic_y;
  const double fs_sq = fsx * fsx + fsy * fsy;
  const double normal = ccel * r;
  const double fn = law.mu * std::fabs(normal);
  const bool sliding = fs_sq > fn * fn;
  const double cap_arg = sliding ? fs_sq : 1.0;
  const double inv_fs = 1.0 / std::sqrt(cap_arg);
  const double ratio = fn * inv_fs;
  const double gt_over_kt = law.gamma_t / law.kt;
  const double slip = meff * gt_over_kt;
  const double slipx = slip * vtrx;
  const double slipy = slip * vtry;
  const bool rescale = sliding & has_spring;
  const double scale = sliding ? (has_spring ? ratio : 0.0) : 1.0;
  const double fs2x = fsx * scale;
  const double fs2y = fsy * scale;
  const double t = touching ? rinv * (dy * fs2x - dx * fs2y) : 0.0;

  // ---- backward, from the outputs up
  // outputs = where(touching, ., 0): nothing flows into a pair that does not touch (every
  // intermediate above is finite there, so the zeros stay zeros)
  gfx = touching ? gfx : 0.0;
  gfy = touching ? gfy : 0.0;
  gt = touching ? gt : 0.0;
  gsx = touching ? gsx : 0.0;
  gsy = touching ? gsy : 0.0;
  // F = del ccel + fs2
  double g_dx = gfx * ccel, g_dy = gfy * ccel;
  double g_ccel = gfx * dx + gfy * dy;
  double g_fs2x = gfx, g_fs2y = gfy;
  // t = rinv (dy fs2x - dx fs2y)
  double g_rinv = gt * (dy * fs2x - dx * fs2y);
  const double gt_rinv = gt * rinv;
  g_dy += gt_rinv * fs2x;
  g_dx -= gt_rinv * fs2y;
  g_fs2x += gt_rinv * dy;
  g_fs2y -= gt_rinv * dx;
  // fs2 = fs scale
  double g_fsx = g_fs2x * scale, g_fsy = g_fs2y * scale;
  const double g_scale = g_fs2x * fsx + g_fs2y * fsy;
  // scale = ratio where rescale (sliding with a spring), else a constant;
  // s_out = rescale ? ratio (s2 + slip) - slip : s2
  const double g_ratio = rescale ? g_scale + gsx * (s2x + slipx) + gsy * (s2y + slipy) : 0.0;
  double g_s2x = rescale ? gsx * ratio : gsx;
  double g_s2y = rescale ? gsy * ratio : gsy;
  const double g_slipx = rescale ? gsx * ratio - gsx : 0.0;
  const double g_slipy = rescale ? gsy * ratio - gsy : 0.0;
  // slip_{x,y} = slip vtr_{x,y}, slip = meff (gamma_t / kt)
  double g_vtrx = g_slipx * slip, g_vtry = g_slipy * slip;
  const double g_slip = g_slipx * vtrx + g_slipy * vtry;
  double g_meff = g_slip * gt_over_kt;
  const double g_gt_over_kt = g_slip * meff;
  double g_gamma_t = g_gt_over_kt / law.kt;
  double g_kt = -g_gt_over_kt * law.gamma_t / (law.kt * law.kt);
  // ratio = fn inv_fs, inv_fs = cap_arg^(-1/2): d inv_fs / d cap_arg = -inv_fs / (2 cap_arg)
  const double g_fn = g_ratio * inv_fs;
  const double g_cap_arg = g_ratio * fn * (-0.5 * (inv_fs / cap_arg));
  // cap_arg = sliding ? fs_sq : 1
  const double g_fs_sq = sliding ? g_cap_arg : 0.0;
  // fn = mu |normal|, normal = ccel r (d|a|/da = +1 at a = 0, as JAX's abs)
  const double g_mu = g_fn * std::fabs(normal);
  const double g_normal = normal >= 0.0 ? g_fn * law.mu : -(g_fn * law.mu);
  g_ccel += g_normal * r;
  double g_r = g_normal * ccel;
  // fs_sq = fsx^2 + fsy^2
  g_fsx += 2.0 * fsx * g_fs_sq;
  g_fsy += 2.0 * fsy * g_fs_sq;
  // fs = -polyhertz elastic, elastic = kt s2 + damp_t vtr
  double g_polyhertz = -(g_fsx * elastic_x + g_fsy * elastic_y);
  const double g_elastic_x = -polyhertz * g_fsx, g_elastic_y = -polyhertz * g_fsy;
  g_kt += g_elastic_x * s2x + g_elastic_y * s2y;
  g_s2x += g_elastic_x * law.kt;
  g_s2y += g_elastic_y * law.kt;
  const double g_damp_t = g_elastic_x * vtrx + g_elastic_y * vtry;
  g_vtrx += g_elastic_x * damp_t;
  g_vtry += g_elastic_y * damp_t;
  // damp_t = meff gamma_t
  g_meff += g_damp_t * law.gamma_t;
  g_gamma_t += g_damp_t * meff;
  // s2 = s1 - rsht del, rsht = (s1 . del) rsqinv (update_spring), else s2 = s1
  double g_s1x = g_s2x, g_s1y = g_s2y, g_rsqinv = 0.0;
  if constexpr (update_spring) {
    const double g_rsht = -(g_s2x * dx + g_s2y * dy);
    g_dx -= g_s2x * rsht;
    g_dy -= g_s2y * rsht;
    const double g_s_dot_del = g_rsht * rsqinv;
    g_rsqinv += g_rsht * s_dot_del;
    g_s1x += g_s_dot_del * dx;
    g_s1y += g_s_dot_del * dy;
    g_dx += g_s_dot_del * s1x;
    g_dy += g_s_dot_del * s1y;
  }
  // s1 = s0 + vtr dt (update_spring), else s1 = s0
  double g_dt = 0.0;
  if constexpr (update_spring) {
    g_vtrx += g_s1x * law.dt;
    g_vtry += g_s1y * law.dt;
    g_dt = g_s1x * vtrx + g_s1y * vtry;
  }
  // ccel = polyhertz bracket, bracket = kn overlap rinv - damp
  g_polyhertz += g_ccel * bracket;
  const double g_bracket = g_ccel * polyhertz;
  const double g_kn = g_bracket * overlap * rinv;
  double g_overlap = g_bracket * law.kn * rinv;
  g_rinv += g_bracket * law.kn * overlap;
  // damp = meff gamma_n vnnr rsqinv
  const double g_damp = -g_bracket;
  g_meff += g_damp * law.gamma_n * vnnr * rsqinv;
  const double g_gamma_n = g_damp * meff * vnnr * rsqinv;
  double g_vnnr = g_damp * meff * law.gamma_n * rsqinv;
  g_rsqinv += g_damp * meff * law.gamma_n * vnnr;
  // polyhertz = touching ? root : 0, root = sqrt(touching ? overlap reduced : 1)
  const double g_root = touching ? g_polyhertz : 0.0;
  const double g_root_arg = g_root * (0.5 / root);
  g_overlap += touching ? g_root_arg * reduced : 0.0;
  const double g_reduced = touching ? g_root_arg * overlap : 0.0;
  // vtr = vt + wr (dy, -dx)
  const double g_vtx = g_vtrx, g_vty = g_vtry;
  g_dy += g_vtrx * wr;
  g_dx -= g_vtry * wr;
  const double g_wr = g_vtrx * dy - g_vtry * dx;
  // wr = (ri wi + rj wj) rinv
  const double g_spin_sum = g_wr * rinv;
  g_rinv += g_wr * spin_sum;
  double g_ri = g_spin_sum * wi, g_rj = g_spin_sum * wj;
  const double g_wi = g_spin_sum * ri, g_wj = g_spin_sum * rj;
  // vt = vr - del vnnr rsqinv
  double g_vrx = g_vtx, g_vry = g_vty;
  const double g_projection = -(g_vtx * dx + g_vty * dy);
  g_dx -= g_vtx * vnnr * rsqinv;
  g_dy -= g_vty * vnnr * rsqinv;
  g_vnnr += g_projection * rsqinv;
  g_rsqinv += g_projection * vnnr;
  // vnnr = vr . del
  g_vrx += g_vnnr * dx;
  g_vry += g_vnnr * dy;
  g_dx += g_vnnr * vrx;
  g_dy += g_vnnr * vry;
  // overlap = touching ? radsum - r : 0 (radsum = ri + rj; the contact test has no gradient)
  g_overlap = touching ? g_overlap : 0.0;
  g_ri += g_overlap;
  g_rj += g_overlap;
  g_r -= g_overlap;
  // rsqinv = rinv^2, rinv = 1 / r, r = sqrt(rsq)
  g_rinv += 2.0 * rinv * g_rsqinv;
  g_r -= g_rinv * (rinv * rinv);
  // rsq = touching ? dx^2 + dy^2 : 1
  const double g_rsq = touching ? g_r * (0.5 / r) : 0.0;
  g_dx += 2.0 * dx * g_rsq;
  g_dy += 2.0 * dy * g_rsq;
  // minimum image: del = d - L round(d / L), round has derivative 0
  const double g_lx = -(g_dx * image_x);
  const double g_ly = periodic_y ? -(g_dy * image_y) : 0.0;

  return PairGrad{g_dx, g_dy, g_vrx, g_vry, g_wi, g_wj,
                  g_ri, g_rj, g_meff, g_reduced, g_s1x, g_s1y,
                  g_kn, g_kt, g_gamma_n, g_gamma_t, g_mu, g_dt, g_lx, g_ly, t};
}

// The adjoint over `count` slots into per-slot cotangents: with `indexed`, those listed in
// `slots` (the ones that may touch, see touching_slots), else `first .. first + count` (no
// stores into particles, so it vectorizes, as law_loop); the per-slot inputs' cotangents
// written directly, the scalars' summed. `g_particle` is [3, N]: the cotangents of force x, y
// and of r_m t (torque / r_m times r_m) per particle, 0 on rows >= n_mobile (the forward's
// scatter drops those).
template <bool periodic_y, bool update_spring, bool indexed>
__attribute__((optimize("no-trapping-math"))) void law_vjp_loop(
    const Law& law, const double* __restrict x, const double* __restrict v,
    const double* __restrict w, const int32_t* __restrict pi, const int32_t* __restrict pj,
    const double* __restrict rad_i, const double* __restrict rad_j,
    const double* __restrict meff, const double* __restrict red,
    const double* __restrict spring_in, const double* __restrict g_particle,
    const double* __restrict g_spring_out, double* __restrict g_spring_in,
    double* __restrict g_rad_i, double* __restrict g_rad_j, double* __restrict g_meff,
    double* __restrict g_red, double* __restrict pair_g, double* __restrict g_scalars,
    int64_t n, int64_t k_total, const int32_t* __restrict slots, int64_t first,
    int64_t count) {
  const int32_t last = static_cast<int32_t>(n - 1);
  const double* __restrict gpx = g_particle;
  const double* __restrict gpy = g_particle + n;
  const double* __restrict gpt = g_particle + 2 * n;
  // pair_g: [7, K] the cotangents of dx, dy, vrx, vry, wi, wj and the forward t, scattered
  // into the particles by the caller
  double* __restrict o_dx = pair_g;
  double* __restrict o_dy = pair_g + k_total;
  double* __restrict o_vrx = pair_g + 2 * k_total;
  double* __restrict o_vry = pair_g + 3 * k_total;
  double* __restrict o_wi = pair_g + 4 * k_total;
  double* __restrict o_wj = pair_g + 5 * k_total;
  double* __restrict o_t = pair_g + 6 * k_total;
  double s_kn = 0.0, s_kt = 0.0, s_gn = 0.0, s_gt = 0.0, s_mu = 0.0, s_dt = 0.0, s_lx = 0.0,
         s_ly = 0.0;
  // (the sums reorder freely: a vectorized reduction, rounding-level differences only)
  // (the slots are distinct: the stores indexed by k do not collide)
#pragma omp simd reduction(+ : s_kn, s_kt, s_gn, s_gt, s_mu, s_dt, s_lx, s_ly)
  for (int64_t c = 0; c < count; ++c) {
    const int64_t k = indexed ? slots[c] : first + c;
    const bool cand = (pi[k] <= last) & (pj[k] <= last);
    const int32_t i = pi[k] < 0 ? 0 : (pi[k] > last ? last : pi[k]);
    const int32_t j = pj[k] < 0 ? 0 : (pj[k] > last ? last : pj[k]);
    // transpose of the scatter: +F on i, -F on j; t on both, times each one's radius
    const double gfx = gpx[i] - gpx[j];
    const double gfy = gpy[i] - gpy[j];
    const double gt = gpt[i] + gpt[j];
    const PairGrad g = pair_law_vjp<periodic_y, update_spring>(
        law, x[2 * i] - x[2 * j], x[2 * i + 1] - x[2 * j + 1], v[2 * i] - v[2 * j],
        v[2 * i + 1] - v[2 * j + 1], w[i], w[j], rad_i[k], rad_j[k], meff[k], red[k], cand,
        spring_in[k], spring_in[k_total + k], gfx, gfy, gt, g_spring_out[k],
        g_spring_out[k_total + k]);
    o_dx[k] = g.dx;
    o_dy[k] = g.dy;
    o_vrx[k] = g.vrx;
    o_vry[k] = g.vry;
    o_wi[k] = g.wi;
    o_wj[k] = g.wj;
    o_t[k] = g.t;
    g_spring_in[k] = g.sx;
    g_spring_in[k_total + k] = g.sy;
    g_rad_i[k] = g.ri;
    g_rad_j[k] = g.rj;
    g_meff[k] = g.meff;
    g_red[k] = g.red;
    s_kn += g.kn;
    s_kt += g.kt;
    s_gn += g.gamma_n;
    s_gt += g.gamma_t;
    s_mu += g.mu;
    s_dt += g.dt;
    s_lx += g.lx;
    s_ly += g.ly;
  }
  g_scalars[0] = s_kn;
  g_scalars[1] = s_kt;
  g_scalars[2] = s_gn;
  g_scalars[3] = s_gt;
  g_scalars[4] = s_mu;
  g_scalars[5] = s_dt;
  g_scalars[6] = s_lx;
  g_scalars[7] = s_ly;
}

// The slots of [k_begin, k_end) whose pair may touch, in order, into `slots`; returns their
// count. Only those get a nonzero cotangent (the adjoint's outputs are where(touching, ., 0)),
// and after a rebuild with a skin most candidate pairs do not touch. The test is the law's
// (minimum image, rsq < (r_i + r_j)^2) with a margin of 1e-9 relative, so that a contraction
// into fused multiply-adds here and not in the law cannot drop a pair: a slot let through
// that does not touch gets zeros from the adjoint. Two passes: a vectorized flag per slot,
// then the compaction. `flags` holds k_end - k_begin bytes.
template <bool periodic_y>
int64_t touching_slots(const Law& law, const double* __restrict x,
                       const int32_t* __restrict pi, const int32_t* __restrict pj,
                       const double* __restrict rad_i, const double* __restrict rad_j,
                       int64_t n, int64_t k_begin, int64_t k_end, uint8_t* __restrict flags,
                       int32_t* __restrict slots) {
  const int32_t last = static_cast<int32_t>(n - 1);
#pragma omp simd
  for (int64_t k = k_begin; k < k_end; ++k) {
    const bool cand = (pi[k] <= last) & (pj[k] <= last);
    const int32_t i = pi[k] < 0 ? 0 : (pi[k] > last ? last : pi[k]);
    const int32_t j = pj[k] < 0 ? 0 : (pj[k] > last ? last : pj[k]);
    double dx = x[2 * i] - x[2 * j], dy = x[2 * i + 1] - x[2 * j + 1];
    dx = dx - law.lx * std::nearbyint(dx * law.inv_lx);
    if constexpr (periodic_y) dy = dy - law.ly * std::nearbyint(dy * law.inv_ly);
    const double radsum = rad_i[k] + rad_j[k];
    flags[k - k_begin] = cand & (dx * dx + dy * dy < radsum * radsum * (1.0 + 1e-9));
  }
  int64_t count = 0;
  for (int64_t k = k_begin; k < k_end; ++k) {
    slots[count] = static_cast<int32_t>(k);
    count += flags[k - k_begin];
  }
  return count;
}

// Step 3 of the vjp for the `count` slots listed in `slots`: the per-slot cotangents `pair_g`
// [7, K] scattered into `acc` [N, 6] (see grain_forces_vjp_one).
inline void scatter_pair_cotangents(const double* __restrict pair_g,
                                    const int32_t* __restrict pi,
                                    const int32_t* __restrict pj, double* __restrict acc,
                                    int64_t n, int64_t k_total,
                                    const int32_t* __restrict slots, int64_t count) {
  const double* __restrict p_dx = pair_g;
  const double* __restrict p_dy = pair_g + k_total;
  const double* __restrict p_vrx = pair_g + 2 * k_total;
  const double* __restrict p_vry = pair_g + 3 * k_total;
  const double* __restrict p_wi = pair_g + 4 * k_total;
  const double* __restrict p_wj = pair_g + 5 * k_total;
  const double* __restrict p_t = pair_g + 6 * k_total;
  const int64_t last = n - 1;
  for (int64_t c = 0; c < count; ++c) {
    const int64_t k = slots[c];
    const int64_t si = pi[k], sj = pj[k];
    // (empty slots clip both sides to N - 1 and add zeros there)
    double* a = acc + 6 * (si < 0 ? 0 : (si > last ? last : si));
    double* b = acc + 6 * (sj < 0 ? 0 : (sj > last ? last : sj));
    a[0] += p_dx[k];
    a[1] += p_dy[k];
    a[2] += p_vrx[k];
    a[3] += p_vry[k];
    a[4] += p_wi[k];
    a[5] += p_t[k];
    b[0] -= p_dx[k];
    b[1] -= p_dy[k];
    b[2] -= p_vrx[k];
    b[3] -= p_vry[k];
    b[4] += p_wj[k];
    b[5] += p_t[k];
  }
}

// Rows [m_begin, m_end) of the accumulated [N, 6] into the particle cotangents.
inline void copy_out_cotangents(const double* __restrict acc, const double* __restrict g_tq,
                                double* __restrict g_x, double* __restrict g_v,
                                double* __restrict g_w, double* __restrict g_r, int64_t n,
                                int64_t n_mobile, int64_t m_begin, int64_t m_end) {
  for (int64_t m = m_begin; m < m_end; ++m) {
    g_x[2 * m] = acc[6 * m];
    g_x[2 * m + 1] = acc[6 * m + 1];
    g_v[2 * m] = acc[6 * m + 2];
    g_v[2 * m + 1] = acc[6 * m + 3];
    g_w[m] = acc[6 * m + 4];
    if (m < n_mobile) g_r[m] = g_tq[m] * acc[6 * m + 5];
  }
}

// The pieces' private [N, 6] rows and scalar sums (a thread's own, reused between calls).
std::vector<double>& vjp_piece_buffers() {
  static thread_local std::vector<double> buffers;
  return buffers;
}

// The vjp of one member (layouts as grain_forces_one; the g_ arrays are the cotangents of the
// array of the same name: g_f [n_mobile, 2], g_tq [n_mobile], g_sp [2, K] in; g_x, g_v [N, 2],
// g_w [N], g_spring [2, K], g_rad_i, g_rad_j, g_meff, g_red [K], g_r [n_mobile], g_s [8] out).
void grain_forces_vjp_one(const double* __restrict x, const double* __restrict v,
                          const double* __restrict w, const double* __restrict spring_in,
                          const int32_t* __restrict pi, const int32_t* __restrict pj,
                          const double* __restrict rad_i, const double* __restrict rad_j,
                          const double* __restrict meff, const double* __restrict red,
                          const double* __restrict r, const double* __restrict s,
                          const double* __restrict g_f, const double* __restrict g_tq,
                          const double* __restrict g_sp, double* __restrict g_x,
                          double* __restrict g_v, double* __restrict g_w,
                          double* __restrict g_spring, double* __restrict g_rad_i,
                          double* __restrict g_rad_j, double* __restrict g_meff,
                          double* __restrict g_red, double* __restrict g_r,
                          double* __restrict g_s, int64_t n, int64_t k_total,
                          int64_t n_mobile, bool periodic_y, bool update_spring,
                          const Split& split, int64_t dense_percent,
                          Workers* pool) {
  const Law law{s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], 1.0 / s[6], 1.0 / s[7]};

  // 1. per-particle output cotangents as gathers will read them: [3, N], zero beyond
  //    n_mobile (the forward drops those rows). torque_m = r_m sum t: g(sum t)_m = r_m g_tq_m.
  static thread_local std::vector<double> scratch;
  scratch.resize(9 * static_cast<size_t>(n) + 7 * static_cast<size_t>(k_total));
  double* __restrict g_particle = scratch.data();
  double* __restrict pair_g = g_particle + 3 * n;
  double* __restrict acc = pair_g + 7 * k_total;  // [N, 6], step 3
  for (int64_t m = 0; m < n; ++m) {
    const bool mobile = m < n_mobile;
    g_particle[m] = mobile ? g_f[2 * m] : 0.0;
    g_particle[n + m] = mobile ? g_f[2 * m + 1] : 0.0;
    g_particle[2 * n + m] = mobile ? g_tq[m] * r[m] : 0.0;
  }

  // 2. the per-pair adjoint into per-slot cotangents, and 3. the transpose of the gathers
  //    (jnp.take(mode="clip")): del = x_i - x_j, vr = v_i - v_j scatter +/- into both
  //    particles, walls included (their positions move the forces on grains); spins enter
  //    per side; and the forward torque per radius summed per particle for g_r (torque =
  //    r_m sum t; only mobile rows are read back). Accumulated in one [N, 6] row per
  //    particle, copied out after: one cache line per side of a pair instead of four arrays
  //    (1.1x faster for the whole kernel). In pieces: each piece its slots, its own [N, 6]
  //    and its own scalar sums, summed in piece order after. Only the slots that touch get
  //    nonzero cotangents, and only they are scattered: the law runs on a list of them where
  //    at most `dense_percent` of a piece's slots touch, on the whole piece where more do
  //    (then the list's gathers and scatters cost more than the slots they skip).
  auto listed = periodic_y ? (update_spring ? law_vjp_loop<true, true, true>
                                            : law_vjp_loop<true, false, true>)
                           : (update_spring ? law_vjp_loop<false, true, true>
                                            : law_vjp_loop<false, false, true>);
  auto ranged = periodic_y ? (update_spring ? law_vjp_loop<true, true, false>
                                            : law_vjp_loop<true, false, false>)
                           : (update_spring ? law_vjp_loop<false, true, false>
                                            : law_vjp_loop<false, false, false>);
  auto touching = periodic_y ? touching_slots<true> : touching_slots<false>;
  const int64_t pieces = split.pieces;
  const size_t acc_size = 6 * static_cast<size_t>(n) + 8;  // [N, 6] and the 8 scalar sums
  std::vector<double>& extra = vjp_piece_buffers();
  if (pieces > 1) extra.resize(pieces * acc_size);
  // the slots after the list's filled part hold no pair: zero cotangents
  for (double* out : {g_spring, g_spring + k_total, g_rad_i, g_rad_j, g_meff, g_red}) {
    std::fill(out + split.total, out + k_total, 0.0);
  }
  auto piece = [&](int64_t p) {
    const int64_t k0 = split.begin(p), k1 = split.filled_end(p);
    double* __restrict own = pieces > 1 ? extra.data() + p * acc_size : acc;
    double* __restrict own_s = pieces > 1 ? own + 6 * n : g_s;
    // the slots that touch (a thread's own buffers: one piece at a time per thread)
    static thread_local std::vector<uint8_t> flags;
    static thread_local std::vector<int32_t> slots;
    flags.resize(std::max<int64_t>(k1 - k0, 1));
    slots.resize(std::max<int64_t>(k1 - k0, 1));
    const int64_t count = touching(law, x, pi, pj, rad_i, rad_j, n, k0, k1, flags.data(),
                                   slots.data());
    if (100 * count > dense_percent * (k1 - k0)) {
      ranged(law, x, v, w, pi, pj, rad_i, rad_j, meff, red, spring_in, g_particle, g_sp,
             g_spring, g_rad_i, g_rad_j, g_meff, g_red, pair_g, own_s, n, k_total, nullptr,
             k0, k1 - k0);
    } else {
      for (double* out : {g_spring, g_spring + k_total, g_rad_i, g_rad_j, g_meff, g_red}) {
        std::fill(out + k0, out + k1, 0.0);
      }
      listed(law, x, v, w, pi, pj, rad_i, rad_j, meff, red, spring_in, g_particle, g_sp,
             g_spring, g_rad_i, g_rad_j, g_meff, g_red, pair_g, own_s, n, k_total,
             slots.data(), 0, count);
    }
    for (int64_t m = 0; m < 6 * n; ++m) own[m] = 0.0;
    scatter_pair_cotangents(pair_g, pi, pj, own, n, k_total, slots.data(), count);
  };
  if (pieces == 1) {
    piece(0);
    copy_out_cotangents(acc, g_tq, g_x, g_v, g_w, g_r, n, n_mobile, 0, n);
    return;
  }
  // then (phase two, the same hand-off to the pool) the pieces' rows summed in piece order
  // (into the first piece's), rows split over the pool
  run_two_phases(pool, pieces, piece, [&](int64_t p) {
    const int64_t m0 = row_begin(n, pieces, p), m1 = row_begin(n, pieces, p + 1);
    double* __restrict total = extra.data();
    for (int64_t q = 1; q < pieces; ++q) {
      const double* __restrict part = extra.data() + q * acc_size;
      for (int64_t m = 6 * m0; m < 6 * m1; ++m) total[m] += part[m];
    }
    copy_out_cotangents(total, g_tq, g_x, g_v, g_w, g_r, n, n_mobile, m0, m1);
  });
  for (int64_t c = 0; c < 8; ++c) {
    double sum = 0.0;
    for (int64_t q = 0; q < pieces; ++q) sum += extra[q * acc_size + 6 * n + c];
    g_s[c] = sum;
  }
}

ffi::Error GrainForcesVjpImpl(ffi::ThreadPool xla_pool,
                              ffi::Buffer<ffi::F64> position,   // [N, 2]
                              ffi::Buffer<ffi::F64> velocity,   // [N, 2]
                              ffi::Buffer<ffi::F64> spin,       // [N]
                              ffi::Buffer<ffi::F64> spring,     // [2, K]
                              ffi::Buffer<ffi::S32> pair_i,     // [K]
                              ffi::Buffer<ffi::S32> pair_j,     // [K]
                              ffi::Buffer<ffi::F64> radius_i,   // [K]
                              ffi::Buffer<ffi::F64> radius_j,   // [K]
                              ffi::Buffer<ffi::F64> m_eff,      // [K]
                              ffi::Buffer<ffi::F64> reduced,    // [K]
                              ffi::Buffer<ffi::F64> radius,     // [n_mobile]
                              ffi::Buffer<ffi::F64> scalars,    // [8] kn kt gn gt mu dt lx ly
                              ffi::Buffer<ffi::F64> g_force,    // [n_mobile, 2]
                              ffi::Buffer<ffi::F64> g_torque,   // [n_mobile]
                              ffi::Buffer<ffi::F64> g_spring_out,  // [2, K]
                              ffi::ResultBuffer<ffi::F64> g_position,  // [N, 2]
                              ffi::ResultBuffer<ffi::F64> g_velocity,  // [N, 2]
                              ffi::ResultBuffer<ffi::F64> g_spin,      // [N]
                              ffi::ResultBuffer<ffi::F64> g_spring,    // [2, K]
                              ffi::ResultBuffer<ffi::F64> g_radius_i,  // [K]
                              ffi::ResultBuffer<ffi::F64> g_radius_j,  // [K]
                              ffi::ResultBuffer<ffi::F64> g_m_eff,     // [K]
                              ffi::ResultBuffer<ffi::F64> g_reduced,   // [K]
                              ffi::ResultBuffer<ffi::F64> g_radius,    // [n_mobile]
                              ffi::ResultBuffer<ffi::F64> g_scalars,   // [8]
                              int64_t periodic_y, int64_t update_spring, int64_t pieces,
                              int64_t min_slots, int64_t dense_percent) {
  Workers pool(&xla_pool);  // jaxgran's team where one was started, else XLA's pool
  // one member, or a batch under jax.vmap ("broadcast_all", as GrainForcesImpl), each member
  // split over the pool as GrainForcesImpl's
  const int64_t n = spin.dimensions().back();
  const int64_t k_total = pair_i.dimensions().back();
  const int64_t n_mobile = radius.dimensions().back();
  if (n < 1) return ffi::Error::InvalidArgument("jaxgran native kernel: no particles");
  const int64_t batch = spin.element_count() / n;
  for (int64_t b = 0; b < batch; ++b) {
    const int64_t bn = b * n, bk = b * k_total, bm = b * n_mobile;
    const Split split = member_split(pair_i.typed_data() + bk, pair_j.typed_data() + bk, n,
                                     k_total, pool.num_threads(), pieces, min_slots);
    grain_forces_vjp_one(
        position.typed_data() + 2 * bn, velocity.typed_data() + 2 * bn, spin.typed_data() + bn,
        spring.typed_data() + 2 * bk, pair_i.typed_data() + bk, pair_j.typed_data() + bk,
        radius_i.typed_data() + bk, radius_j.typed_data() + bk, m_eff.typed_data() + bk,
        reduced.typed_data() + bk, radius.typed_data() + bm, scalars.typed_data() + b * 8,
        g_force.typed_data() + 2 * bm, g_torque.typed_data() + bm,
        g_spring_out.typed_data() + 2 * bk, g_position->typed_data() + 2 * bn,
        g_velocity->typed_data() + 2 * bn, g_spin->typed_data() + bn,
        g_spring->typed_data() + 2 * bk, g_radius_i->typed_data() + bk,
        g_radius_j->typed_data() + bk, g_m_eff->typed_data() + bk,
        g_reduced->typed_data() + bk, g_radius->typed_data() + bm,
        g_scalars->typed_data() + b * 8, n, k_total, n_mobile, periodic_y != 0,
        update_spring != 0, split, dense_percent, &pool);
  }
  return ffi::Error::Success();
}

// ---------------------------------------------------------------------------------------
// The grain half list at a rebuild (what neighbors.rebuild builds with jax-md on other
// platforms): every pair (i, j), j < i, within its own cutoff r_i + r_j + skin, wall-wall and
// same-dumbbell pairs excluded, in order of i, from a cell list with cells at least
// 2 r_max + skin wide. Distances use the minimum image exactly as neighbors.minimum_image
// does, so the pair set is the one jax-md's list gives after `_within_pair_cutoff`.

// The half list of one member (see HalfListImpl for the layouts); the search over rows in
// `pieces` pieces on `pool`, the pairs in the same order whatever the count.
void half_list_one(const double* x, const double* r, const double* s, int32_t* out_i,
                   int32_t* out_j, int32_t* count, int64_t n, int64_t capacity,
                   int64_t n_disks, int64_t n_mobile, bool periodic_y, int64_t pieces,
                   Workers* pool) {
  // x [N, 2], r (radii) [N], s (scalars) [5]; out: out_i, out_j [capacity], count []
  const double lx = s[0], ly = s[1], y_low = s[2], skin = s[3], cell_size = s[4];
  const double quarter_lx = 0.25 * lx, quarter_ly = 0.25 * ly;

  // cells: nx x ny, at least cell_size wide; x periodic, y periodic or clamped (clamping keeps
  // any two points closer than a cell in the same or adjacent cells)
  const int64_t nx = std::max<int64_t>(1, static_cast<int64_t>(lx / cell_size));
  const int64_t ny = std::max<int64_t>(1, static_cast<int64_t>(ly / cell_size));
  std::vector<int64_t> cell_of(n), start(nx * ny + 1, 0), members(n);
  std::vector<int32_t> cell_x(n), cell_y(n);
  for (int64_t p = 0; p < n; ++p) {
    // std::fmod (exact) only outside the box: inside it, it is the identity, and the call
    // was a third of the search's time
    const double px = x[2 * p];
    double bx = px >= 0.0 && px < lx ? px : std::fmod(px, lx);
    if (bx < 0) bx += lx;
    double by = x[2 * p + 1] - y_low;
    if (periodic_y) {
      by = by >= 0.0 && by < ly ? by : std::fmod(by, ly);
      if (by < 0) by += ly;
    }
    const int64_t cx = std::clamp<int64_t>(static_cast<int64_t>(bx / lx * nx), 0, nx - 1);
    const int64_t cy = std::clamp<int64_t>(static_cast<int64_t>(by / ly * ny), 0, ny - 1);
    cell_of[p] = cy * nx + cx;
    cell_x[p] = static_cast<int32_t>(cx);
    cell_y[p] = static_cast<int32_t>(cy);
    ++start[cell_of[p] + 1];
  }
  for (int64_t c = 0; c < nx * ny; ++c) start[c + 1] += start[c];
  {
    std::vector<int64_t> fill(start.begin(), start.end() - 1);
    for (int64_t p = 0; p < n; ++p) members[fill[cell_of[p]]++] = p;
  }

  auto excluded = [&](int64_t i, int64_t j) {
    if (i >= n_mobile && j >= n_mobile) return true;  // wall-wall
    const bool lobes = i >= n_disks && i < n_mobile && j >= n_disks && j < n_mobile;
    return lobes && (i - n_disks) / 2 == (j - n_disks) / 2;  // one dumbbell
  };

  // the pairs of rows [i_begin, i_end), in order, each handed to emit(i, j); the neighbour
  // cells in the order y offset, then x offset (wrapped without integer divisions, which
  // were most of the search's time), each once
  const bool repeats = nx < 3 || (periodic_y && ny < 3);  // offsets may repeat cells
  auto find = [&](int64_t i_begin, int64_t i_end, auto&& emit) {
    int64_t neighbors[9];
    for (int64_t i = i_begin; i < i_end; ++i) {
      const int64_t cx = cell_x[i], cy = cell_y[i];
      int64_t n_cells = 0;
      for (int64_t oy = -1; oy <= 1; ++oy) {
        int64_t yy = cy + oy;
        if (periodic_y) {
          yy = yy < 0 ? yy + ny : (yy >= ny ? yy - ny : yy);
        } else if (yy < 0 || yy >= ny) {
          continue;
        }
        for (int64_t ox = -1; ox <= 1; ++ox) {
          const int64_t xx = cx + ox;
          const int64_t c = yy * nx + (xx < 0 ? xx + nx : (xx >= nx ? xx - nx : xx));
          bool seen = false;
          for (int64_t m = 0; repeats && m < n_cells; ++m) seen |= neighbors[m] == c;
          if (!seen) neighbors[n_cells++] = c;
        }
      }
      for (int64_t m = 0; m < n_cells; ++m) {
        // a cell's members are in ascending order: its partners j < i are a prefix
        for (int64_t q = start[neighbors[m]]; q < start[neighbors[m] + 1]; ++q) {
          const int64_t j = members[q];
          if (j >= i) break;
          if (excluded(i, j)) continue;
          double dx = x[2 * i] - x[2 * j];
          double dy = x[2 * i + 1] - x[2 * j + 1];
          // the image, as neighbors.minimum_image rounds it; below a quarter of the box its
          // quotient rounds to 0 (the same dx, without the division: most of the search's
          // time when every candidate paid it)
          dx = dx - lx * (std::fabs(dx) < quarter_lx ? 0.0 : std::nearbyint(dx / lx));
          if (periodic_y)
            dy = dy - ly * (std::fabs(dy) < quarter_ly ? 0.0 : std::nearbyint(dy / ly));
          const double reach = r[i] + r[j] + skin;
          if (dx * dx + dy * dy < reach * reach) emit(i, j);
        }
      }
    }
  };

  // rows [i_begin, i_end) appended to `own` as (i, j) pairs, in the order of `find`: without
  // repeated cells, the three cells of a row of the stencil are one or two runs of the
  // cell-ordered copies (`sorted_x`, ...), searched without branches (a pair's test is a
  // select and the store is unconditional, kept by advancing the cursor or not: the branches
  // on j < i and on the distance were unpredictable, most of the search's time)
  std::vector<double> sorted_x(n), sorted_y(n), sorted_r(n);
  std::vector<int32_t> sorted_id(n);
  for (int64_t q = 0; q < n; ++q) {
    const int64_t p = members[q];
    sorted_x[q] = x[2 * p];
    sorted_y[q] = x[2 * p + 1];
    sorted_r[q] = r[p];
    sorted_id[q] = static_cast<int32_t>(p);
  }
  auto search = [&](int64_t i_begin, int64_t i_end, std::vector<int32_t>& own) {
    if (repeats) {
      find(i_begin, i_end, [&](int64_t i, int64_t j) {
        own.push_back(static_cast<int32_t>(i));
        own.push_back(static_cast<int32_t>(j));
      });
      return;
    }
    size_t cursor = own.size();
    for (int64_t i = i_begin; i < i_end; ++i) {
      const int64_t cx = cell_x[i], cy = cell_y[i];
      // the runs of cells (y offset, then x offset -1, 0, 1 wrapped), as `find` visits them
      int64_t runs[6][2];
      int64_t n_runs = 0, candidates = 0;
      for (int64_t oy = -1; oy <= 1; ++oy) {
        int64_t yy = cy + oy;
        if (periodic_y) {
          yy = yy < 0 ? yy + ny : (yy >= ny ? yy - ny : yy);
        } else if (yy < 0 || yy >= ny) {
          continue;
        }
        const int64_t row = yy * nx;
        auto run = [&](int64_t c0, int64_t c1) {  // cells [c0, c1] of this row
          runs[n_runs][0] = start[row + c0];
          runs[n_runs][1] = start[row + c1 + 1];
          candidates += runs[n_runs][1] - runs[n_runs][0];
          ++n_runs;
        };
        if (cx == 0) {
          run(nx - 1, nx - 1);
          run(0, 1);
        } else if (cx == nx - 1) {
          run(nx - 2, nx - 1);
          run(0, 0);
        } else {
          run(cx - 1, cx + 1);
        }
      }
      if (own.size() < cursor + 2 * candidates) own.resize(2 * (cursor + 2 * candidates));
      int32_t* out = own.data();
      const double xi = x[2 * i], yi = x[2 * i + 1], ri = r[i];
      const int32_t me = static_cast<int32_t>(i);
      // j = i - 1 is i's own body's other lobe when i is a body's second lobe; walls pair
      // with no wall
      const bool second_lobe = i >= n_disks && i < n_mobile && ((i - n_disks) & 1) != 0;
      const bool wall = i >= n_mobile;
      for (int64_t m = 0; m < n_runs; ++m) {
        for (int64_t q = runs[m][0]; q < runs[m][1]; ++q) {
          const int32_t j = sorted_id[q];
          double dx = xi - sorted_x[q];
          double dy = yi - sorted_y[q];
          dx = dx - lx * (std::fabs(dx) < quarter_lx ? 0.0 : std::nearbyint(dx / lx));
          if (periodic_y)
            dy = dy - ly * (std::fabs(dy) < quarter_ly ? 0.0 : std::nearbyint(dy / ly));
          const double reach = ri + sorted_r[q] + skin;
          const bool excluded = (wall & (j >= n_mobile)) | (second_lobe & (j == me - 1));
          const bool keep = (j < me) & !excluded & (dx * dx + dy * dy < reach * reach);
          out[cursor] = me;
          out[cursor + 1] = j;
          cursor += keep ? 2 : 0;
        }
      }
    }
    own.resize(cursor);
  };

  int64_t found = 0;
  auto copy_out = [&](const std::vector<int32_t>& own) {
    for (size_t m = 0; m < own.size(); m += 2, ++found) {
      if (found < capacity) {
        out_i[found] = own[m];
        out_j[found] = own[m + 1];
      }
    }
  };
  if (pieces <= 1) {  // one thread
    static thread_local std::vector<int32_t> own;
    own.clear();
    search(0, n, own);
    copy_out(own);
  } else {  // rows in pieces, each piece's pairs in its own list, concatenated in order
    // row i has about i partners j < i among its candidates, so piece p starts at row
    // n sqrt(p / pieces): about equal work each (equal row counts left the first piece,
    // the disks', with a fraction of the pairs)
    auto first_row = [&](int64_t p) {
      return p >= pieces ? n : static_cast<int64_t>(n * std::sqrt(double(p) / double(pieces)));
    };
    std::vector<std::vector<int32_t>> lists(pieces);
    run_pieces(pool, pieces, [&](int64_t p) { search(first_row(p), first_row(p + 1), lists[p]); });
    for (const std::vector<int32_t>& own : lists) copy_out(own);
  }
  for (int64_t k = found; k < capacity; ++k) out_i[k] = out_j[k] = static_cast<int32_t>(n);
  *count = static_cast<int32_t>(std::min<int64_t>(found, INT32_MAX));
}

ffi::Error HalfListImpl(ffi::ThreadPool xla_pool,
                        ffi::Buffer<ffi::F64> position,  // [N, 2]
                        ffi::Buffer<ffi::F64> radius,    // [N]
                        ffi::Buffer<ffi::F64> scalars,   // [5] lx ly y_low skin cell_size
                        ffi::ResultBuffer<ffi::S32> pair_i,  // [K], N where empty
                        ffi::ResultBuffer<ffi::S32> pair_j,  // [K], N where empty
                        ffi::ResultBuffer<ffi::S32> count,   // [] pairs found (may exceed K)
                        int64_t n_disks, int64_t n_mobile, int64_t periodic_y,
                        int64_t pieces, int64_t min_rows) {
  Workers pool(&xla_pool);  // jaxgran's team where one was started, else XLA's pool
  // one member, or a batch under jax.vmap (vmap_method="broadcast_all"); rows in pieces as
  // split_slots cuts slots (the pair list does not depend on the count)
  const int64_t n = radius.dimensions().back();
  const int64_t capacity = pair_i->dimensions().back();
  const int64_t batch = n > 0 ? radius.element_count() / n : 0;
  const int64_t row_pieces = split_slots(n, n, pool.num_threads(), pieces, min_rows).pieces;
  for (int64_t b = 0; b < batch; ++b) {
    half_list_one(position.typed_data() + b * 2 * n, radius.typed_data() + b * n,
                  scalars.typed_data() + b * 5, pair_i->typed_data() + b * capacity,
                  pair_j->typed_data() + b * capacity, count->typed_data() + b, n, capacity,
                  n_disks, n_mobile, periodic_y != 0, row_pieces, &pool);
  }
  return ffi::Error::Success();
}

// ---------------------------------------------------------------------------------------
// Where each pair of a rebuilt list was in the old one (`JaxgranSpringSlots`, for
// neighbors.carry_springs, which then moves the springs with a gather): for each new slot k
// holding a pair (i, j), the old slot holding the same pair, -1 where none does (or k holds
// no pair: empty slots hold N). The old slots are bucketed by i (a counting sort, stable), so
// each new pair is looked up among the few old pairs of its row: O(K + N), no sort of keys.
// A pair listed twice in the old list (never, in a list of distinct pairs) resolves to its
// lowest slot, as the sorted search of the JAX path does.
void spring_slots_one(const int32_t* old_i, const int32_t* old_j, int64_t k_old,
                      const int32_t* new_i, const int32_t* new_j, int64_t k_new, int64_t n,
                      int32_t* slot) {
  std::vector<int64_t> start(n + 2, 0), order(k_old);
  auto row = [n](int32_t i) { return i < 0 || i >= n ? n : static_cast<int64_t>(i); };
  for (int64_t k = 0; k < k_old; ++k) ++start[row(old_i[k]) + 1];
  for (int64_t r = 0; r <= n; ++r) start[r + 1] += start[r];
  {
    std::vector<int64_t> fill(start.begin(), start.end() - 1);
    for (int64_t k = 0; k < k_old; ++k) order[fill[row(old_i[k])]++] = k;
  }
  for (int64_t k = 0; k < k_new; ++k) {
    const int32_t i = new_i[k], j = new_j[k];
    slot[k] = -1;
    if (row(i) == n || row(j) == n) continue;  // no pair in this slot
    for (int64_t q = start[i]; q < start[i + 1]; ++q) {
      if (old_j[order[q]] == j) {
        slot[k] = static_cast<int32_t>(order[q]);
        break;
      }
    }
  }
}

ffi::Error SpringSlotsImpl(ffi::Buffer<ffi::S32> old_i,   // [K0]
                           ffi::Buffer<ffi::S32> old_j,   // [K0]
                           ffi::Buffer<ffi::S32> new_i,   // [K1]
                           ffi::Buffer<ffi::S32> new_j,   // [K1]
                           ffi::ResultBuffer<ffi::S32> slot,  // [K1], -1 where not found
                           int64_t n) {
  // one member, or a batch under jax.vmap (vmap_method="broadcast_all")
  const int64_t k_old = old_i.dimensions().back(), k_new = new_i.dimensions().back();
  const int64_t batch = k_new > 0 ? new_i.element_count() / k_new : 0;
  for (int64_t b = 0; b < batch; ++b) {
    spring_slots_one(old_i.typed_data() + b * k_old, old_j.typed_data() + b * k_old, k_old,
                     new_i.typed_data() + b * k_new, new_j.typed_data() + b * k_new, k_new, n,
                     slot->typed_data() + b * k_new);
  }
  return ffi::Error::Success();
}


// ---------------------------------------------------------------------------------------
// The intruder's contacts (`intruder.intruder_forces`, which this mirrors line by line): the
// law on each candidate pair (grain g, intruder), the grain's side added to the grain forces
// and torques in place, the intruder's force minus their sum, and the candidates' springs.
// XLA ran these few dozen pairs as about twenty small operations a step, a few percent of
// the step at 8 000 grains (benchmarks/RESULTS.md); here they are one loop, on one thread.
template <bool periodic_y, bool update_spring>
__attribute__((optimize("no-trapping-math"))) void intruder_one(
    double* __restrict f, double* __restrict tq, const double* __restrict x,
    const double* __restrict v, const double* __restrict w, const double* __restrict radius,
    const double* __restrict spring, const int32_t* __restrict idx,
    const double* __restrict meff, const double* __restrict body, const double* __restrict s,
    double* __restrict f_intruder, double* __restrict spring_out, int64_t n,
    int64_t n_mobile, int64_t c_total) {
  // body: the intruder's x, y, vx, vy and radius R; s: kn kt gn gt mu dt lx ly
  const Law law{s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], 1.0 / s[6], 1.0 / s[7]};
  const double big_r = body[4];
  const int64_t last = n - 1;
  double fx_sum = 0.0, fy_sum = 0.0;
  for (int64_t c = 0; c < c_total; ++c) {
    // a candidate is a mobile grain; empty slots hold n_mobile (clipped like jnp.take)
    const int64_t g = idx[c];
    const bool cand = g >= 0 && g < n_mobile;
    const int64_t k = g < 0 ? 0 : (g > last ? last : g);
    const double ri = radius[k];
    const PairOut out = pair_law<periodic_y, update_spring>(
        law, x[2 * k] - body[0], x[2 * k + 1] - body[1], v[2 * k] - body[2],
        v[2 * k + 1] - body[3], w[k], 0.0, ri, big_r, meff[c], ri * big_r / (ri + big_r),
        cand, spring[2 * c], spring[2 * c + 1]);
    spring_out[2 * c] = out.sx;
    spring_out[2 * c + 1] = out.sy;
    fx_sum += out.fx;
    fy_sum += out.fy;
    if (cand) {  // mode="drop": only mobile rows receive
      f[2 * g] += out.fx;
      f[2 * g + 1] += out.fy;
      tq[g] += ri * out.t;
    }
  }
  f_intruder[0] = -fx_sum;
  f_intruder[1] = -fy_sum;
}

ffi::Error IntruderForcesImpl(ffi::Buffer<ffi::F64> force,     // [n_mobile, 2]
                              ffi::Buffer<ffi::F64> torque,    // [n_mobile]
                              ffi::Buffer<ffi::F64> position,  // [N, 2]
                              ffi::Buffer<ffi::F64> velocity,  // [N, 2]
                              ffi::Buffer<ffi::F64> spin,      // [N]
                              ffi::Buffer<ffi::F64> radius,    // [N]
                              ffi::Buffer<ffi::F64> spring,    // [C, 2]
                              ffi::Buffer<ffi::S32> idx,       // [C]
                              ffi::Buffer<ffi::F64> m_eff,     // [C]
                              ffi::Buffer<ffi::F64> body,      // [5] x y vx vy R
                              ffi::Buffer<ffi::F64> scalars,   // [8] kn kt gn gt mu dt lx ly
                              ffi::ResultBuffer<ffi::F64> force_out,     // [n_mobile, 2]
                              ffi::ResultBuffer<ffi::F64> torque_out,    // [n_mobile]
                              ffi::ResultBuffer<ffi::F64> intruder_out,  // [2]
                              ffi::ResultBuffer<ffi::F64> spring_out,    // [C, 2]
                              int64_t periodic_y, int64_t update_spring) {
  // one member, or a batch under jax.vmap (vmap_method="broadcast_all")
  const int64_t n = spin.dimensions().back();
  const int64_t n_mobile = torque.dimensions().back();
  const int64_t c_total = idx.dimensions().back();
  if (n < 1) return ffi::Error::InvalidArgument("jaxgran native intruder: no particles");
  const int64_t batch = spin.element_count() / n;
  in_place(force, force_out);  // the grain forces are added to in place
  in_place(torque, torque_out);
  auto one = periodic_y ? (update_spring ? intruder_one<true, true> : intruder_one<true, false>)
                        : (update_spring ? intruder_one<false, true> : intruder_one<false, false>);
  for (int64_t b = 0; b < batch; ++b) {
    one(force_out->typed_data() + b * 2 * n_mobile, torque_out->typed_data() + b * n_mobile,
        position.typed_data() + b * 2 * n, velocity.typed_data() + b * 2 * n,
        spin.typed_data() + b * n, radius.typed_data() + b * n,
        spring.typed_data() + b * 2 * c_total, idx.typed_data() + b * c_total,
        m_eff.typed_data() + b * c_total, body.typed_data() + b * 5,
        scalars.typed_data() + b * 8, intruder_out->typed_data() + b * 2,
        spring_out->typed_data() + b * 2 * c_total, n, n_mobile, c_total);
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranSpringSlots, SpringSlotsImpl,
    ffi::Ffi::Bind()
        .Arg<ffi::Buffer<ffi::S32>>()
        .Arg<ffi::Buffer<ffi::S32>>()
        .Arg<ffi::Buffer<ffi::S32>>()
        .Arg<ffi::Buffer<ffi::S32>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Attr<int64_t>("n"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranGrainForces, GrainForcesImpl,
    ffi::Ffi::Bind()
        .Ctx<ffi::ThreadPool>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::S32>>()
        .Arg<ffi::Buffer<ffi::S32>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Ret<ffi::Buffer<ffi::F64>>()
        .Ret<ffi::Buffer<ffi::F64>>()
        .Ret<ffi::Buffer<ffi::F64>>()
        .Attr<int64_t>("periodic_y")
        .Attr<int64_t>("update_spring")
        .Attr<int64_t>("pieces")
        .Attr<int64_t>("min_slots"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranGrainForcesVjp, GrainForcesVjpImpl,
    ffi::Ffi::Bind()
        .Ctx<ffi::ThreadPool>()
        .Arg<ffi::Buffer<ffi::F64>>()  // position
        .Arg<ffi::Buffer<ffi::F64>>()  // velocity
        .Arg<ffi::Buffer<ffi::F64>>()  // spin
        .Arg<ffi::Buffer<ffi::F64>>()  // spring
        .Arg<ffi::Buffer<ffi::S32>>()  // pair_i
        .Arg<ffi::Buffer<ffi::S32>>()  // pair_j
        .Arg<ffi::Buffer<ffi::F64>>()  // radius_i
        .Arg<ffi::Buffer<ffi::F64>>()  // radius_j
        .Arg<ffi::Buffer<ffi::F64>>()  // m_eff
        .Arg<ffi::Buffer<ffi::F64>>()  // reduced
        .Arg<ffi::Buffer<ffi::F64>>()  // radius
        .Arg<ffi::Buffer<ffi::F64>>()  // scalars
        .Arg<ffi::Buffer<ffi::F64>>()  // g_force
        .Arg<ffi::Buffer<ffi::F64>>()  // g_torque
        .Arg<ffi::Buffer<ffi::F64>>()  // g_spring_out
        .Ret<ffi::Buffer<ffi::F64>>()  // g_position
        .Ret<ffi::Buffer<ffi::F64>>()  // g_velocity
        .Ret<ffi::Buffer<ffi::F64>>()  // g_spin
        .Ret<ffi::Buffer<ffi::F64>>()  // g_spring
        .Ret<ffi::Buffer<ffi::F64>>()  // g_radius_i
        .Ret<ffi::Buffer<ffi::F64>>()  // g_radius_j
        .Ret<ffi::Buffer<ffi::F64>>()  // g_m_eff
        .Ret<ffi::Buffer<ffi::F64>>()  // g_reduced
        .Ret<ffi::Buffer<ffi::F64>>()  // g_radius
        .Ret<ffi::Buffer<ffi::F64>>()  // g_scalars
        .Attr<int64_t>("periodic_y")
        .Attr<int64_t>("update_spring")
        .Attr<int64_t>("pieces")
        .Attr<int64_t>("min_slots")
        .Attr<int64_t>("dense_percent"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranHalfList, HalfListImpl,
    ffi::Ffi::Bind()
        .Ctx<ffi::ThreadPool>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Attr<int64_t>("n_disks")
        .Attr<int64_t>("n_mobile")
        .Attr<int64_t>("periodic_y")
        .Attr<int64_t>("pieces")
        .Attr<int64_t>("min_rows"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranIntruderForces, IntruderForcesImpl,
    ffi::Ffi::Bind()
        .Arg<ffi::Buffer<ffi::F64>>()  // force
        .Arg<ffi::Buffer<ffi::F64>>()  // torque
        .Arg<ffi::Buffer<ffi::F64>>()  // position
        .Arg<ffi::Buffer<ffi::F64>>()  // velocity
        .Arg<ffi::Buffer<ffi::F64>>()  // spin
        .Arg<ffi::Buffer<ffi::F64>>()  // radius
        .Arg<ffi::Buffer<ffi::F64>>()  // spring
        .Arg<ffi::Buffer<ffi::S32>>()  // idx
        .Arg<ffi::Buffer<ffi::F64>>()  // m_eff
        .Arg<ffi::Buffer<ffi::F64>>()  // intruder: x y vx vy R
        .Arg<ffi::Buffer<ffi::F64>>()  // scalars
        .Ret<ffi::Buffer<ffi::F64>>()  // force
        .Ret<ffi::Buffer<ffi::F64>>()  // torque
        .Ret<ffi::Buffer<ffi::F64>>()  // intruder force
        .Ret<ffi::Buffer<ffi::F64>>()  // spring
        .Attr<int64_t>("periodic_y")
        .Attr<int64_t>("update_spring"));
