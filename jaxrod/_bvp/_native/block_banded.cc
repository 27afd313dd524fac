// Structured orthogonal elimination of block-bidiagonal BVP systems, as XLA FFI handlers.
//
// The system (one block row per mesh interval, then the boundary rows):
//
//     A_i X_i + B_i X_{i+1} = r_i,   i = 0..N-1,        C_a X_0 + C_b X_N = r_bc,
//
// with square m x m blocks and possibly coupled boundary rows. The interior nodes are eliminated
// one after the other: a running relation G X_0 + H X_k = s (initially interval 0) is stacked on
// interval k and X_k is eliminated by a Householder QR of [H; A_k] (2m x m). The top m rows give
// X_k from X_0 and X_{k+1}; the bottom m rows are the next relation. At the end the relation and
// the boundary rows form one dense 2m x 2m system for (X_0, X_N), solved by partially pivoted LU.
// Every elimination is orthogonal, so this is a QR factorisation of the column-permuted matrix
// (columns X_1..X_{N-1}, X_0, X_N) and is backward stable whatever the boundary conditions (row
// pivoting alone is not stable once the boundary rows couple X_0 and X_N: S. J. Wright, SIAM J.
// Sci. Comput. 14 (1993) 231-238). One call handles a whole batch: leading dimensions of every
// operand are batch dimensions, broadcast against each other (size 1 = shared), which is what
// `jax.ffi.ffi_call(..., vmap_method="expand_dims")` produces under `vmap`.
//
// Storage per problem, with S = N - 1 elimination steps:
//   refl (S, m, 2m)  Householder vectors     beta (S, m)  their 2 / v.v
//   rmat (S, m, m)   R of each step (upper)  gp, fp (S, m, m)  X_0 and X_{k+1} coefficients
//   flu (2m, 2m)     LU of the final block   piv (2m) int32  its row interchanges
//   logdet, sign     log|det| and sign of det of the whole (N+1)m x (N+1)m matrix, rows and
//                    columns in their natural order (intervals, then boundary rows; X_0..X_N).

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <string>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

using F64 = ffi::Buffer<ffi::F64>;
using I32 = ffi::Buffer<ffi::S32>;
using RF64 = ffi::ResultBuffer<ffi::F64>;
using RI32 = ffi::ResultBuffer<ffi::S32>;

// Leading (batch) dimensions of an operand, broadcast against the batch shape of the results.
struct Operand {
  std::vector<int64_t> stride;  // element stride per batch dimension (0 where broadcast)
  int64_t core = 1;             // elements per problem
};

bool make_operand(ffi::AnyBuffer::Dimensions d, size_t core_rank, const std::vector<int64_t>& batch,
                  Operand& op) {
  if (d.size() < core_rank) return false;
  size_t nb = d.size() - core_rank;
  if (nb > batch.size()) return false;
  op.core = 1;
  for (size_t i = nb; i < d.size(); ++i) op.core *= d[i];
  op.stride.assign(batch.size(), 0);
  size_t off = batch.size() - nb;
  int64_t s = op.core;
  for (size_t ii = nb; ii-- > 0;) {
    if (d[ii] == batch[off + ii] && d[ii] != 1) {
      op.stride[off + ii] = s;
    } else if (d[ii] != 1) {
      return false;
    }
    s *= d[ii];
  }
  return true;
}

int64_t offset(const Operand& op, const std::vector<int64_t>& batch, int64_t index) {
  int64_t off = 0;
  for (size_t i = batch.size(); i-- > 0;) {
    off += (index % batch[i]) * op.stride[i];
    index /= batch[i];
  }
  return off;
}

std::vector<int64_t> batch_of(ffi::AnyBuffer::Dimensions d, size_t core_rank) {
  return std::vector<int64_t>(d.begin(), d.begin() + (d.size() - core_rank));
}

int64_t count(const std::vector<int64_t>& batch) {
  int64_t n = 1;
  for (int64_t b : batch) n *= b;
  return n;
}

