// The native CPU grid kernel of ccjax (C++17, XLA FFI typed API, nanobind module).
//
// The specification is ``grid_kernel`` / ``_block`` in ccjax/_eval/kernel.py; this file
// computes the same numbers (same formulas, same order of operations where it matters) for
// float32 and float64. Two handlers per dtype:
//
//   ccjax_grid_{f32,f64}:    (cell_f, cell_i, leaf_deep, grids, lp, face, u, v)
//                              -> (flag (Q,), normal (Q, 3), row 0 (Q, 3), ..., row nd-1):
//                                 vals[q, r, c] below is row r [q, c]
//   ccjax_grid_t_{f32,f64}:  (cell_f, cell_i, leaf_deep, face, u, v, ct (Q, nd, 3))
//                              -> (dgrids (G, 48), dlp (E, 3)): the transpose of the values'
//                                 linear map in (grids, lp), for reverse mode
//   ccjax_spmv_{f32,f64}:    (indptr, indices, data, x) -> M x or M^T x (attribute transpose):
//                              the leaf control points from the cage's vertices (CSR M)
//
// leaf_deep (E,): per eigen leaf, the max(x) below which a query is DEEP (flag 1: 2^-L, or
// 2^-CORNER_LEVELS at a boundary vertex of valence 2); normal: the unit du x dv of rows 1, 2
// (kernel.unit_normals; zeros for order 0).
//
// with vals[q, r, c] = sum_s w[q, r, s] grids[gid[q], 3 s + c] + (r == 0) lp[lpi[q], c]
// (the limit-point term only where lpi[q] >= 0, i.e. for eigen leaves): the weights are the
// linear map of the values in (grids, lp), which the Python side uses for derivatives.
//
// Derivative rows r of order n = a + b are d^n / du^a dv^b, in the order
//   (0,0); (1,0) (0,1); (2,0) (1,1) (0,2); (3,0) (2,1) (1,2) (0,3),
// nd = (order + 1) (order + 2) / 2; orders 3..6 are internal (autodiff in u, v).
//
// Leading (vmap) dimensions: every operand may carry leading batch dimensions (vmap_method
// "expand_dims": size 1 where the operand is not batched); they broadcast against the
// outputs' leading dimensions.
//
// Threads: the queries of every batch entry are cut in blocks of kBlock; the blocks are
// shared by std::thread workers (hardware concurrency, or $CCJAX_NATIVE_THREADS).

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <cstdlib>
#include <cstring>
#include <limits>
#include <string>
#include <system_error>
#include <thread>
#include <type_traits>
#include <vector>

#include "nanobind/nanobind.h"
#include "xla/ffi/api/ffi.h"

namespace nb = nanobind;
namespace ffi = xla::ffi;

namespace {

// Orders above 2 are internal: the (u, v)-derivatives of the order-2 outputs (for autodiff).
// A bicubic piece has nonzero derivatives d^(a+b) / dx0^a dx1^b for a, b <= 3 only, so in
// (u, v) (mixed through the frame A) everything above order 6 vanishes.
constexpr int kMaxOrder = 6;
constexpr int kMaxRows = 28;       // derivative rows of order kMaxOrder
constexpr int64_t kBlock = 2048;   // queries per task

constexpr int32_t kNode = 2;      // cell kind: a quadtree node (see Locate)
constexpr int64_t kGroup = 32;     // queries located (and their grid rows prefetched) at once

// Asks for the cache lines of [p, p + bytes) (a hint; no effect where unsupported).
inline void Prefetch(const void* p, size_t bytes) {
#if defined(__GNUC__) || defined(__clang__)
  const char* c = static_cast<const char*>(p);
  for (size_t off = 0; off < bytes + 63; off += 64) __builtin_prefetch(c + off, 0, 3);
#else
  (void)p;
  (void)bytes;
#endif
}

constexpr int NumRows(int64_t order) { return static_cast<int>((order + 1) * (order + 2) / 2); }

// ----------------------------------------------------------------------------- threads

int NumThreads() {
  if (const char* env = std::getenv("CCJAX_NATIVE_THREADS"); env != nullptr && *env != '\0') {
    char* end = nullptr;
    long n = std::strtol(env, &end, 10);
    if (end != env && n >= 1) return static_cast<int>(std::min<long>(n, 1024));
  }
  unsigned hw = std::thread::hardware_concurrency();
  return hw == 0 ? 1 : static_cast<int>(hw);
}

// Runs task(i, worker) for i in [0, ntasks) on up to nthreads threads (the caller is worker
// 0; worker < nthreads).
template <typename F>
void ParallelForWorkers(int64_t ntasks, int64_t nthreads, const F& task) {
  nthreads = std::max<int64_t>(1, std::min<int64_t>(nthreads, ntasks));
  std::atomic<int64_t> next{0};
  auto work = [&](int64_t worker) {
    for (int64_t i = next.fetch_add(1); i < ntasks; i = next.fetch_add(1)) task(i, worker);
  };
  std::vector<std::thread> pool;
  for (int64_t k = 1; k < nthreads; ++k) {
    try {
      pool.emplace_back(work, k);
    } catch (const std::system_error&) {
      break;  // no more threads: the ones started (and this one) do the rest
    }
  }
  work(0);
  for (auto& t : pool) t.join();
}

// Runs task(i) for i in [0, ntasks) on up to NumThreads() threads (the caller is one of them).
template <typename F>
void ParallelFor(int64_t ntasks, const F& task) {
  ParallelForWorkers(ntasks, NumThreads(), [&](int64_t i, int64_t) { task(i); });
}

// ----------------------------------------------------------------------------- batching

// One operand: its data, the number of elements of one batch entry, and per output batch
// axis the stride of that axis in the operand (0 where the operand broadcasts).
template <typename T>
struct Operand {
  T* data;
  std::vector<int64_t> strides;

