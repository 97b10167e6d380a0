// The per-row pieces shared by the integration step's kernels (integrate.cc) and their vjps
// (integrate_vjp.cc): the row split over threads, the rotation of a lobe's offset and the
// Richardson orientation update for a rotation about z (equations in integrate.cc's header).
#ifndef JAXGRAN_STEP_ROWS_H_
#define JAXGRAN_STEP_ROWS_H_

#include <algorithm>
#include <cmath>
#include <cstdint>

namespace jaxgran {

inline int64_t piece_count(int64_t rows, int64_t pool_threads, int64_t requested, int64_t min_rows) {
  int64_t pieces = requested > 0 ? requested : std::max<int64_t>(1, pool_threads);
  return std::max<int64_t>(1, std::min(pieces, rows / std::max<int64_t>(1, min_rows)));
}

inline int64_t cut(int64_t rows, int64_t pieces, int64_t p) { return rows * p / pieces; }

// (q0, q3) / |q|, as `bodies._normalize`
inline void normalize(double& a, double& b) {
  const double norm = std::sqrt(a * a + b * b);
  a = a / norm;
  b = b / norm;
}

// MathExtra::richardson for w = (0, 0, w): `bodies.richardson`
inline void richardson(double& q0, double& q3, double w, double dt) {
  const double dtq = 0.5 * dt;
  const double half = 0.5 * dtq;
  const double wq0 = -w * q3, wq3 = w * q0;
  double f0 = q0 + dtq * wq0, f3 = q3 + dtq * wq3;
  normalize(f0, f3);
  double h0 = q0 + half * wq0, h3 = q3 + half * wq3;
  normalize(h0, h3);
  const double hq0 = -w * h3, hq3 = w * h0;
  h0 = h0 + half * hq0;
  h3 = h3 + half * hq3;
  normalize(h0, h3);
  q0 = 2.0 * h0 - f0;
  q3 = 2.0 * h3 - f3;
  normalize(q0, q3);
}

// lever R(q) o of one lobe, as `bodies.rotate`
inline void lever(double q0, double q3, double ox, double oy, double& lx, double& ly) {
  const double c = q0 * q0 - q3 * q3;
  const double s = 2.0 * q0 * q3;
  lx = c * ox - s * oy;
  ly = s * ox + c * oy;
}

struct Sizes {
  int64_t n, bodies, n_mobile, rows;
};

// The sizes of one member: `rows` particle rows, `n` free disks, `bodies` dumbbells (whose
// lobes follow the disks), the walls after them.
inline Sizes sizes_of(int64_t rows, int64_t n, int64_t bodies) {
  return Sizes{n, bodies, n + 2 * bodies, rows};
}

// Rows of piece p of `pieces`: the disks and the bodies cut in the same proportions.
struct Rows {
  int64_t d0, d1, b0, b1;
};
inline Rows rows_of(const Sizes& s, int64_t pieces, int64_t p) {
  return Rows{cut(s.n, pieces, p), cut(s.n, pieces, p + 1), cut(s.bodies, pieces, p),
              cut(s.bodies, pieces, p + 1)};
}

}  // namespace jaxgran

#endif  // JAXGRAN_STEP_ROWS_H_
