// Native CPU kernels of tsvec_core, called from JAX as XLA FFI custom calls (tsvec_core/_native.py
// builds this file once per machine and registers the handlers; tsvec_core/_basis_ops.py holds
// the JAX reference of every kernel and picks one or the other).
//
// Why native: the ergodic term reads, for every waypoint t, the spectral basis rows of its K
// nearest cloud points, B[n_tk, :] (S = 300 floats each). XLA:CPU materialises that (T, K, S)
// gather before contracting it; a loop that reads each row once, from cache, and accumulates in
// registers does the same arithmetic 2-3x faster (docs/optimizers.md). Everything here is plain
// float32 arithmetic in a fixed order: no threads (the caller splits particles over devices),
// no fast-math.
//
// Shapes: leading batch dimensions (from vmap) are flattened; the basis carries leading 1s, or
// the indices' own batch (a vmap over problems).
#include <algorithm>
#include <cstdint>
#include <cstring>
#include <vector>

#include "xla/ffi/api/ffi.h"

namespace ffi = xla::ffi;

namespace {

#if defined(__AVX512F__)
constexpr int64_t kW = 16;
#elif defined(__AVX__)
constexpr int64_t kW = 8;
#else
constexpr int64_t kW = 4;
#endif
typedef float vf __attribute__((vector_size(kW * sizeof(float))));

inline vf load(const float* p) {
  vf v;
  std::memcpy(&v, p, sizeof v);
  return v;
}
inline void store(float* p, vf v) { std::memcpy(p, &v, sizeof v); }
inline vf splat(float a) { return vf{} + a; }
inline int64_t clamp_row(int32_t n, int64_t P) {  // XLA's gather clamps out-of-range indices
  return n < 0 ? 0 : (n >= P ? P - 1 : n);
}

// g[r, s0:s0+NB*kW] = sum_k a[r, k] * B[n_k, s0:s0+NB*kW] for r < R, accumulators in registers.
template <int R, int NB>
inline void contract_block(const float* B, int64_t S, int64_t P, const int32_t* n, int64_t K,
                           const float* a, float* g, int64_t s0) {
  vf acc[R][NB];
  for (int r = 0; r < R; ++r)
    for (int j = 0; j < NB; ++j) acc[r][j] = vf{};
  for (int64_t k = 0; k < K; ++k) {
    const float* b = B + clamp_row(n[k], P) * S + s0;
    vf v[NB];
    for (int j = 0; j < NB; ++j) v[j] = load(b + j * kW);
    for (int r = 0; r < R; ++r) {
      const vf ar = splat(a[r * K + k]);
      for (int j = 0; j < NB; ++j) acc[r][j] += ar * v[j];
    }
  }
  for (int r = 0; r < R; ++r)
    for (int j = 0; j < NB; ++j) store(g + r * S + s0 + j * kW, acc[r][j]);
}

template <int R>
void contract_row(const float* B, int64_t S, int64_t P, const int32_t* n, int64_t K,
                  const float* a, float* g) {
  constexpr int NB = R <= 2 ? 8 : 4;  // R*NB accumulators + NB loads fit the vector registers
  int64_t s0 = 0;
  for (; s0 + NB * kW <= S; s0 += NB * kW) contract_block<R, NB>(B, S, P, n, K, a, g, s0);
  for (; s0 + kW <= S; s0 += kW) contract_block<R, 1>(B, S, P, n, K, a, g, s0);
  if (s0 < S) {
    if (S >= kW) {
      // The last partial vector: recompute the final kW columns (same arithmetic, same values).
      contract_block<R, 1>(B, S, P, n, K, a, g, S - kW);
    } else {
      for (int r = 0; r < R; ++r)
        for (int64_t s = s0; s < S; ++s) {
          float acc = 0.0f;
          for (int64_t k = 0; k < K; ++k) acc += a[r * K + k] * B[clamp_row(n[k], P) * S + s];
          g[r * S + s] = acc;
        }
    }
  }
}

void contract_row_any(const float* B, int64_t S, int64_t P, const int32_t* n, int64_t K,
                      int64_t R, const float* a, float* g) {
  for (int64_t r0 = 0; r0 < R; r0 += 4) {
    const int64_t m = std::min<int64_t>(4, R - r0);
    const float* ar = a + r0 * K;
    float* gr = g + r0 * S;
    switch (m) {
      case 4: contract_row<4>(B, S, P, n, K, ar, gr); break;
      case 3: contract_row<3>(B, S, P, n, K, ar, gr); break;
      case 2: contract_row<2>(B, S, P, n, K, ar, gr); break;
      default: contract_row<1>(B, S, P, n, K, ar, gr); break;
    }
  }
}

// The basis is (..., P, S): leading dimensions all 1 (one basis for every row), or equal to
// idx's leading dimensions (a vmap over problems: one basis per batch element), *nb of them.
ffi::Error check_basis(const ffi::Buffer<ffi::F32>& basis, const ffi::Buffer<ffi::S32>& idx,
                       int64_t* P, int64_t* S, int64_t* nb) {
  auto d = basis.dimensions();
  auto id = idx.dimensions();
  if (d.size() < 2 || id.size() < 2) return ffi::Error::InvalidArgument("basis must be (P, S)");
  *P = d[d.size() - 2];
  *S = d[d.size() - 1];
  if (*P < 1 || *S < 1) return ffi::Error::InvalidArgument("empty basis");
  *nb = basis.element_count() / (*P * *S);
  if (*nb == 1) return ffi::Error::Success();
  bool same = d.size() == id.size();
  for (size_t i = 0; same && i + 2 < d.size(); ++i) same = d[i] == id[i];
  if (!same) return ffi::Error::InvalidArgument("the basis' batch differs from the indices'");
  return ffi::Error::Success();
}

}  // namespace