  T* at(int64_t b, const std::vector<int64_t>& batch_shape) const {
    int64_t off = 0;
    for (int64_t ax = static_cast<int64_t>(batch_shape.size()) - 1; ax >= 0; --ax) {
      const int64_t i = b % batch_shape[ax];
      b /= batch_shape[ax];
      off += i * strides[ax];
    }
    return data + off;
  }
};

// dims: the operand's dimensions; core: its unbatched rank. Returns an error message or "".
template <typename T>
std::string MakeOperand(const char* name, T* data, ffi::Span<const int64_t> dims, int core,
                        const std::vector<int64_t>& batch_shape, Operand<T>* out) {
  const int64_t rank = static_cast<int64_t>(dims.size());
  const int64_t nb = rank - core;
  const int64_t nout = static_cast<int64_t>(batch_shape.size());
  if (nb < 0 || nb > nout) return std::string("ccjax native kernel: bad rank of ") + name;
  int64_t stride = 1;
  for (int64_t d = core; d > 0; --d) stride *= dims[rank - d];
  out->data = data;
  out->strides.assign(nout, 0);
  for (int64_t k = 1; k <= nb; ++k) {  // right-aligned, as in NumPy broadcasting
    const int64_t dim = dims[nb - k];
    const int64_t ax = nout - k;
    if (dim != 1 && dim != batch_shape[ax])
      return std::string("ccjax native kernel: batch dimensions of ") + name + " do not broadcast";
    out->strides[ax] = dim == 1 ? 0 : stride;
    stride *= dim;
  }
  return "";
}

// ----------------------------------------------------------------------------- one query

struct Params {
  int64_t grid, levels, num_regular, order;
  int64_t nc, ng, ne, nd;  // cells, grid rows, limit points, deep thresholds (for clamping)
};

template <typename T>
int NCap() { return std::is_same_v<T, double> ? 500 : 60; }

// A query's leaf: its grid row, sub-patch coordinates (s, t), d(leaf)/d(sub-patch) scale
// times keep, keep (0 at / near the vertex), the cell's frame matrix A, the flag and the
// limit-point index (-1 unless an eigen leaf).
template <typename T>
struct Leaf {
  int64_t gid, lpi;
  int32_t flag;
  T s, t, ds, keep;
  T a00, a01, a10, a11;
};

// 2^e for an integer e in the normal range, from the exponent bits (std::ldexp is a call).
template <typename T>
T Pow2(int e) {
  if constexpr (std::is_same_v<T, double>) {
    const uint64_t bits = static_cast<uint64_t>(e + 1023) << 52;
    double x;
    std::memcpy(&x, &bits, sizeof x);
    return x;
  } else {
    const uint32_t bits = static_cast<uint32_t>(e + 127) << 23;
    float x;
    std::memcpy(&x, &bits, sizeof x);
    return x;
  }
}

// n = floor(-log2 m) + 1 for a finite m > 0, as kernel.level_of: with frexp's m = mant 2^e,
// mant in [0.5, 1), n = 1 - e + (mant == 0.5); read from the bits (subnormals: frexp).
template <typename T>
int64_t LevelOf(T m) {
  if constexpr (std::is_same_v<T, double>) {
    uint64_t bits;
    std::memcpy(&bits, &m, sizeof bits);
    const int64_t ex = static_cast<int64_t>((bits >> 52) & 0x7ff);
    const bool pow2 = (bits & ((uint64_t(1) << 52) - 1)) == 0;
    if (ex == 0) {  // subnormal: the slow route
      int e = 0;
      const T mant = std::frexp(m, &e);
      return 1 - static_cast<int64_t>(e) + (mant == T(0.5) ? 1 : 0);
    }
    return 1 - (ex - 1022) + (pow2 ? 1 : 0);
  } else {
    uint32_t bits;
    std::memcpy(&bits, &m, sizeof bits);
    const int64_t ex = static_cast<int64_t>((bits >> 23) & 0xff);
    const bool pow2 = (bits & ((uint32_t(1) << 23) - 1)) == 0;
    if (ex == 0) {
      int e = 0;
      const T mant = std::frexp(m, &e);
      return 1 - static_cast<int64_t>(e) + (mant == T(0.5) ? 1 : 0);
    }
    return 1 - (ex - 126) + (pow2 ? 1 : 0);
  }
}

template <typename T>
int64_t CellCoord(T x, int64_t g) {  // clip(int32(floor(x g)), 0, g - 1); NaN -> 0
  const T f = std::floor(x * static_cast<T>(g));
  if (!(f >= T(0))) return 0;
  if (f > static_cast<T>(g - 1)) return g - 1;
  return static_cast<int64_t>(f);
}

template <typename T>
Leaf<T> Locate(const T* cell_f, const int32_t* cell_i, const T* leaf_deep, const Params& p,
               int64_t face, T u, T v) {
  const int64_t g = p.grid;
  int64_t cell = (face * g + CellCoord(u, g)) * g + CellCoord(v, g);
  cell = std::clamp<int64_t>(cell, 0, p.nc - 1);
  int32_t kind = cell_i[2 * cell];
  int64_t li = cell_i[2 * cell + 1];
  // below the top grid (plans deeper than it): a node cell's index is its first child cell,
  // the 2 x 2 children in (u, v) order; descend to the leaf
  for (int64_t gg = 2 * g; kind == kNode && gg <= (int64_t{1} << 30); gg *= 2) {
    cell = std::clamp<int64_t>(li + 2 * (CellCoord(u, gg) & 1) + (CellCoord(v, gg) & 1), 0,
                               p.nc - 1);
    kind = cell_i[2 * cell];
    li = cell_i[2 * cell + 1];
  }
  const T* cf = cell_f + 6 * cell;
  Leaf<T> q;
  q.a00 = cf[0];
  q.a01 = cf[1];
  q.a10 = cf[2];
  q.a11 = cf[3];
  const T x0 = cf[0] * u + cf[1] * v + cf[4];
  const T x1 = cf[2] * u + cf[3] * v + cf[5];
  const bool is_e = kind == 1;
  const T m = (std::isnan(x0) || std::isnan(x1)) ? std::numeric_limits<T>::quiet_NaN()
                                                 : std::max(x0, x1);
  const int64_t L = p.levels;
  // deep: below the leaf's threshold (2^-L, or more at a boundary valence-2 vertex)
  const T thr = is_e ? leaf_deep[std::clamp<int64_t>(li, 0, p.nd - 1)] : T(0);
  const bool near = is_e && !(m >= thr);
  const bool at_v = is_e && !(m >= Pow2<T>(1 - NCap<T>()));
  q.flag = at_v ? 2 : (near ? 1 : 0);
  // level n = floor(-log2 m) + 1, clipped to 1..L
  int64_t n = 1;
  if (is_e && !near && std::isfinite(m)) n = LevelOf(m);
  n = std::clamp<int64_t>(n, 1, L);
  const T scale = Pow2<T>(static_cast<int>(n - 1));
  const T us = x0 * scale;
  const T vs = x1 * scale;
  const bool hu = us >= T(0.5);
  const bool hv = vs >= T(0.5);
  const int64_t k = (hu && !hv) ? 0 : ((hu && hv) ? 1 : 2);
  if (is_e) {
    q.s = hu ? T(2) * us - T(1) : T(2) * us;
    q.t = hv ? T(2) * vs - T(1) : T(2) * vs;
    q.gid = p.num_regular + (li * L + (n - 1)) * 3 + k;
    q.lpi = std::clamp<int64_t>(li, 0, p.ne - 1);
  } else {
    q.s = x0;
    q.t = x1;
    q.gid = li;
    q.lpi = -1;
  }
  q.gid = std::clamp<int64_t>(q.gid, 0, p.ng - 1);
  q.keep = near ? T(0) : T(1);
  q.ds = (is_e ? T(2) * scale : T(1)) * q.keep;
  return q;
}

// b[d][i]: the d-th derivative of the i-th uniform cubic B-spline at t (ccjax/_eval/bspline.py, cubic_basis);
// zero for d > 3.
template <typename T>
void CubicBasis(T t, int order, T b[kMaxOrder + 1][4]) {
  for (int d = 4; d <= order; ++d) std::fill(b[d], b[d] + 4, T(0));
  const T s = T(1) - t;
  const T t2 = t * t;
  const T t3 = t2 * t;
  const T sixth = T(1) / T(6);  // a product, not a division per entry (round-off apart)
  b[0][0] = s * s * s * sixth;
  b[0][1] = (T(3) * t3 - T(6) * t2 + T(4)) * sixth;
  b[0][2] = (T(-3) * t3 + T(3) * t2 + T(3) * t + T(1)) * sixth;
  b[0][3] = t3 * sixth;
  if (order >= 1) {
    b[1][0] = T(-0.5) * s * s;
    b[1][1] = T(1.5) * t2 - T(2) * t;
    b[1][2] = T(-1.5) * t2 + t + T(0.5);
    b[1][3] = T(0.5) * t2;
  }
  if (order >= 2) {
    b[2][0] = s;
    b[2][1] = T(3) * t - T(2);
    b[2][2] = T(-3) * t + T(1);
    b[2][3] = t;
  }
  if (order >= 3) {
    b[3][0] = T(-1);
    b[3][1] = T(3);
    b[3][2] = T(-3);
    b[3][3] = T(1);
  }
}

// Chain rule through the frame x = A (u, v) + b: d/du = a00 d/dx0 + a10 d/dx1,
// d/dv = a01 d/dx0 + a11 d/dx1. coef[r][p]: the weight of the leaf-frame derivative
// d^n / dx0^(n-p) dx1^p in output row r (of order n).
template <typename T>
struct Chain {
  T coef[kMaxRows][kMaxOrder + 1];
  int na[kMaxRows], nb[kMaxRows];  // row r is d^(na + nb) / du^na dv^nb