// In-place LU with partial pivoting of an n x n row-major matrix; updates logdet and sign.
void lu_factor(int64_t n, double* f, int32_t* piv, double& logdet, double& sign) {
  for (int64_t j = 0; j < n; ++j) {
    int64_t p = j;
    double best = std::fabs(f[j * n + j]);
    for (int64_t i = j + 1; i < n; ++i) {
      double v = std::fabs(f[i * n + j]);
      if (v > best) best = v, p = i;
    }
    piv[j] = static_cast<int32_t>(p);
    if (p != j) {
      for (int64_t c = 0; c < n; ++c) std::swap(f[j * n + c], f[p * n + c]);
      sign = -sign;
    }
    double d = f[j * n + j];
    if (d == 0.0) {
      logdet = -std::numeric_limits<double>::infinity();
      sign = 0.0;
      continue;
    }
    logdet += std::log(std::fabs(d));
    if (d < 0) sign = -sign;
    for (int64_t i = j + 1; i < n; ++i) {
      double l = f[i * n + j] / d;
      f[i * n + j] = l;
      if (l != 0.0)
        for (int64_t c = j + 1; c < n; ++c) f[i * n + c] -= l * f[j * n + c];
    }
  }
}

void lu_solve(int64_t n, const double* f, const int32_t* piv, double* x) {
  for (int64_t j = 0; j < n; ++j)
    if (piv[j] != j) std::swap(x[j], x[piv[j]]);
  for (int64_t i = 1; i < n; ++i) {
    double s = x[i];
    for (int64_t c = 0; c < i; ++c) s -= f[i * n + c] * x[c];
    x[i] = s;
  }
  for (int64_t i = n; i-- > 0;) {
    double s = x[i];
    for (int64_t c = i + 1; c < n; ++c) s -= f[i * n + c] * x[c];
    x[i] = s / f[i * n + i];
  }
}

// Solves F^T x = b in place, with P F = L U.
void lu_solve_t(int64_t n, const double* f, const int32_t* piv, double* x) {
  for (int64_t i = 0; i < n; ++i) {  // U^T y = b
    double s = x[i];
    for (int64_t c = 0; c < i; ++c) s -= f[c * n + i] * x[c];
    x[i] = s / f[i * n + i];
  }
  for (int64_t i = n; i-- > 0;) {  // L^T z = y
    double s = x[i];
    for (int64_t c = i + 1; c < n; ++c) s -= f[c * n + i] * x[c];
    x[i] = s;
  }
  for (int64_t j = n; j-- > 0;)
    if (piv[j] != j) std::swap(x[j], x[piv[j]]);
}

struct Factor {
  double* refl;
  double* beta;
  double* rmat;
  double* gp;
  double* fp;
  double* flu;
  int32_t* piv;
};