// G[..., t, r, :] = sum_k A[..., t, r, k] * basis[idx[..., t, k], :]
static ffi::Error BasisContract(ffi::Buffer<ffi::F32> basis, ffi::Buffer<ffi::S32> idx,
                                ffi::Buffer<ffi::F32> A, ffi::ResultBuffer<ffi::F32> G) {
  int64_t P, S, nb;
  if (auto e = check_basis(basis, idx, &P, &S, &nb); e.failure()) return e;
  auto id = idx.dimensions();
  auto ad = A.dimensions();
  if (id.size() < 1 || ad.size() < 2) return ffi::Error::InvalidArgument("bad idx/A rank");
  const int64_t K = id[id.size() - 1];
  const int64_t R = ad[ad.size() - 2];
  if (ad[ad.size() - 1] != K) return ffi::Error::InvalidArgument("A and idx disagree on K");
  if (K == 0) {
    std::memset(G->typed_data(), 0, sizeof(float) * G->element_count());
    return ffi::Error::Success();
  }
  const int64_t rows = idx.element_count() / K;
  if (A.element_count() != rows * R * K || G->element_count() != rows * R * S)
    return ffi::Error::InvalidArgument("A, idx and the result disagree on their batch");
  const float* B = basis.typed_data();
  const int32_t* I = idx.typed_data();
  const float* a = A.typed_data();
  float* g = G->typed_data();
  const int64_t per_basis = rows / nb;  // idx's (…, T) rows of one batch element
  for (int64_t q = 0; q < rows; ++q)
    contract_row_any(B + (q / per_basis) * P * S, S, P, I + q * K, K, R, a + q * R * K,
                     g + q * R * S);
  return ffi::Error::Success();
}