  Chain(const Leaf<T>& q, int order) {
    int r = 0;
    for (int n = 0; n <= order; ++n) {
      for (int b = 0; b <= n; ++b, ++r) {
        const int a = n - b;
        na[r] = a;
        nb[r] = b;
        T poly[kMaxOrder + 1] = {T(1)};
        int deg = 0;
        auto times = [&](T c0, T c1) {  // poly *= (c0 D0 + c1 D1)
          T out[kMaxOrder + 1] = {};
          for (int i = 0; i <= deg; ++i) {
            out[i] += poly[i] * c0;
            out[i + 1] += poly[i] * c1;
          }
          ++deg;
          std::copy(out, out + kMaxOrder + 1, poly);
        };
        for (int i = 0; i < a; ++i) times(q.a00, q.a10);
        for (int i = 0; i < b; ++i) times(q.a01, q.a11);
        std::copy(poly, poly + kMaxOrder + 1, coef[r]);
      }
    }
  }
};

// ds^n (the sub-patch scale of an order-n derivative, keep included).
template <typename T>
void ScalePowers(T ds, T out[kMaxOrder + 1]) {
  out[0] = T(1);
  out[1] = ds;
  for (int n = 2; n <= kMaxOrder; ++n) out[n] = out[n - 1] * ds;
}

// vals (nd, 3) of one query.
template <typename T>
void EvaluateOne(const Leaf<T>& q, const T* grids, const T* lp, int order, T* out) {
  T bu[kMaxOrder + 1][4], bv[kMaxOrder + 1][4];
  CubicBasis(q.s, order, bu);
  CubicBasis(q.t, order, bv);
  const T* G = grids + 48 * q.gid;  // [j (v)][i (u)][c]
  // u-contraction: r[du][j][c] (du <= 3: higher derivatives of the basis vanish)
  const int ou = std::min(order, 3);
  T r[4][4][3];
  for (int du = 0; du <= ou; ++du)
    for (int j = 0; j < 4; ++j)
      for (int c = 0; c < 3; ++c) {
        const T* g = G + 12 * j + c;
        r[du][j][c] = bu[du][0] * g[0] + bu[du][1] * g[3] + bu[du][2] * g[6] + bu[du][3] * g[9];
      }
  auto vc = [&](int dv, int du, int c) -> T {
    if (du > 3 || dv > 3) return T(0);
    return bv[dv][0] * r[du][0][c] + bv[dv][1] * r[du][1][c] + bv[dv][2] * r[du][2][c] +
           bv[dv][3] * r[du][3][c];
  };
  for (int c = 0; c < 3; ++c) {
    const T off = q.lpi >= 0 ? lp[3 * q.lpi + c] : T(0);
    out[c] = vc(0, 0, c) * q.keep + off;
  }
  if (order == 0) return;
  T dsn[kMaxOrder + 1];
  ScalePowers(q.ds, dsn);
  const Chain<T> ch(q, order);
  int row = 1;
  for (int n = 1; n <= order; ++n) {
    T x[kMaxOrder + 1][3];  // leaf-frame derivatives d^n / dx0^(n-p) dx1^p
    for (int p = 0; p <= n; ++p)
      for (int c = 0; c < 3; ++c) x[p][c] = vc(p, n - p, c) * dsn[n];
    for (int b = 0; b <= n; ++b, ++row)
      for (int c = 0; c < 3; ++c) {
        T acc = ch.coef[row][0] * x[0][c];
        for (int p = 1; p <= n; ++p) acc += ch.coef[row][p] * x[p][c];
        out[3 * row + c] = acc;
      }
  }
}

// vals (nd, 3) of one query for order O in 0..2, the loops unrolled at compile time (the
// same sums as EvaluateOne and kernel._block, in the same order).
template <typename T, int O>
void EvaluateFixed(const Leaf<T>& q, const T* grids, const T* lp, T* out) {
  static_assert(O >= 0 && O <= 2, "fixed orders are 0..2");
  T bu[kMaxOrder + 1][4], bv[kMaxOrder + 1][4];
  CubicBasis(q.s, O, bu);
  CubicBasis(q.t, O, bv);
  const T* G = grids + 48 * q.gid;  // [j (v)][i (u)][c]
  T r[O + 1][4][3];
  for (int du = 0; du <= O; ++du)
    for (int j = 0; j < 4; ++j)
      for (int c = 0; c < 3; ++c) {
        const T* g = G + 12 * j + c;
        r[du][j][c] = bu[du][0] * g[0] + bu[du][1] * g[3] + bu[du][2] * g[6] + bu[du][3] * g[9];
      }
  auto vc = [&](int dv, int du, int c) -> T {
    return bv[dv][0] * r[du][0][c] + bv[dv][1] * r[du][1][c] + bv[dv][2] * r[du][2][c] +
           bv[dv][3] * r[du][3][c];
  };
  for (int c = 0; c < 3; ++c) out[c] = vc(0, 0, c) * q.keep + (q.lpi >= 0 ? lp[3 * q.lpi + c] : T(0));
  if constexpr (O >= 1) {
    for (int c = 0; c < 3; ++c) {
      const T xu = vc(0, 1, c) * q.ds, xv = vc(1, 0, c) * q.ds;
      out[3 + c] = q.a00 * xu + q.a10 * xv;
      out[6 + c] = q.a01 * xu + q.a11 * xv;
    }
  }
  if constexpr (O >= 2) {
    const T ds2 = q.ds * q.ds;
    const T A[2][2] = {{q.a00, q.a01}, {q.a10, q.a11}};
    for (int c = 0; c < 3; ++c) {
      const T xx = vc(0, 2, c) * ds2, xy = vc(1, 1, c) * ds2, yy = vc(2, 0, c) * ds2;
      auto h = [&](int p, int e) {
        return A[0][p] * A[0][e] * xx + (A[0][p] * A[1][e] + A[1][p] * A[0][e]) * xy +
               A[1][p] * A[1][e] * yy;
      };
      out[9 + c] = h(0, 0);
      out[12 + c] = h(0, 1);
      out[15 + c] = h(1, 1);
    }
  }
}

// The unit normal du x dv of rows 1, 2 of vals (kernel.unit_normals): each tangent scaled by
// its largest entry first (scale-free), zero where du x dv is zero.
template <typename T>
void UnitNormal(const T* vals, T* n) {
  T a[3], b[3];
  for (int k = 0; k < 2; ++k) {
    const T* d = vals + 3 * (k + 1);
    T* o = k == 0 ? a : b;
    const T m = std::max(std::max(std::abs(d[0]), std::abs(d[1])), std::abs(d[2]));
    for (int c = 0; c < 3; ++c) o[c] = m > T(0) ? d[c] / m : T(0);
  }
  const T x = a[1] * b[2] - a[2] * b[1];
  const T y = a[2] * b[0] - a[0] * b[2];
  const T z = a[0] * b[1] - a[1] * b[0];
  const T nn = x * x + y * y + z * z;
  const T r = nn > T(0) ? std::sqrt(nn) : T(1);
  const bool ok = nn > T(0);
  n[0] = ok ? x / r : T(0);
  n[1] = ok ? y / r : T(0);
  n[2] = ok ? z / r : T(0);
}

// w (nd, 16) of one query: vals[r, c] = sum_s w[r, s] G[s, c] (+ the limit point in row 0).
template <typename T>
void WeightsOne(const Leaf<T>& q, int order, T* w) {
  T bu[kMaxOrder + 1][4], bv[kMaxOrder + 1][4];
  CubicBasis(q.s, order, bu);
  CubicBasis(q.t, order, bv);
  for (int j = 0; j < 4; ++j)
    for (int i = 0; i < 4; ++i) w[4 * j + i] = bu[0][i] * bv[0][j] * q.keep;
  if (order == 0) return;
  T dsn[kMaxOrder + 1];
  ScalePowers(q.ds, dsn);
  const Chain<T> ch(q, order);
  int row = 1;
  for (int n = 1; n <= order; ++n)
    for (int b = 0; b <= n; ++b, ++row)
      for (int j = 0; j < 4; ++j)
        for (int i = 0; i < 4; ++i) {
          T acc = T(0);
          for (int p = 0; p <= n; ++p) acc += ch.coef[row][p] * (bu[n - p][i] * bv[p][j]);
          w[16 * row + 4 * j + i] = acc * dsn[n];
        }
}

// ----------------------------------------------------------------------------- handlers

std::vector<int64_t> BatchShape(ffi::Span<const int64_t> dims, int core) {
  return std::vector<int64_t>(dims.begin(), dims.end() - core);
}

int64_t Product(const std::vector<int64_t>& v) {
  int64_t p = 1;
  for (int64_t d : v) p *= d;
  return p;
}

ffi::Error CheckAttrs(int64_t grid, int64_t levels, int64_t order) {
  if (order < 0 || order > kMaxOrder)
    return ffi::Error::InvalidArgument("ccjax native kernel: order must be 0..6");
  if (grid < 1 || levels < 1 || levels > 60)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad grid / levels");
  return ffi::Error::Success();
}

#define CCJAX_TRY(expr)                                                   \
  do {                                                                    \
    std::string msg_ = (expr);                                            \
    if (!msg_.empty()) return ffi::Error::InvalidArgument(std::move(msg_)); \
  } while (0)

template <ffi::DataType DT>
ffi::Error GridImpl(ffi::Buffer<DT> cell_f, ffi::Buffer<ffi::S32> cell_i, ffi::Buffer<DT> leaf_deep,
                    ffi::Buffer<DT> grids, ffi::Buffer<DT> lp, ffi::Buffer<ffi::S32> face,
                    ffi::Buffer<DT> u, ffi::Buffer<DT> v, int64_t grid, int64_t levels,
                    int64_t num_regular, int64_t order, ffi::ResultBuffer<ffi::S32> flag,
                    ffi::ResultBuffer<DT> normal, ffi::RemainingRets rows) {
  using T = ffi::NativeType<DT>;
  if (auto err = CheckAttrs(grid, levels, order); !err.success()) return err;
  // the output rows (position, d/du, d/dv, ...): one (..., Q, 3) buffer each, so that the
  // caller's fields need no copies out of an interleaved array
  const int nd = NumRows(order);
  if (static_cast<int64_t>(rows.size()) != nd)
    return ffi::Error::InvalidArgument("ccjax native kernel: expected one result per row");
  const auto ndims = normal->dimensions();
  if (ndims.size() < 2 || ndims[ndims.size() - 1] != 3)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad normal shape");
  const std::vector<int64_t> bshape = BatchShape(ndims, 2);
  const int64_t Q = ndims[ndims.size() - 2];
  const auto cdims = cell_f.dimensions(), gdims = grids.dimensions(), ldims = lp.dimensions();
  if (cdims.size() < 2 || gdims.size() < 2 || ldims.size() < 2 || gdims[gdims.size() - 1] != 48)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad operand shapes");
  const auto ddims = leaf_deep.dimensions();
  if (ddims.size() < 1) return ffi::Error::InvalidArgument("ccjax native kernel: bad leaf_deep");
  Params p{grid, levels, num_regular, order, cdims[cdims.size() - 2], gdims[gdims.size() - 2],
           ldims[ldims.size() - 2], ddims[ddims.size() - 1]};
  if (p.nc < 1 || p.ng < 1 || p.ne < 1 || p.nd < 1)
    return ffi::Error::InvalidArgument("ccjax native kernel: empty cell / grid / limit-point table");
  Operand<const T> oc, od, og, ol, ou, ov;
  Operand<const int32_t> oi, of;
  Operand<T> orow[kMaxRows], onrm;
  Operand<int32_t> oflag;
  CCJAX_TRY(MakeOperand<const T>("cell_f", cell_f.typed_data(), cdims, 2, bshape, &oc));
  CCJAX_TRY(MakeOperand<const T>("leaf_deep", leaf_deep.typed_data(), ddims, 1, bshape, &od));
  CCJAX_TRY(MakeOperand<const int32_t>("cell_i", cell_i.typed_data(), cell_i.dimensions(), 2, bshape, &oi));
  CCJAX_TRY(MakeOperand<const T>("grids", grids.typed_data(), gdims, 2, bshape, &og));
  CCJAX_TRY(MakeOperand<const T>("lp", lp.typed_data(), ldims, 2, bshape, &ol));
  CCJAX_TRY(MakeOperand<const int32_t>("face", face.typed_data(), face.dimensions(), 1, bshape, &of));
  CCJAX_TRY(MakeOperand<const T>("u", u.typed_data(), u.dimensions(), 1, bshape, &ou));
  CCJAX_TRY(MakeOperand<const T>("v", v.typed_data(), v.dimensions(), 1, bshape, &ov));
  for (int r = 0; r < nd; ++r) {
    auto row = rows.get<ffi::Buffer<DT>>(r);
    if (!row.has_value()) return row.error();
    const auto rdims = (*row)->dimensions();
    if (rdims.size() != ndims.size() || rdims[rdims.size() - 1] != 3 || rdims[rdims.size() - 2] != Q)
      return ffi::Error::InvalidArgument("ccjax native kernel: bad row shape");
    CCJAX_TRY(MakeOperand<T>("row", (*row)->typed_data(), rdims, 2, bshape, &orow[r]));
  }
  CCJAX_TRY(MakeOperand<int32_t>("flag", flag->typed_data(), flag->dimensions(), 1, bshape, &oflag));
  CCJAX_TRY(MakeOperand<T>("normal", normal->typed_data(), ndims, 2, bshape, &onrm));
  const int64_t nblk = (Q + kBlock - 1) / kBlock;
  ParallelFor(Product(bshape) * nblk, [&](int64_t task) {
    const int64_t b = task / nblk;
    const int64_t q0 = (task % nblk) * kBlock, q1 = std::min(Q, q0 + kBlock);
    const T *cf = oc.at(b, bshape), *dp = od.at(b, bshape), *G = og.at(b, bshape),
            *L = ol.at(b, bshape);
    const T *uu = ou.at(b, bshape), *vv = ov.at(b, bshape);
    const int32_t *ci = oi.at(b, bshape), *ff = of.at(b, bshape);
    T* out[kMaxRows];
    for (int r = 0; r < nd; ++r) out[r] = orow[r].at(b, bshape);
    T* nrm = onrm.at(b, bshape);
    int32_t* fl = oflag.at(b, bshape);
    // in groups: locate the group's queries and prefetch their grid rows (random gathers
    // from a table larger than the cache), then evaluate them
    Leaf<T> leaves[kGroup];
    for (int64_t g0 = q0; g0 < q1; g0 += kGroup) {
      const int64_t ng = std::min<int64_t>(kGroup, q1 - g0);
      for (int64_t i = 0; i < ng; ++i) {
        leaves[i] = Locate<T>(cf, ci, dp, p, ff[g0 + i], uu[g0 + i], vv[g0 + i]);
        Prefetch(G + 48 * leaves[i].gid, 48 * sizeof(T));
      }
      for (int64_t i = 0; i < ng; ++i) {
        const int64_t q = g0 + i;
        const Leaf<T>& leaf = leaves[i];
        fl[q] = leaf.flag;
        T o[3 * kMaxRows];
        switch (order) {
          case 0: EvaluateFixed<T, 0>(leaf, G, L, o); break;
          case 1: EvaluateFixed<T, 1>(leaf, G, L, o); break;
          case 2: EvaluateFixed<T, 2>(leaf, G, L, o); break;
          default: EvaluateOne<T>(leaf, G, L, static_cast<int>(order), o);
        }
        for (int r = 0; r < nd; ++r)
          for (int c = 0; c < 3; ++c) out[r][3 * q + c] = o[3 * r + c];
        T* n = nrm + 3 * q;
        if (order >= 1) {
          UnitNormal<T>(o, n);
        } else {
          n[0] = n[1] = n[2] = T(0);
        }
      }
    }
  });
  return ffi::Error::Success();
}

// The transpose of EvaluateFixed<T, O> in the grid: g[3 (4 j + i) + c] += sum over the rows
// r of w[r, (j, i)] ct[r, c], through the leaf-frame derivative pairs (du, dv) of the
// sub-patch basis (the chain rule's coefficients applied to ct first); the limit point's
// part (ct row 0) is the caller's.
template <typename T, int O>
void TransposeFixed(const Leaf<T>& q, const T* ct, T* g) {
  static_assert(O >= 0 && O <= 2, "fixed orders are 0..2");
  T bu[kMaxOrder + 1][4], bv[kMaxOrder + 1][4];
  CubicBasis(q.s, O, bu);
  CubicBasis(q.t, O, bv);
  // e[du][dv][c]: the cotangent of the leaf-frame derivative d^(du+dv) / dx0^du dx1^dv
  T e[3][3][3] = {};
  for (int c = 0; c < 3; ++c) e[0][0][c] = ct[c] * q.keep;
  if constexpr (O >= 1) {
    for (int c = 0; c < 3; ++c) {
      e[1][0][c] = (q.a00 * ct[3 + c] + q.a01 * ct[6 + c]) * q.ds;
      e[0][1][c] = (q.a10 * ct[3 + c] + q.a11 * ct[6 + c]) * q.ds;
    }
  }
  if constexpr (O >= 2) {
    const T ds2 = q.ds * q.ds;
    const T A[2][2] = {{q.a00, q.a01}, {q.a10, q.a11}};
    const int pe[3][2] = {{0, 0}, {0, 1}, {1, 1}};  // rows duu, duv, dvv
    for (int c = 0; c < 3; ++c) {
      T xx = T(0), xy = T(0), yy = T(0);
      for (int r = 0; r < 3; ++r) {
        const int pp = pe[r][0], ee = pe[r][1];
        const T cr = ct[9 + 3 * r + c];
        xx += A[0][pp] * A[0][ee] * cr;
        xy += (A[0][pp] * A[1][ee] + A[1][pp] * A[0][ee]) * cr;
        yy += A[1][pp] * A[1][ee] * cr;
      }
      e[2][0][c] = xx * ds2;
      e[1][1][c] = xy * ds2;
      e[0][2][c] = yy * ds2;
    }
  }
  for (int j = 0; j < 4; ++j) {
    // f[du][c] = sum_dv bv[dv][j] e[du][dv][c]
    T f[3][3];
    for (int du = 0; du <= O; ++du)
      for (int c = 0; c < 3; ++c) {
        T a = T(0);
        for (int dv = 0; dv + du <= O; ++dv) a += bv[dv][j] * e[du][dv][c];
        f[du][c] = a;
      }
    for (int i = 0; i < 4; ++i) {
      T* gp = g + 12 * j + 3 * i;
      for (int c = 0; c < 3; ++c) {
        T a = T(0);
        for (int du = 0; du <= O; ++du) a += bu[du][i] * f[du][c];
        gp[c] += a;
      }
    }
  }
}

// The transpose of the values' linear map in (grids, lp): dgrids[gid[q], 3 s + c] +=
// sum_r w[q, r, s] ct[q, r, c], dlp[lpi[q], c] += ct[q, 0, c] (eigen leaves), the weights
// w of WeightsOne recomputed per query. Each thread accumulates into its own zeroed copy of
// (dgrids, dlp) (random queries scatter anywhere); the copies are summed at the end.
template <ffi::DataType DT>
ffi::Error GridTImpl(ffi::Buffer<DT> cell_f, ffi::Buffer<ffi::S32> cell_i, ffi::Buffer<DT> leaf_deep,
                     ffi::Buffer<ffi::S32> face, ffi::Buffer<DT> u, ffi::Buffer<DT> v,
                     ffi::Buffer<DT> ct, int64_t grid, int64_t levels, int64_t num_regular,
                     int64_t order, ffi::ResultBuffer<DT> dgrids, ffi::ResultBuffer<DT> dlp) {
  using T = ffi::NativeType<DT>;
  if (auto err = CheckAttrs(grid, levels, order); !err.success()) return err;
  const auto gdims = dgrids->dimensions(), ldims = dlp->dimensions(), tdims = ct.dimensions();
  if (gdims.size() < 2 || ldims.size() < 2 || tdims.size() < 3 || gdims[gdims.size() - 1] != 48 ||
      ldims[ldims.size() - 1] != 3)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad transpose shapes");
  const std::vector<int64_t> bshape = BatchShape(gdims, 2);
  const int nd = NumRows(order);
  if (tdims[tdims.size() - 2] != nd || tdims[tdims.size() - 1] != 3)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad cotangent shape");
  const int64_t Q = tdims[tdims.size() - 3];
  const auto cdims = cell_f.dimensions(), ddims = leaf_deep.dimensions();
  if (cdims.size() < 2 || ddims.size() < 1)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad cell_f / leaf_deep");
  const int64_t ng = gdims[gdims.size() - 2], ne = ldims[ldims.size() - 2];
  Params p{grid, levels, num_regular, order, cdims[cdims.size() - 2], ng, ne, ddims[ddims.size() - 1]};
  if (p.nc < 1 || p.ng < 1 || p.ne < 1 || p.nd < 1)
    return ffi::Error::InvalidArgument("ccjax native kernel: empty cell / grid / limit-point table");
  Operand<const T> oc, od, ou, ov, oct;
  Operand<const int32_t> oi, of;
  Operand<T> og, ol;
  CCJAX_TRY(MakeOperand<const T>("cell_f", cell_f.typed_data(), cdims, 2, bshape, &oc));
  CCJAX_TRY(MakeOperand<const int32_t>("cell_i", cell_i.typed_data(), cell_i.dimensions(), 2, bshape, &oi));
  CCJAX_TRY(MakeOperand<const T>("leaf_deep", leaf_deep.typed_data(), ddims, 1, bshape, &od));
  CCJAX_TRY(MakeOperand<const int32_t>("face", face.typed_data(), face.dimensions(), 1, bshape, &of));
  CCJAX_TRY(MakeOperand<const T>("u", u.typed_data(), u.dimensions(), 1, bshape, &ou));
  CCJAX_TRY(MakeOperand<const T>("v", v.typed_data(), v.dimensions(), 1, bshape, &ov));
  CCJAX_TRY(MakeOperand<const T>("ct", ct.typed_data(), tdims, 3, bshape, &oct));
  CCJAX_TRY(MakeOperand<T>("dgrids", dgrids->typed_data(), gdims, 2, bshape, &og));
  CCJAX_TRY(MakeOperand<T>("dlp", dlp->typed_data(), ldims, 2, bshape, &ol));
  const int64_t nblk = (Q + kBlock - 1) / kBlock;
  const int64_t nthreads = std::max<int64_t>(1, std::min<int64_t>(NumThreads(), nblk));
  const int64_t size = ng * 48 + ne * 3;
  std::vector<T> acc(static_cast<size_t>((nthreads - 1) * size));  // worker 0 writes the output
  for (int64_t b = 0; b < Product(bshape); ++b) {
    T* G = og.at(b, bshape);
    T* L = ol.at(b, bshape);
    std::fill(G, G + ng * 48, T(0));
    std::fill(L, L + ne * 3, T(0));
    std::fill(acc.begin(), acc.end(), T(0));
    const T *cf = oc.at(b, bshape), *dp = od.at(b, bshape), *uu = ou.at(b, bshape),
            *vv = ov.at(b, bshape), *cc = oct.at(b, bshape);
    const int32_t *ci = oi.at(b, bshape), *ff = of.at(b, bshape);
    // one contiguous range of queries and one accumulator per task: the same sums in the
    // same order for a given thread count, whichever thread runs a task
    const int64_t per = (Q + nthreads - 1) / nthreads;
    ParallelForWorkers(nthreads, nthreads, [&](int64_t task, int64_t) {
      T* aG = task == 0 ? G : acc.data() + (task - 1) * size;
      T* aL = task == 0 ? L : aG + ng * 48;
      const int64_t q0 = task * per, q1 = std::min(Q, q0 + per);
      T w[kMaxRows * 16];
      Leaf<T> leaves[kGroup];
      for (int64_t g0 = q0; g0 < q1; g0 += kGroup) {
       const int64_t ngr = std::min<int64_t>(kGroup, q1 - g0);
       for (int64_t i = 0; i < ngr; ++i) {  // locate, and prefetch the rows to update
         leaves[i] = Locate<T>(cf, ci, dp, p, ff[g0 + i], uu[g0 + i], vv[g0 + i]);
         Prefetch(aG + 48 * leaves[i].gid, 48 * sizeof(T));
       }
       for (int64_t i = 0; i < ngr; ++i) {
        const int64_t q = g0 + i;
        const Leaf<T>& leaf = leaves[i];
        const T* c = cc + 3 * nd * q;
        T* g = aG + 48 * leaf.gid;
        if (leaf.lpi >= 0)
          for (int k = 0; k < 3; ++k) aL[3 * leaf.lpi + k] += c[k];
        if (order <= 2) {
          switch (order) {
            case 0: TransposeFixed<T, 0>(leaf, c, g); break;
            case 1: TransposeFixed<T, 1>(leaf, c, g); break;
            default: TransposeFixed<T, 2>(leaf, c, g);
          }
          continue;
        }
        WeightsOne<T>(leaf, static_cast<int>(order), w);
        for (int sidx = 0; sidx < 16; ++sidx) {
          T a0 = T(0), a1 = T(0), a2 = T(0);
          for (int r = 0; r < nd; ++r) {
            const T wr = w[16 * r + sidx];
            a0 += wr * c[3 * r];
            a1 += wr * c[3 * r + 1];
            a2 += wr * c[3 * r + 2];
          }
          g[3 * sidx] += a0;
          g[3 * sidx + 1] += a1;
          g[3 * sidx + 2] += a2;
        }
       }
      }
    });
    if (nthreads > 1) {  // sum the other workers' copies into the output, by slices
      const int64_t chunk = 1 << 14, nchunk = (size + chunk - 1) / chunk;
      ParallelForWorkers(nchunk, nthreads, [&](int64_t task, int64_t) {
        const int64_t i0 = task * chunk, i1 = std::min(size, i0 + chunk);
        for (int64_t k = 1; k < nthreads; ++k) {
          const T* a = acc.data() + (k - 1) * size;
          for (int64_t i = i0; i < i1; ++i) {
            if (i < ng * 48) G[i] += a[i]; else L[i - ng * 48] += a[i];
          }
        }
      });
    }
  }
  return ffi::Error::Success();
}

// ----------------------------------------------------------------------------- sparse M

// y = M x (transpose 0) or y = M^T x (transpose 1) for M in CSR (indptr (n + 1,), indices
// (nnz,), data (nnz,)) and x with C columns: the leaf control points from the cage's
// vertices (engine.points), and its transpose for reverse mode. Forward: rows cut in
// contiguous ranges, each row summed in index order. Transpose: each thread scatters its
// contiguous range of rows into a private copy of y (worker 0 into y itself), summed at the
// end: the same sums in the same order for a given thread count.
template <ffi::DataType DT>
ffi::Error SpmvImpl(ffi::Buffer<ffi::S32> indptr, ffi::Buffer<ffi::S32> indices,
                    ffi::Buffer<DT> data, ffi::Buffer<DT> x, int64_t transpose,
                    ffi::ResultBuffer<DT> y) {
  using T = ffi::NativeType<DT>;
  const auto xd = x.dimensions(), yd = y->dimensions();
  if (indptr.dimensions().size() != 1 || indices.dimensions().size() != 1 ||
      data.dimensions().size() != 1 || xd.size() != 2 || yd.size() != 2 || xd[1] != yd[1])
    return ffi::Error::InvalidArgument("ccjax native spmv: bad shapes");
  const int64_t n = indptr.dimensions()[0] - 1;
  const int64_t nnz = indices.dimensions()[0];
  const int64_t C = xd[1];
  const int64_t nx = xd[0], ny = yd[0];
  if (n < 0 || data.dimensions()[0] != nnz || (transpose ? (nx != n) : (ny != n)))
    return ffi::Error::InvalidArgument(
        "ccjax native spmv: bad shapes (rows " + std::to_string(n) + ", nnz " +
        std::to_string(nnz) + ", data " + std::to_string(data.dimensions()[0]) + ", x " +
        std::to_string(nx) + ", y " + std::to_string(ny) + ")");
  const int32_t* ip = indptr.typed_data();
  const int32_t* ix = indices.typed_data();
  const T* w = data.typed_data();
  const T* X = x.typed_data();
  T* Y = y->typed_data();
  const int64_t ncols = transpose ? ny : nx;  // M's columns
  // rows may use a prefix of the entries (an all-zero indptr: every row empty, as a zero
  // tangent of the Surface's tables is); anything that would read out of range is refused
  if (n >= 0 && ip[0] != 0)
    return ffi::Error::InvalidArgument("ccjax native spmv: bad indptr (starts at " +
                                       std::to_string(ip[0]) + ")");
  for (int64_t r = 0; r < n; ++r)
    if (ip[r + 1] < ip[r] || ip[r + 1] > nnz)
      return ffi::Error::InvalidArgument("ccjax native spmv: bad indptr at row " +
                                         std::to_string(r) + " (" + std::to_string(ip[r]) +
                                         ", " + std::to_string(ip[r + 1]) + ", " +
                                         std::to_string(nnz) + " entries)");
  for (int64_t k = 0; k < nnz; ++k)
    if (ix[k] < 0 || ix[k] >= ncols)
      return ffi::Error::InvalidArgument("ccjax native spmv: column index out of range");
  const int64_t nthreads = std::max<int64_t>(1, std::min<int64_t>(NumThreads(), (nnz + 65535) / 65536));
  const int64_t per = (n + nthreads - 1) / std::max<int64_t>(nthreads, 1);
  if (!transpose) {
    ParallelForWorkers(nthreads, nthreads, [&](int64_t task, int64_t) {
      const int64_t r1 = std::min(n, (task + 1) * per);
      for (int64_t r = task * per; r < r1; ++r) {
        T* out = Y + C * r;
        for (int64_t c = 0; c < C; ++c) out[c] = T(0);
        for (int32_t k = ip[r]; k < ip[r + 1]; ++k) {
          const T a = w[k];
          const T* xr = X + C * static_cast<int64_t>(ix[k]);
          for (int64_t c = 0; c < C; ++c) out[c] += a * xr[c];
        }
      }
    });
    return ffi::Error::Success();
  }
  const int64_t size = ny * C;
  std::vector<T> acc(static_cast<size_t>((nthreads - 1) * size), T(0));
  std::fill(Y, Y + size, T(0));
  ParallelForWorkers(nthreads, nthreads, [&](int64_t task, int64_t) {
    T* a = task == 0 ? Y : acc.data() + (task - 1) * size;
    const int64_t r1 = std::min(n, (task + 1) * per);
    for (int64_t r = task * per; r < r1; ++r) {
      const T* xr = X + C * r;
      for (int32_t k = ip[r]; k < ip[r + 1]; ++k) {
        const T wk = w[k];
        T* out = a + C * static_cast<int64_t>(ix[k]);
        for (int64_t c = 0; c < C; ++c) out[c] += wk * xr[c];
      }
    }
  });
  for (int64_t k = 1; k < nthreads; ++k) {
    const T* a = acc.data() + (k - 1) * size;
    for (int64_t i = 0; i < size; ++i) Y[i] += a[i];
  }
  return ffi::Error::Success();
}

}  // namespace

