// jaxgran's native CPU kernels, XLA FFI custom calls (Python side in jaxgran/core/native.py, which
// compiles this file): the grain-pair contact forces of one step in one pass over the half
// list (`JaxgranGrainForces`), and the half list itself at a rebuild (`JaxgranHalfList`,
// further down). Both take leading batch dimensions (jax.vmap, "broadcast_all").
//
// The same law as jaxgran/core/contact.py (`hertz_history`, LAMMPS `gran/hertz/history`,
// dampflag = 1), written once more as one loop because XLA's CPU compiler splits the JAX law
// into about 20 loops over the pair slots that each re-read the gathered inputs. Every line
// below mirrors a line of `hertz_history` and `forces.grain_forces`; the tests compare the two
// to rounding. Gradients and GPUs use the JAX law.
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

#include <algorithm>
#include <climits>
#include <cmath>
#include <cstdint>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

struct Law {
  double kn, kt, gamma_n, gamma_t, mu, dt, lx, ly, inv_lx, inv_ly;
};

// What the law gives for one pair: force on i, torque per radius, updated spring.
struct PairOut {
  double fx, fy, t, sx, sy;
};

// Per-pair law: inputs of slot k (and its spring sx, sy from the last step).
// Branch-free (selects only; the two options are template arguments) so that the compiler can
// vectorize the loop over slots.
template <bool periodic_y, bool update_spring>
inline PairOut pair_law(const Law& law, double dx, double dy, double vrx, double vry, double wi,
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

// The law over all slots into per-slot results. Everything the loop touches is a restrict
// parameter (GCC trusts restrict on parameters only) and the loop stores nothing into the
// particles, so it vectorizes (AVX-512 gathers for the particle data).
template <bool periodic_y, bool update_spring>
void law_loop(const Law& law, const double* __restrict x, const double* __restrict v,
              const double* __restrict w, const int32_t* __restrict pi,
              const int32_t* __restrict pj,
              const double* __restrict rad_i, const double* __restrict rad_j,
              const double* __restrict meff, const double* __restrict red,
              const double* __restrict spring_in, double* __restrict spring_out,
              double* __restrict pair_fx, double* __restrict pair_fy,
              double* __restrict pair_t, int64_t n, int64_t k_total) {
  const int32_t last = static_cast<int32_t>(n - 1);
  for (int64_t k = 0; k < k_total; ++k) {
    // a slot holds a pair iff both indices are particles (`ContactLists.candidate`, as
    // neighbors._pair_constants defines it; reading that bool array defeats vectorization);
    // empty slots hold N, clipped to N - 1 like jnp.take(mode="clip")
    const bool cand = (pi[k] <= last) & (pj[k] <= last);
    const int32_t i = pi[k] < 0 ? 0 : (pi[k] > last ? last : pi[k]);
    const int32_t j = pj[k] < 0 ? 0 : (pj[k] > last ? last : pj[k]);
    const PairOut out = pair_law<periodic_y, update_spring>(
        law, x[2 * i] - x[2 * j], x[2 * i + 1] - x[2 * j + 1], v[2 * i] - v[2 * j],
        v[2 * i + 1] - v[2 * j + 1], w[i], w[j], rad_i[k], rad_j[k], meff[k], red[k],
        cand, spring_in[k], spring_in[k_total + k]);
    spring_out[k] = out.sx;
    spring_out[k_total + k] = out.sy;
    pair_fx[k] = out.fx;
    pair_fy[k] = out.fy;
    pair_t[k] = out.t;
  }
}

// The forces of one member (see GrainForcesImpl for the layouts).
void grain_forces_one(const double* __restrict x, const double* __restrict v,
                      const double* __restrict w, const double* __restrict spring_in,
                      const int32_t* __restrict pi, const int32_t* __restrict pj,
                      const double* __restrict rad_i, const double* __restrict rad_j,
                      const double* __restrict meff, const double* __restrict red,
                      const double* __restrict r, const double* __restrict s,
                      double* __restrict f, double* __restrict tq, double* __restrict sp,
                      int64_t n, int64_t k_total, int64_t n_mobile, bool periodic_y,
                      bool update_spring) {
  // x, v [N, 2], w [N], spring_in [2, K], pair slots [K], r (radii) [n_mobile], s (scalars)
  // [8]; out: f [n_mobile, 2], tq [n_mobile], sp [2, K]
  const Law law{s[0], s[1], s[2], s[3], s[4], s[5], s[6], s[7], 1.0 / s[6], 1.0 / s[7]};

  for (int64_t m = 0; m < 2 * n_mobile; ++m) f[m] = 0.0;
  for (int64_t m = 0; m < n_mobile; ++m) tq[m] = 0.0;

  // 1. the law over all slots into per-slot results (no stores to particles: vectorizable).
  //    One thread: splitting this loop over XLA's pool was slower at 8k and, at 33k, no
  //    faster than the whole step on one core (benchmarks/RESULTS.md).
  static thread_local std::vector<double> scratch;
  scratch.resize(3 * static_cast<size_t>(k_total));
  double* __restrict pair_fx = scratch.data();
  double* __restrict pair_fy = pair_fx + k_total;
  double* __restrict pair_t = pair_fy + k_total;
  auto loop = periodic_y ? (update_spring ? law_loop<true, true> : law_loop<true, false>)
                         : (update_spring ? law_loop<false, true> : law_loop<false, false>);
  loop(law, x, v, w, pi, pj, rad_i, rad_j, meff, red, spring_in, sp, pair_fx, pair_fy,
       pair_t, n, k_total);
  // 2. scatter with mode="drop": only mobile rows receive force and torque. (Summing the
  //    sorted i side in registers was slower: its branch is unpredictable.)
  for (int64_t k = 0; k < k_total; ++k) {
    const int64_t si = pi[k], sj = pj[k];
    if (si >= 0 && si < n_mobile) {
      f[2 * si] += pair_fx[k];
      f[2 * si + 1] += pair_fy[k];
      tq[si] += pair_t[k];
    }
    if (sj >= 0 && sj < n_mobile) {
      f[2 * sj] -= pair_fx[k];
      f[2 * sj + 1] -= pair_fy[k];
      tq[sj] += pair_t[k];
    }
  }
  // torque_i = r_i t: summed per particle, times its radius once
  for (int64_t m = 0; m < n_mobile; ++m) tq[m] *= r[m];
}

ffi::Error GrainForcesImpl(ffi::Buffer<ffi::F64> position,   // [N, 2]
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
                           ffi::ResultBuffer<ffi::F64> force,       // [n_mobile, 2]
                           ffi::ResultBuffer<ffi::F64> torque,      // [n_mobile]
                           ffi::ResultBuffer<ffi::F64> spring_out,  // [2, K]
                           int64_t periodic_y, int64_t update_spring) {
  // one member, or a batch under jax.vmap (vmap_method="broadcast_all": every operand gets
  // the same leading batch dimensions)
  const int64_t n = spin.dimensions().back();
  const int64_t k_total = pair_i.dimensions().back();
  const int64_t n_mobile = radius.dimensions().back();
  if (n < 1) return ffi::Error::InvalidArgument("jaxgran native kernel: no particles");
  const int64_t batch = spin.element_count() / n;
  for (int64_t b = 0; b < batch; ++b) {
    grain_forces_one(position.typed_data() + b * 2 * n, velocity.typed_data() + b * 2 * n,
                     spin.typed_data() + b * n, spring.typed_data() + b * 2 * k_total,
                     pair_i.typed_data() + b * k_total, pair_j.typed_data() + b * k_total,
                     radius_i.typed_data() + b * k_total, radius_j.typed_data() + b * k_total,
                     m_eff.typed_data() + b * k_total, reduced.typed_data() + b * k_total,
                     radius.typed_data() + b * n_mobile, scalars.typed_data() + b * 8,
                     force->typed_data() + b * 2 * n_mobile,
                     torque->typed_data() + b * n_mobile,
                     spring_out->typed_data() + b * 2 * k_total, n, k_total, n_mobile,
                     periodic_y != 0, update_spring != 0);
  }
  return ffi::Error::Success();
}

// ---------------------------------------------------------------------------------------
// The grain half list at a rebuild (what neighbors.rebuild builds with jax-md on other
// platforms): every pair (i, j), j < i, within its own cutoff r_i + r_j + skin, wall-wall and
// same-dumbbell pairs excluded, in order of i, from a cell list with cells at least
// 2 r_max + skin wide. Distances use the minimum image exactly as neighbors.minimum_image
// does, so the pair set is the one jax-md's list gives after `_within_pair_cutoff`.

// The half list of one member (see HalfListImpl for the layouts).
void half_list_one(const double* x, const double* r, const double* s, int32_t* out_i,
                   int32_t* out_j, int32_t* count, int64_t n, int64_t capacity,
                   int64_t n_disks, int64_t n_mobile, bool periodic_y) {
  // x [N, 2], r (radii) [N], s (scalars) [5]; out: out_i, out_j [capacity], count []
  const double lx = s[0], ly = s[1], y_low = s[2], skin = s[3], cell_size = s[4];

  // cells: nx x ny, at least cell_size wide; x periodic, y periodic or clamped (clamping keeps
  // any two points closer than a cell in the same or adjacent cells)
  const int64_t nx = std::max<int64_t>(1, static_cast<int64_t>(lx / cell_size));
  const int64_t ny = std::max<int64_t>(1, static_cast<int64_t>(ly / cell_size));
  std::vector<int64_t> cell_of(n), start(nx * ny + 1, 0), members(n);
  for (int64_t p = 0; p < n; ++p) {
    double bx = std::fmod(x[2 * p], lx);
    if (bx < 0) bx += lx;
    double by = x[2 * p + 1] - y_low;
    if (periodic_y) {
      by = std::fmod(by, ly);
      if (by < 0) by += ly;
    }
    const int64_t cx = std::clamp<int64_t>(static_cast<int64_t>(bx / lx * nx), 0, nx - 1);
    const int64_t cy = std::clamp<int64_t>(static_cast<int64_t>(by / ly * ny), 0, ny - 1);
    cell_of[p] = cy * nx + cx;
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

  int64_t found = 0;
  int64_t neighbors[9];
  for (int64_t i = 0; i < n; ++i) {
    const int64_t cx = cell_of[i] % nx, cy = cell_of[i] / nx;
    int64_t n_cells = 0;
    for (int64_t oy = -1; oy <= 1; ++oy) {
      int64_t yy = cy + oy;
      if (periodic_y) {
        yy = (yy + ny) % ny;
      } else if (yy < 0 || yy >= ny) {
        continue;
      }
      for (int64_t ox = -1; ox <= 1; ++ox) {
        const int64_t c = yy * nx + (cx + ox + nx) % nx;
        bool seen = false;  // with fewer than 3 cells a side, offsets repeat cells
        for (int64_t m = 0; m < n_cells; ++m) seen |= neighbors[m] == c;
        if (!seen) neighbors[n_cells++] = c;
      }
    }
    for (int64_t m = 0; m < n_cells; ++m) {
      for (int64_t q = start[neighbors[m]]; q < start[neighbors[m] + 1]; ++q) {
        const int64_t j = members[q];
        if (j >= i || excluded(i, j)) continue;
        double dx = x[2 * i] - x[2 * j];
        double dy = x[2 * i + 1] - x[2 * j + 1];
        dx = dx - lx * std::nearbyint(dx / lx);
        if (periodic_y) dy = dy - ly * std::nearbyint(dy / ly);
        const double reach = r[i] + r[j] + skin;
        if (dx * dx + dy * dy < reach * reach) {
          if (found < capacity) {
            out_i[found] = static_cast<int32_t>(i);
            out_j[found] = static_cast<int32_t>(j);
          }
          ++found;
        }
      }
    }
  }
  for (int64_t k = found; k < capacity; ++k) out_i[k] = out_j[k] = static_cast<int32_t>(n);
  *count = static_cast<int32_t>(std::min<int64_t>(found, INT32_MAX));
}

ffi::Error HalfListImpl(ffi::Buffer<ffi::F64> position,  // [N, 2]
                        ffi::Buffer<ffi::F64> radius,    // [N]
                        ffi::Buffer<ffi::F64> scalars,   // [5] lx ly y_low skin cell_size
                        ffi::ResultBuffer<ffi::S32> pair_i,  // [K], N where empty
                        ffi::ResultBuffer<ffi::S32> pair_j,  // [K], N where empty
                        ffi::ResultBuffer<ffi::S32> count,   // [] pairs found (may exceed K)
                        int64_t n_disks, int64_t n_mobile, int64_t periodic_y) {
  // one member, or a batch under jax.vmap (vmap_method="broadcast_all")
  const int64_t n = radius.dimensions().back();
  const int64_t capacity = pair_i->dimensions().back();
  const int64_t batch = n > 0 ? radius.element_count() / n : 0;
  for (int64_t b = 0; b < batch; ++b) {
    half_list_one(position.typed_data() + b * 2 * n, radius.typed_data() + b * n,
                  scalars.typed_data() + b * 5, pair_i->typed_data() + b * capacity,
                  pair_j->typed_data() + b * capacity, count->typed_data() + b, n, capacity,
                  n_disks, n_mobile, periodic_y != 0);
  }
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranGrainForces, GrainForcesImpl,
    ffi::Ffi::Bind()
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
        .Attr<int64_t>("update_spring"));

XLA_FFI_DEFINE_HANDLER_SYMBOL(
    JaxgranHalfList, HalfListImpl,
    ffi::Ffi::Bind()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Arg<ffi::Buffer<ffi::F64>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Ret<ffi::Buffer<ffi::S32>>()
        .Attr<int64_t>("n_disks")
        .Attr<int64_t>("n_mobile")
        .Attr<int64_t>("periodic_y"));