// Factorises one problem. `out` pointers may be null (determinant only): then `work` supplies
// the final block and pivots.
template <int M>
void factor_one(int64_t num, int64_t m_dyn, const double* a, const double* b, const double* ca,
                const double* cb, const Factor* out, double* logdet_out, double* sign_out,
                std::vector<double>& work, std::vector<int32_t>& iwork) {
  const int64_t m = M > 0 ? M : m_dyn;
  const int64_t mm = m * m, r2 = 2 * m, c3 = 3 * m;
  work.resize(static_cast<size_t>(r2 * c3 + 2 * mm + r2 * r2));
  iwork.resize(static_cast<size_t>(r2));
  double* w = work.data();          // 2m x 3m: columns X_k | X_0 | X_{k+1}
  double* g = w + r2 * c3;          // relation: G (X_0) and H (X_k)
  double* h = g + mm;
  double* fin = h + mm;
  double logdet = 0.0, sign = 1.0;
  std::memcpy(g, a, sizeof(double) * mm);
  std::memcpy(h, b, sizeof(double) * mm);
  for (int64_t k = 1; k < num; ++k) {
    const double* ak = a + k * mm;
    const double* bk = b + k * mm;
    for (int64_t i = 0; i < m; ++i) {
      double* top = w + i * c3;
      double* bot = w + (m + i) * c3;
      for (int64_t c = 0; c < m; ++c) {
        top[c] = h[i * m + c];
        top[m + c] = g[i * m + c];
        top[2 * m + c] = 0.0;
        bot[c] = ak[i * m + c];
        bot[m + c] = 0.0;
        bot[2 * m + c] = bk[i * m + c];
      }
    }
    double* v_store = out ? out->refl + (k - 1) * m * r2 : nullptr;
    double* beta_store = out ? out->beta + (k - 1) * m : nullptr;
    double v[64];
    std::vector<double> vbig;
    double* vp = v;
    if (r2 > 64) {
      vbig.resize(static_cast<size_t>(r2));
      vp = vbig.data();
    }
    for (int64_t j = 0; j < m; ++j) {
      double norm2 = 0.0;
      for (int64_t i = j; i < r2; ++i) norm2 += w[i * c3 + j] * w[i * c3 + j];
      double beta = 0.0;
      for (int64_t i = 0; i < r2; ++i) vp[i] = 0.0;
      if (norm2 > 0.0) {
        double norm = std::sqrt(norm2);
        double xj = w[j * c3 + j];
        double alpha = xj >= 0 ? -norm : norm;
        for (int64_t i = j + 1; i < r2; ++i) vp[i] = w[i * c3 + j];
        vp[j] = xj - alpha;
        double vv = 0.0;
        for (int64_t i = j; i < r2; ++i) vv += vp[i] * vp[i];
        beta = 2.0 / vv;
        for (int64_t c = j + 1; c < c3; ++c) {
          double s = 0.0;
          for (int64_t i = j; i < r2; ++i) s += vp[i] * w[i * c3 + c];
          s *= beta;
          if (s != 0.0)
            for (int64_t i = j; i < r2; ++i) w[i * c3 + c] -= s * vp[i];
        }
        w[j * c3 + j] = alpha;
        for (int64_t i = j + 1; i < r2; ++i) w[i * c3 + j] = 0.0;
        sign = -sign;  // one reflection
        logdet += std::log(norm);
        if (alpha < 0) sign = -sign;
      } else {
        logdet = -std::numeric_limits<double>::infinity();
        sign = 0.0;
      }
      if (v_store) {
        std::memcpy(v_store + j * r2, vp, sizeof(double) * r2);
        beta_store[j] = beta;
      }
    }
    for (int64_t i = 0; i < m; ++i) {
      if (out) {
        double* rr = out->rmat + (k - 1) * mm + i * m;
        double* gg = out->gp + (k - 1) * mm + i * m;
        double* ff = out->fp + (k - 1) * mm + i * m;
        for (int64_t c = 0; c < m; ++c) {
          rr[c] = w[i * c3 + c];
          gg[c] = w[i * c3 + m + c];
          ff[c] = w[i * c3 + 2 * m + c];
        }
      }
      for (int64_t c = 0; c < m; ++c) {
        g[i * m + c] = w[(m + i) * c3 + m + c];
        h[i * m + c] = w[(m + i) * c3 + 2 * m + c];
      }
    }
  }
  // Columns X_0 moved behind X_1..X_{N-1}: (-1)^(m * m (N - 1)).
  if ((m * (num - 1)) % 2 == 1) sign = -sign;
  double* f = out ? out->flu : fin;
  int32_t* piv = out ? out->piv : iwork.data();
  for (int64_t i = 0; i < m; ++i)
    for (int64_t c = 0; c < m; ++c) {
      f[i * r2 + c] = g[i * m + c];
      f[i * r2 + m + c] = h[i * m + c];
      f[(m + i) * r2 + c] = ca[i * m + c];
      f[(m + i) * r2 + m + c] = cb[i * m + c];
    }
  lu_factor(r2, f, piv, logdet, sign);
  *logdet_out = logdet;
  *sign_out = sign;
}

