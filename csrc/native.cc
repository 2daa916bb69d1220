// The native CPU grid kernel of ccjax (C++17, XLA FFI typed API, nanobind module).
//
// The specification is ``grid_kernel`` / ``_block`` in ccjax/_eval/kernel.py; this file
// computes the same numbers (same formulas, same order of operations where it matters) for
// float32 and float64. Two handlers per dtype:
//
//   ccjax_grid_{f32,f64}:    (cell_f, cell_i, grids, lp, face, u, v) -> (vals (Q, nd, 3), flag (Q,))
//   ccjax_weights_{f32,f64}: (cell_f, cell_i, face, u, v) -> (gid (Q,), lpi (Q,), w (Q, nd, 16))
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

// Runs task(i) for i in [0, ntasks) on up to NumThreads() threads (the caller is one of them).
template <typename F>
void ParallelFor(int64_t ntasks, const F& task) {
  const int64_t nthreads = std::min<int64_t>(NumThreads(), ntasks);
  std::atomic<int64_t> next{0};
  auto work = [&]() {
    for (int64_t i = next.fetch_add(1); i < ntasks; i = next.fetch_add(1)) task(i);
  };
  std::vector<std::thread> pool;
  for (int64_t k = 1; k < nthreads; ++k) {
    try {
      pool.emplace_back(work);
    } catch (const std::system_error&) {
      break;  // no more threads: the ones started (and this one) do the rest
    }
  }
  work();
  for (auto& t : pool) t.join();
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
  int64_t nc, ng, ne;  // cells, grid rows, limit points (for clamping the indices)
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

template <typename T>
int64_t CellCoord(T x, int64_t g) {  // clip(int32(floor(x g)), 0, g - 1); NaN -> 0
  const T f = std::floor(x * static_cast<T>(g));
  if (!(f >= T(0))) return 0;
  if (f > static_cast<T>(g - 1)) return g - 1;
  return static_cast<int64_t>(f);
}

template <typename T>
Leaf<T> Locate(const T* cell_f, const int32_t* cell_i, const Params& p, int64_t face, T u, T v) {
  const int64_t g = p.grid;
  int64_t cell = (face * g + CellCoord(u, g)) * g + CellCoord(v, g);
  cell = std::clamp<int64_t>(cell, 0, p.nc - 1);
  const T* cf = cell_f + 6 * cell;
  const int32_t kind = cell_i[2 * cell];
  const int64_t li = cell_i[2 * cell + 1];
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
  const bool near = is_e && !(m >= std::ldexp(T(1), static_cast<int>(-L)));
  const bool at_v = is_e && !(m >= std::ldexp(T(1), 1 - NCap<T>()));
  q.flag = at_v ? 2 : (near ? 1 : 0);
  // level n = floor(-log2 m) + 1, clipped to 1..L
  int64_t n = 1;
  if (is_e && !near && std::isfinite(m)) {
    int e = 0;
    const T mant = std::frexp(m, &e);
    n = 1 - static_cast<int64_t>(e) + (mant == T(0.5) ? 1 : 0);
  }
  n = std::clamp<int64_t>(n, 1, L);
  const T scale = std::ldexp(T(1), static_cast<int>(n - 1));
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

// b[d][i]: the d-th derivative of the i-th uniform cubic B-spline at t (_bspline.cubic_basis);
// zero for d > 3.
template <typename T>
void CubicBasis(T t, int order, T b[kMaxOrder + 1][4]) {
  for (int d = 4; d <= order; ++d) std::fill(b[d], b[d] + 4, T(0));
  const T s = T(1) - t;
  const T t2 = t * t;
  const T t3 = t2 * t;
  b[0][0] = s * s * s / T(6);
  b[0][1] = (T(3) * t3 - T(6) * t2 + T(4)) / T(6);
  b[0][2] = (T(-3) * t3 + T(3) * t2 + T(3) * t + T(1)) / T(6);
  b[0][3] = t3 / T(6);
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
ffi::Error GridImpl(ffi::Buffer<DT> cell_f, ffi::Buffer<ffi::S32> cell_i, ffi::Buffer<DT> grids,
                    ffi::Buffer<DT> lp, ffi::Buffer<ffi::S32> face, ffi::Buffer<DT> u,
                    ffi::Buffer<DT> v, int64_t grid, int64_t levels, int64_t num_regular,
                    int64_t order, ffi::ResultBuffer<DT> vals, ffi::ResultBuffer<ffi::S32> flag) {
  using T = ffi::NativeType<DT>;
  if (auto err = CheckAttrs(grid, levels, order); !err.success()) return err;
  const auto vdims = vals->dimensions();
  if (vdims.size() < 3) return ffi::Error::InvalidArgument("ccjax native kernel: bad output rank");
  const std::vector<int64_t> bshape = BatchShape(vdims, 3);
  const int64_t Q = vdims[vdims.size() - 3];
  const int nd = NumRows(order);
  if (vdims[vdims.size() - 2] != nd) return ffi::Error::InvalidArgument("ccjax native kernel: bad nd");
  const auto cdims = cell_f.dimensions(), gdims = grids.dimensions(), ldims = lp.dimensions();
  if (cdims.size() < 2 || gdims.size() < 2 || ldims.size() < 2 || gdims[gdims.size() - 1] != 48)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad operand shapes");
  Params p{grid, levels, num_regular, order, cdims[cdims.size() - 2], gdims[gdims.size() - 2],
           ldims[ldims.size() - 2]};
  if (p.nc < 1 || p.ng < 1 || p.ne < 1)
    return ffi::Error::InvalidArgument("ccjax native kernel: empty cell / grid / limit-point table");
  Operand<const T> oc, og, ol, ou, ov;
  Operand<const int32_t> oi, of;
  Operand<T> oval;
  Operand<int32_t> oflag;
  CCJAX_TRY(MakeOperand<const T>("cell_f", cell_f.typed_data(), cdims, 2, bshape, &oc));
  CCJAX_TRY(MakeOperand<const int32_t>("cell_i", cell_i.typed_data(), cell_i.dimensions(), 2, bshape, &oi));
  CCJAX_TRY(MakeOperand<const T>("grids", grids.typed_data(), gdims, 2, bshape, &og));
  CCJAX_TRY(MakeOperand<const T>("lp", lp.typed_data(), ldims, 2, bshape, &ol));
  CCJAX_TRY(MakeOperand<const int32_t>("face", face.typed_data(), face.dimensions(), 1, bshape, &of));
  CCJAX_TRY(MakeOperand<const T>("u", u.typed_data(), u.dimensions(), 1, bshape, &ou));
  CCJAX_TRY(MakeOperand<const T>("v", v.typed_data(), v.dimensions(), 1, bshape, &ov));
  CCJAX_TRY(MakeOperand<T>("vals", vals->typed_data(), vdims, 3, bshape, &oval));
  CCJAX_TRY(MakeOperand<int32_t>("flag", flag->typed_data(), flag->dimensions(), 1, bshape, &oflag));
  const int64_t nblk = (Q + kBlock - 1) / kBlock;
  ParallelFor(Product(bshape) * nblk, [&](int64_t task) {
    const int64_t b = task / nblk;
    const int64_t q0 = (task % nblk) * kBlock, q1 = std::min(Q, q0 + kBlock);
    const T *cf = oc.at(b, bshape), *G = og.at(b, bshape), *L = ol.at(b, bshape);
    const T *uu = ou.at(b, bshape), *vv = ov.at(b, bshape);
    const int32_t *ci = oi.at(b, bshape), *ff = of.at(b, bshape);
    T* out = oval.at(b, bshape);
    int32_t* fl = oflag.at(b, bshape);
    for (int64_t q = q0; q < q1; ++q) {
      const Leaf<T> leaf = Locate<T>(cf, ci, p, ff[q], uu[q], vv[q]);
      fl[q] = leaf.flag;
      EvaluateOne<T>(leaf, G, L, static_cast<int>(order), out + 3 * nd * q);
    }
  });
  return ffi::Error::Success();
}

template <ffi::DataType DT>
ffi::Error WeightsImpl(ffi::Buffer<DT> cell_f, ffi::Buffer<ffi::S32> cell_i,
                       ffi::Buffer<ffi::S32> face, ffi::Buffer<DT> u, ffi::Buffer<DT> v,
                       int64_t grid, int64_t levels, int64_t num_regular, int64_t num_grids,
                       int64_t num_limit_points, int64_t order, ffi::ResultBuffer<ffi::S32> gid,
                       ffi::ResultBuffer<ffi::S32> lpi, ffi::ResultBuffer<DT> w) {
  using T = ffi::NativeType<DT>;
  if (auto err = CheckAttrs(grid, levels, order); !err.success()) return err;
  const auto wdims = w->dimensions();
  if (wdims.size() < 3) return ffi::Error::InvalidArgument("ccjax native kernel: bad output rank");
  const std::vector<int64_t> bshape = BatchShape(wdims, 3);
  const int64_t Q = wdims[wdims.size() - 3];
  const int nd = NumRows(order);
  if (wdims[wdims.size() - 2] != nd || wdims[wdims.size() - 1] != 16)
    return ffi::Error::InvalidArgument("ccjax native kernel: bad weights shape");
  const auto cdims = cell_f.dimensions();
  if (cdims.size() < 2) return ffi::Error::InvalidArgument("ccjax native kernel: bad cell_f");
  Params p{grid, levels, num_regular, order, cdims[cdims.size() - 2], num_grids, num_limit_points};
  if (p.nc < 1 || p.ng < 1 || p.ne < 1)
    return ffi::Error::InvalidArgument("ccjax native kernel: empty cell / grid / limit-point table");
  Operand<const T> oc, ou, ov;
  Operand<const int32_t> oi, of;
  Operand<int32_t> ogid, olpi;
  Operand<T> ow;
  CCJAX_TRY(MakeOperand<const T>("cell_f", cell_f.typed_data(), cdims, 2, bshape, &oc));
  CCJAX_TRY(MakeOperand<const int32_t>("cell_i", cell_i.typed_data(), cell_i.dimensions(), 2, bshape, &oi));
  CCJAX_TRY(MakeOperand<const int32_t>("face", face.typed_data(), face.dimensions(), 1, bshape, &of));
  CCJAX_TRY(MakeOperand<const T>("u", u.typed_data(), u.dimensions(), 1, bshape, &ou));
  CCJAX_TRY(MakeOperand<const T>("v", v.typed_data(), v.dimensions(), 1, bshape, &ov));
  CCJAX_TRY(MakeOperand<int32_t>("gid", gid->typed_data(), gid->dimensions(), 1, bshape, &ogid));
  CCJAX_TRY(MakeOperand<int32_t>("lpi", lpi->typed_data(), lpi->dimensions(), 1, bshape, &olpi));
  CCJAX_TRY(MakeOperand<T>("w", w->typed_data(), wdims, 3, bshape, &ow));
  const int64_t nblk = (Q + kBlock - 1) / kBlock;
  ParallelFor(Product(bshape) * nblk, [&](int64_t task) {
    const int64_t b = task / nblk;
    const int64_t q0 = (task % nblk) * kBlock, q1 = std::min(Q, q0 + kBlock);
    const T *cf = oc.at(b, bshape), *uu = ou.at(b, bshape), *vv = ov.at(b, bshape);
    const int32_t *ci = oi.at(b, bshape), *ff = of.at(b, bshape);
    int32_t *gg = ogid.at(b, bshape), *ll = olpi.at(b, bshape);
    T* ww = ow.at(b, bshape);
    for (int64_t q = q0; q < q1; ++q) {
      const Leaf<T> leaf = Locate<T>(cf, ci, p, ff[q], uu[q], vv[q]);
      gg[q] = static_cast<int32_t>(leaf.gid);
      ll[q] = static_cast<int32_t>(leaf.lpi);
      WeightsOne<T>(leaf, static_cast<int>(order), ww + 16 * nd * q);
    }
  });
  return ffi::Error::Success();
}

}  // namespace

#define CCJAX_GRID_BINDING(DT)                     \
  ffi::Ffi::Bind()                                 \
      .Arg<ffi::Buffer<DT>>()        /* cell_f */  \
      .Arg<ffi::Buffer<ffi::S32>>()  /* cell_i */  \
      .Arg<ffi::Buffer<DT>>()        /* grids */   \
      .Arg<ffi::Buffer<DT>>()        /* lp */      \
      .Arg<ffi::Buffer<ffi::S32>>()  /* face */    \
      .Arg<ffi::Buffer<DT>>()        /* u */       \
      .Arg<ffi::Buffer<DT>>()        /* v */       \
      .Attr<int64_t>("grid")                       \
      .Attr<int64_t>("levels")                     \
      .Attr<int64_t>("num_regular")                \
      .Attr<int64_t>("order")                      \
      .Ret<ffi::Buffer<DT>>()        /* vals */    \
      .Ret<ffi::Buffer<ffi::S32>>()  /* flag */

#define CCJAX_WEIGHTS_BINDING(DT)                  \
  ffi::Ffi::Bind()                                 \
      .Arg<ffi::Buffer<DT>>()        /* cell_f */  \
      .Arg<ffi::Buffer<ffi::S32>>()  /* cell_i */  \
      .Arg<ffi::Buffer<ffi::S32>>()  /* face */    \
      .Arg<ffi::Buffer<DT>>()        /* u */       \
      .Arg<ffi::Buffer<DT>>()        /* v */       \
      .Attr<int64_t>("grid")                       \
      .Attr<int64_t>("levels")                     \
      .Attr<int64_t>("num_regular")                \
      .Attr<int64_t>("num_grids")                  \
      .Attr<int64_t>("num_limit_points")           \
      .Attr<int64_t>("order")                      \
      .Ret<ffi::Buffer<ffi::S32>>()  /* gid */     \
      .Ret<ffi::Buffer<ffi::S32>>()  /* lpi */     \
      .Ret<ffi::Buffer<DT>>()        /* w */

XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxGridF32, GridImpl<ffi::F32>, CCJAX_GRID_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxGridF64, GridImpl<ffi::F64>, CCJAX_GRID_BINDING(ffi::F64));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxWeightsF32, WeightsImpl<ffi::F32>, CCJAX_WEIGHTS_BINDING(ffi::F32));
XLA_FFI_DEFINE_HANDLER_SYMBOL(CcjaxWeightsF64, WeightsImpl<ffi::F64>, CCJAX_WEIGHTS_BINDING(ffi::F64));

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
    d["ccjax_weights_f32"] = Capsule(CcjaxWeightsF32);
    d["ccjax_weights_f64"] = Capsule(CcjaxWeightsF64);
    return d;
  }, "FFI target name -> PyCapsule of its handler");
  m.def("num_threads", &NumThreads,
        "threads a kernel call uses: $CCJAX_NATIVE_THREADS, else the hardware concurrency");
  m.attr("ffi_api_version") = nb::make_tuple(XLA_FFI_API_MAJOR, XLA_FFI_API_MINOR);
  m.attr("max_order") = kMaxOrder;
}