#define CCJAX_GRID_BINDING(DT)                     \
  ffi::Ffi::Bind()                                 \
      .Arg<ffi::Buffer<DT>>()        /* cell_f */  \
      .Arg<ffi::Buffer<ffi::S32>>()  /* cell_i */  \
      .Arg<ffi::Buffer<DT>>()        /* leaf_deep */ \
      .Arg<ffi::Buffer<DT>>()        /* grids */   \
      .Arg<ffi::Buffer<DT>>()        /* lp */      \
      .Arg<ffi::Buffer<ffi::S32>>()  /* face */    \
      .Arg<ffi::Buffer<DT>>()        /* u */       \
      .Arg<ffi::Buffer<DT>>()        /* v */       \
      .Attr<int64_t>("grid")                       \
      .Attr<int64_t>("levels")                     \
      .Attr<int64_t>("num_regular")                \
      .Attr<int64_t>("order")                      \
      .Ret<ffi::Buffer<ffi::S32>>()  /* flag */    \
      .Ret<ffi::Buffer<DT>>()        /* normal */  \
      .RemainingRets()               /* the rows */

#define CCJAX_GRID_T_BINDING(DT)                   \
  ffi::Ffi::Bind()                                 \
      .Arg<ffi::Buffer<DT>>()        /* cell_f */  \
      .Arg<ffi::Buffer<ffi::S32>>()  /* cell_i */  \
      .Arg<ffi::Buffer<DT>>()        /* leaf_deep */ \
      .Arg<ffi::Buffer<ffi::S32>>()  /* face */    \
      .Arg<ffi::Buffer<DT>>()        /* u */       \
      .Arg<ffi::Buffer<DT>>()        /* v */       \
      .Arg<ffi::Buffer<DT>>()        /* ct */      \
      .Attr<int64_t>("grid")                       \
      .Attr<int64_t>("levels")                     \
      .Attr<int64_t>("num_regular")                \
      .Attr<int64_t>("order")                      \
      .Ret<ffi::Buffer<DT>>()        /* dgrids */  \
      .Ret<ffi::Buffer<DT>>()        /* dlp */

XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxGridF32, GridImpl<ffi::F32>, CCJAX_GRID_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxGridF64, GridImpl<ffi::F64>, CCJAX_GRID_BINDING(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxGridTF32, GridTImpl<ffi::F32>, CCJAX_GRID_T_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxGridTF64, GridTImpl<ffi::F64>, CCJAX_GRID_T_BINDING(ffi::F64));

#define CCJAX_SPMV_BINDING(DT)                     \
  ffi::Ffi::Bind()                                 \
      .Arg<ffi::Buffer<ffi::S32>>()  /* indptr */  \
      .Arg<ffi::Buffer<ffi::S32>>()  /* indices */ \
      .Arg<ffi::Buffer<DT>>()        /* data */    \
      .Arg<ffi::Buffer<DT>>()        /* x */       \
      .Attr<int64_t>("transpose")                  \
      .Ret<ffi::Buffer<DT>>()        /* y */

XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxSpmvF32, SpmvImpl<ffi::F32>, CCJAX_SPMV_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxSpmvF64, SpmvImpl<ffi::F64>, CCJAX_SPMV_BINDING(ffi::F64));

template <typename F>
nb::capsule Capsule(F* fn) {
  return nb::capsule(reinterpret_cast<void*>(fn));
}

NB_MODULE(_native, m) {
  m.doc() = "ccjax's native CPU grid kernel (XLA FFI handlers)";
  m.def("registrations", []() {
    nb::dict d;
    d["ccjax_grid_f32"] = Capsule(CcjaxGridF32);
    d["ccjax_grid_f64"] = Capsule(CcjaxGridF64);
    d["ccjax_grid_t_f32"] = Capsule(CcjaxGridTF32);
    d["ccjax_grid_t_f64"] = Capsule(CcjaxGridTF64);
    d["ccjax_spmv_f32"] = Capsule(CcjaxSpmvF32);
    d["ccjax_spmv_f64"] = Capsule(CcjaxSpmvF64);
    return d;
  }, "FFI target name -> PyCapsule of its handler");
  m.def("num_threads", &NumThreads,
        "threads a kernel call uses: $CCJAX_NATIVE_THREADS, else the hardware concurrency");
  m.attr("ffi_api_version") = nb::make_tuple(XLA_FFI_API_MAJOR, XLA_FFI_API_MINOR);
  m.attr("max_order") = kMaxOrder;
}