struct FactorIn {
  const double* refl;
  const double* beta;
  const double* rmat;
  const double* gp;
  const double* fp;
  const double* flu;
  const int32_t* piv;
};

template <int M>
void apply_reflectors(int64_t m_dyn, const double* v, const double* beta, double* x, bool reverse) {
  const int64_t m = M > 0 ? M : m_dyn;
  const int64_t r2 = 2 * m;
  for (int64_t jj = 0; jj < m; ++jj) {
    int64_t j = reverse ? m - 1 - jj : jj;
    const double* vj = v + j * r2;
    double s = 0.0;
    for (int64_t i = j; i < r2; ++i) s += vj[i] * x[i];
    s *= beta[j];
    for (int64_t i = j; i < r2; ++i) x[i] -= s * vj[i];
  }
}

template <int M>
void solve_one(int64_t num, int64_t m_dyn, const FactorIn& f, const double* r, const double* rbc,
               double* x, std::vector<double>& work) {
  const int64_t m = M > 0 ? M : m_dyn;
  const int64_t mm = m * m, r2 = 2 * m;
  work.resize(static_cast<size_t>(2 * r2));
  double* w = work.data();
  double* y = w + r2;
  std::memcpy(w + m, r, sizeof(double) * m);  // the relation's right-hand side
  for (int64_t k = 1; k < num; ++k) {
    std::memcpy(w, w + m, sizeof(double) * m);
    std::memcpy(w + m, r + k * m, sizeof(double) * m);
    apply_reflectors<M>(m, f.refl + (k - 1) * m * r2, f.beta + (k - 1) * m, w, false);
    std::memcpy(x + k * m, w, sizeof(double) * m);
  }
  std::memcpy(y, w + m, sizeof(double) * m);
  std::memcpy(y + m, rbc, sizeof(double) * m);
  lu_solve(r2, f.flu, f.piv, y);
  double* x0 = x;
  double* xn = x + num * m;
  std::memcpy(x0, y, sizeof(double) * m);
  std::memcpy(xn, y + m, sizeof(double) * m);
  for (int64_t k = num - 1; k >= 1; --k) {
    const double* rr = f.rmat + (k - 1) * mm;
    const double* gg = f.gp + (k - 1) * mm;
    const double* ff = f.fp + (k - 1) * mm;
    double* xk = x + k * m;
    const double* xnext = x + (k + 1) * m;
    for (int64_t i = 0; i < m; ++i) {
      double s = xk[i];
      for (int64_t c = 0; c < m; ++c) s -= gg[i * m + c] * x0[c] + ff[i * m + c] * xnext[c];
      xk[i] = s;
    }
    for (int64_t i = m; i-- > 0;) {
      double s = xk[i];
      for (int64_t c = i + 1; c < m; ++c) s -= rr[i * m + c] * xk[c];
      xk[i] = s / rr[i * m + i];
    }
  }
}