// c[..., :] = sum_{q, k} w[..., q, k] * basis[idx[..., q, k], :]
static ffi::Error BasisSum(ffi::Buffer<ffi::F32> basis, ffi::Buffer<ffi::S32> idx,
                           ffi::Buffer<ffi::F32> w, ffi::ResultBuffer<ffi::F32> c) {
  int64_t P, S, nb;
  if (auto e = check_basis(basis, idx, &P, &S, &nb); e.failure()) return e;
  auto id = idx.dimensions();
  const int64_t QK = id[id.size() - 1] * id[id.size() - 2];
  if (w.element_count() != idx.element_count())
    return ffi::Error::InvalidArgument("w and idx disagree");
  float* out = c->typed_data();
  if (QK == 0) {
    std::memset(out, 0, sizeof(float) * c->element_count());
    return ffi::Error::Success();
  }
  const int64_t batch = idx.element_count() / QK;
  if (c->element_count() != batch * S)
    return ffi::Error::InvalidArgument("the result disagrees with the batch");
  const float* B = basis.typed_data();
  // One "row" of QK neighbours contracted with one weight row: contract_row<1> over all q·k.
  const int64_t per_basis = batch / nb;
  for (int64_t b = 0; b < batch; ++b)
    contract_row<1>(B + (b / per_basis) * P * S, S, P, idx.typed_data() + b * QK, QK,
                    w.typed_data() + b * QK, out + b * S);
  return ffi::Error::Success();
}

// The k smallest of every row of d (..., C), ascending, ties by position (lax.top_k on -d),
// NaN ordered last: positions (..., k) int32 and values (..., k).
static ffi::Error SelectSmallest(ffi::Buffer<ffi::F32> d, ffi::ResultBuffer<ffi::S32> pos,
                                 ffi::ResultBuffer<ffi::F32> val) {
  auto dd = d.dimensions();
  auto pd = pos->dimensions();
  if (dd.size() < 1 || pd.size() < 1) return ffi::Error::InvalidArgument("bad rank");
  const int64_t C = dd[dd.size() - 1];
  const int64_t k = pd[pd.size() - 1];
  if (k > C) return ffi::Error::InvalidArgument("k exceeds the row length");
  if (C == 0 || k == 0) return ffi::Error::Success();
  const int64_t rows = d.element_count() / C;
  if (pos->element_count() != rows * k || val->element_count() != rows * k)
    return ffi::Error::InvalidArgument("results disagree with the batch");
  // Insertion into a sorted buffer of the k best so far (stable: an equal later entry goes
  // behind). The neighbour grid's candidate rows are ordered by distance to their cell's
  // centre, so the rows arrive nearly sorted and most entries cost one predictable compare;
  // nth_element + sort was 2.5x slower (mispredicted branches), all-pairs ranks 1.6x slower.
  std::vector<float> bk(k);
  std::vector<int32_t> bi(k);
  const float inf = __builtin_inff();
  const float* x = d.typed_data();
  for (int64_t q = 0; q < rows; ++q) {
    const float* xr = x + q * C;
    int64_t n = 0;
    for (int64_t i = 0; i < C; ++i) {
      const float v = xr[i] != xr[i] ? inf : xr[i];  // NaN sorts last (after inf, by position)
      if (n == k && !(v < bk[k - 1])) continue;
      int64_t p = n < k ? n++ : k - 1;
      while (p > 0 && bk[p - 1] > v) {
        bk[p] = bk[p - 1];
        bi[p] = bi[p - 1];
        --p;
      }
      bk[p] = v;
      bi[p] = static_cast<int32_t>(i);
    }
    int32_t* pr = pos->typed_data() + q * k;
    float* vr = val->typed_data() + q * k;
    for (int64_t i = 0; i < k; ++i) {
      pr[i] = bi[i];
      vr[i] = xr[bi[i]];
    }
  }
  return ffi::Error::Success();
}

XLA_FFI_DEFINE_HANDLER_SYMBOL(tsvec_basis_contract, BasisContract,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(tsvec_basis_sum, BasisSum,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Arg<ffi::Buffer<ffi::S32>>()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());

XLA_FFI_DEFINE_HANDLER_SYMBOL(tsvec_select_smallest, SelectSmallest,
                              ffi::Ffi::Bind()
                                  .Arg<ffi::Buffer<ffi::F32>>()
                                  .Ret<ffi::Buffer<ffi::S32>>()
                                  .Ret<ffi::Buffer<ffi::F32>>());