// Solves M^T y = c; c has N + 1 node blocks, y is (r part: N blocks, boundary part: 1 block).
template <int M>
void solve_t_one(int64_t num, int64_t m_dyn, const FactorIn& f, const double* c, double* yr,
                 double* ybc, std::vector<double>& work) {
  const int64_t m = M > 0 ? M : m_dyn;
  const int64_t mm = m * m, r2 = 2 * m;
  work.resize(static_cast<size_t>(2 * r2));
  double* z = work.data();
  double* acc0 = z + r2;  // c_0 - sum_j Gp_{j+1}^T w_j
  std::memcpy(acc0, c, sizeof(double) * m);
  // Slots w_0..w_{N-1} live in yr, w_N in ybc.
  for (int64_t k = 1; k < num; ++k) {
    double* wk = yr + (k - 1) * m;
    std::memcpy(wk, c + k * m, sizeof(double) * m);
    if (k >= 2) {
      const double* ff = f.fp + (k - 2) * mm;
      const double* wprev = yr + (k - 2) * m;
      for (int64_t i = 0; i < m; ++i)
        for (int64_t cc = 0; cc < m; ++cc) wk[cc] -= ff[i * m + cc] * wprev[i];
    }
    const double* rr = f.rmat + (k - 1) * mm;
    for (int64_t i = 0; i < m; ++i) {  // R^T w = rhs, forward
      double s = wk[i];
      for (int64_t cc = 0; cc < i; ++cc) s -= rr[cc * m + i] * wk[cc];
      wk[i] = s / rr[i * m + i];
    }
    const double* gg = f.gp + (k - 1) * mm;
    for (int64_t i = 0; i < m; ++i)
      for (int64_t cc = 0; cc < m; ++cc) acc0[cc] -= gg[i * m + cc] * wk[i];
  }
  std::memcpy(z, acc0, sizeof(double) * m);
  std::memcpy(z + m, c + num * m, sizeof(double) * m);
  if (num >= 2) {
    const double* ff = f.fp + (num - 2) * mm;
    const double* wprev = yr + (num - 2) * m;
    for (int64_t i = 0; i < m; ++i)
      for (int64_t cc = 0; cc < m; ++cc) z[m + cc] -= ff[i * m + cc] * wprev[i];
  }
  lu_solve_t(r2, f.flu, f.piv, z);
  std::memcpy(yr + (num - 1) * m, z, sizeof(double) * m);
  std::memcpy(ybc, z + m, sizeof(double) * m);
  // y = T^T w: undo the eliminations from the last to the first.
  for (int64_t k = num - 1; k >= 1; --k) {
    double* pair = z;
    std::memcpy(pair, yr + (k - 1) * m, sizeof(double) * m);
    std::memcpy(pair + m, yr + k * m, sizeof(double) * m);
    apply_reflectors<M>(m, f.refl + (k - 1) * m * r2, f.beta + (k - 1) * m, pair, true);
    std::memcpy(yr + (k - 1) * m, pair, sizeof(double) * m);
    std::memcpy(yr + k * m, pair + m, sizeof(double) * m);
  }
}

// Block sizes known at compile time let the compiler unroll and vectorise the small loops.
#define JAXROD_BB_CASES(F) \
  F(1) F(2) F(3) F(4) F(5) F(6) F(7) F(8) F(9) F(10) F(11) F(12) F(13) F(14) F(15) F(16)

using FactorFn = decltype(&factor_one<0>);
using SolveFn = decltype(&solve_one<0>);
using SolveTFn = decltype(&solve_t_one<0>);

FactorFn pick_factor(int64_t m) {
  switch (m) {
#define JAXROD_CASE(K) \
  case K:              \
    return &factor_one<K>;
    JAXROD_BB_CASES(JAXROD_CASE)
#undef JAXROD_CASE
    default:
      return &factor_one<0>;
  }
}

SolveFn pick_solve(int64_t m) {
  switch (m) {
#define JAXROD_CASE(K) \
  case K:              \
    return &solve_one<K>;
    JAXROD_BB_CASES(JAXROD_CASE)
#undef JAXROD_CASE
    default:
      return &solve_one<0>;
  }
}

SolveTFn pick_solve_t(int64_t m) {
  switch (m) {
#define JAXROD_CASE(K) \
  case K:              \
    return &solve_t_one<K>;
    JAXROD_BB_CASES(JAXROD_CASE)
#undef JAXROD_CASE
    default:
      return &solve_t_one<0>;
  }
}

ffi::Error bad(const std::string& what) {
  return ffi::Error::InvalidArgument("jaxrod block-banded kernel: " + what);
}

ffi::Error FactoriseImpl(F64 a, F64 b, F64 ca, F64 cb, RF64 refl, RF64 beta, RF64 rmat, RF64 gp,
                         RF64 fp, RF64 flu, RI32 piv, RF64 logdet, RF64 sign) {
  auto da = a.dimensions();
  if (da.size() < 3) return bad("a must have shape (..., N, m, m)");
  const int64_t num = da[da.size() - 3], m = da[da.size() - 1];
  std::vector<int64_t> batch = batch_of(logdet->dimensions(), 0);
  Operand oa, ob, oca, ocb;
  if (!make_operand(da, 3, batch, oa) || !make_operand(b.dimensions(), 3, batch, ob) ||
      !make_operand(ca.dimensions(), 2, batch, oca) ||
      !make_operand(cb.dimensions(), 2, batch, ocb))
    return bad("operand batch shapes do not broadcast");
  if (num < 1 || m < 1) return bad("need N >= 1 and m >= 1");
  const int64_t steps = num - 1, mm = m * m, r2 = 2 * m;
  const FactorFn factor = pick_factor(m);
  std::vector<double> work;
  std::vector<int32_t> iwork;
  const int64_t total = count(batch);
  for (int64_t p = 0; p < total; ++p) {
    Factor out{refl->typed_data() + p * steps * m * r2, beta->typed_data() + p * steps * m,
               rmat->typed_data() + p * steps * mm,     gp->typed_data() + p * steps * mm,
               fp->typed_data() + p * steps * mm,       flu->typed_data() + p * r2 * r2,
               piv->typed_data() + p * r2};
    factor(num, m, a.typed_data() + offset(oa, batch, p),
               b.typed_data() + offset(ob, batch, p), ca.typed_data() + offset(oca, batch, p),
               cb.typed_data() + offset(ocb, batch, p), &out, logdet->typed_data() + p,
               sign->typed_data() + p, work, iwork);
  }
  return ffi::Error::Success();
}

ffi::Error SlogdetImpl(F64 a, F64 b, F64 ca, F64 cb, RF64 logdet, RF64 sign) {
  auto da = a.dimensions();
  if (da.size() < 3) return bad("a must have shape (..., N, m, m)");
  const int64_t num = da[da.size() - 3], m = da[da.size() - 1];
  std::vector<int64_t> batch = batch_of(logdet->dimensions(), 0);
  Operand oa, ob, oca, ocb;
  if (!make_operand(da, 3, batch, oa) || !make_operand(b.dimensions(), 3, batch, ob) ||
      !make_operand(ca.dimensions(), 2, batch, oca) ||
      !make_operand(cb.dimensions(), 2, batch, ocb))
    return bad("operand batch shapes do not broadcast");
  const FactorFn factor = pick_factor(m);
  std::vector<double> work;
  std::vector<int32_t> iwork;
  const int64_t total = count(batch);
  for (int64_t p = 0; p < total; ++p)
    factor(num, m, a.typed_data() + offset(oa, batch, p),
               b.typed_data() + offset(ob, batch, p), ca.typed_data() + offset(oca, batch, p),
               cb.typed_data() + offset(ocb, batch, p), nullptr, logdet->typed_data() + p,
               sign->typed_data() + p, work, iwork);
  return ffi::Error::Success();
}

struct FactorOperands {
  Operand refl, beta, rmat, gp, fp, flu, piv;
};

bool make_factor(F64& refl, F64& beta, F64& rmat, F64& gp, F64& fp, F64& flu, I32& piv,
                 const std::vector<int64_t>& batch, FactorOperands& o) {
  return make_operand(refl.dimensions(), 3, batch, o.refl) &&
         make_operand(beta.dimensions(), 2, batch, o.beta) &&
         make_operand(rmat.dimensions(), 3, batch, o.rmat) &&
         make_operand(gp.dimensions(), 3, batch, o.gp) &&
         make_operand(fp.dimensions(), 3, batch, o.fp) &&
         make_operand(flu.dimensions(), 2, batch, o.flu) &&
         make_operand(piv.dimensions(), 1, batch, o.piv);
}

FactorIn factor_at(F64& refl, F64& beta, F64& rmat, F64& gp, F64& fp, F64& flu, I32& piv,
                   const FactorOperands& o, const std::vector<int64_t>& batch, int64_t p) {
  return FactorIn{refl.typed_data() + offset(o.refl, batch, p),
                  beta.typed_data() + offset(o.beta, batch, p),
                  rmat.typed_data() + offset(o.rmat, batch, p),
                  gp.typed_data() + offset(o.gp, batch, p),
                  fp.typed_data() + offset(o.fp, batch, p),
                  flu.typed_data() + offset(o.flu, batch, p),
                  piv.typed_data() + offset(o.piv, batch, p)};
}

ffi::Error SolveImpl(F64 refl, F64 beta, F64 rmat, F64 gp, F64 fp, F64 flu, I32 piv, F64 r,
                     F64 rbc, RF64 x) {
  auto dr = r.dimensions();
  if (dr.size() < 2) return bad("r must have shape (..., N, m)");
  const int64_t num = dr[dr.size() - 2], m = dr[dr.size() - 1];
  std::vector<int64_t> batch = batch_of(x->dimensions(), 2);
  FactorOperands o;
  Operand orr, obc;
  if (!make_factor(refl, beta, rmat, gp, fp, flu, piv, batch, o) ||
      !make_operand(dr, 2, batch, orr) || !make_operand(rbc.dimensions(), 1, batch, obc))
    return bad("operand batch shapes do not broadcast");
  if (o.flu.core != 4 * m * m || o.rmat.core != (num - 1) * m * m)
    return bad("factorisation and right-hand side sizes differ");
  const SolveFn solve = pick_solve(m);
  std::vector<double> work;
  const int64_t total = count(batch);
  for (int64_t p = 0; p < total; ++p)
    solve(num, m, factor_at(refl, beta, rmat, gp, fp, flu, piv, o, batch, p),
              r.typed_data() + offset(orr, batch, p), rbc.typed_data() + offset(obc, batch, p),
              x->typed_data() + p * (num + 1) * m, work);
  return ffi::Error::Success();
}

ffi::Error SolveTImpl(F64 refl, F64 beta, F64 rmat, F64 gp, F64 fp, F64 flu, I32 piv, F64 c,
                      RF64 yr, RF64 ybc) {
  auto dc = c.dimensions();
  if (dc.size() < 2) return bad("c must have shape (..., N + 1, m)");
  const int64_t num = dc[dc.size() - 2] - 1, m = dc[dc.size() - 1];
  std::vector<int64_t> batch = batch_of(ybc->dimensions(), 1);
  FactorOperands o;
  Operand oc;
  if (!make_factor(refl, beta, rmat, gp, fp, flu, piv, batch, o) ||
      !make_operand(dc, 2, batch, oc))
    return bad("operand batch shapes do not broadcast");
  if (num < 1 || o.flu.core != 4 * m * m || o.rmat.core != (num - 1) * m * m)
    return bad("factorisation and right-hand side sizes differ");
  const SolveTFn solve_t = pick_solve_t(m);
  std::vector<double> work;
  const int64_t total = count(batch);
  for (int64_t p = 0; p < total; ++p)
    solve_t(num, m, factor_at(refl, beta, rmat, gp, fp, flu, piv, o, batch, p),
                c.typed_data() + offset(oc, batch, p), yr->typed_data() + p * num * m,
                ybc->typed_data() + p * m, work);
  return ffi::Error::Success();
}

}  // namespace

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxrodBlockBandedFactorise, FactoriseImpl,
                              ffi::Ffi::Bind()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>()
                                  .Ret<I32>()
                                  .Ret<F64>()
                                  .Ret<F64>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxrodBlockBandedSlogdet, SlogdetImpl,
                              ffi::Ffi::Bind()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxrodBlockBandedSolve, SolveImpl,
                              ffi::Ffi::Bind()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<I32>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Ret<F64>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(JaxrodBlockBandedSolveTransposed, SolveTImpl,
                              ffi::Ffi::Bind()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<F64>()
                                  .Arg<I32>()
                                  .Arg<F64>()
                                  .Ret<F64>()
                                  .Ret<F64>());
