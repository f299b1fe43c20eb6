// The stacked LSTM and GRU recurrences and first layer (manipred.models.recurrence) of N models x B rows each,
// PyTorch's gate orders, forward and backward, compiled. The models are independent, so each thread owns whole
// models: the recurrence runs every time step of its models with no synchronisation between threads (one
// parallel region per call instead of two per time step), the small h_{t-1} W_hh^T products are written out
// here (kept in cache, no dispatcher), and the first layer's per-sequence matmuls run single-threaded, which on
// small blocks beats one multi-threaded matmul after another. Inputs and outputs keep the stacked net's
// N x B x T x . layout; what only the backward reads is kept time-major. Built at first use by
// manipred/models/lstm_kernel.py (torch.utils.cpp_extension); tests/test_lockstep.py compares it with nn.LSTM
// and nn.GRU.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <algorithm>
#include <cmath>
#include <numeric>
#include <vector>

namespace {
// -ffast-math assumes no inf: exp's argument is clamped (sigmoid(±30) is 1 and 1e-13, fp32's own answer)
inline float sig(float x) { return 1.f / (1.f + std::exp(-std::fmin(std::fmax(x, -30.f), 30.f))); }
inline float tanh_(float x) { return 2.f * sig(2.f * x) - 1.f; }
}  // namespace

// The BLAS sgemm that torch itself calls (MKL's, exported by libtorch_cpu). Weak, so that this module still
// loads under a torch without it; has_blas() then says so and manipred uses the Python code instead.
extern "C" void sgemm_(const char* ta, const char* tb, const int* m, const int* n, const int* k, const float* alpha,
                       const float* a, const int* lda, const float* b, const int* ldb, const float* beta, float* c,
                       const int* ldc) __attribute__((weak));

namespace {
// Row-major C (m x n, row stride ldc) = op(A) B + beta C, op(A) = A (m x k, row stride lda) or, with ta, A^T
// (A k x m), single-threaded (BLAS called inside a parallel region runs on the calling thread only).
// Column-major BLAS computes C^T = B^T op(A)^T.
inline void mm(int64_t m, int64_t n, int64_t k, const float* a, int64_t lda, const float* b, int64_t ldb, float beta,
               float* c, int64_t ldc, bool ta = false) {
  const int M = n, Nn = m, K = k, la = ldb, lb = lda, lc = ldc;
  const float one = 1.f;
  sgemm_("N", ta ? "T" : "N", &M, &Nn, &K, &one, b, &la, a, &lb, &beta, c, &lc);
}

// at::parallel_for over [0, n) in a parallel region of every thread, also when n is below the thread count (one
// model alone): BLAS called outside a parallel region runs multi-threaded and sums in another order, so a model
// alone would compute otherwise than the same model stacked with others.
template <class F>
inline void on_threads(int64_t n, const F& f) {
  const int64_t p = std::max<int64_t>(n, at::get_num_threads());
  at::parallel_for(0, p, 1, [&](int64_t i0, int64_t i1) {
    if (i0 < n) f(i0, std::min(i1, n));
  });
}

// rows_backward's work in parts that split evenly over the threads: model n's weight columns [b0, b1) of D,
// each model in as many parts as there are threads. The split depends on the thread count only, never on how
// many models are stacked, so a model's gradient is summed in the same order whatever it is trained with.
struct Unit { int64_t n, b0, b1; };
inline std::vector<Unit> units(int64_t N, int64_t B) {
  const int64_t s = std::max<int64_t>(1, std::min<int64_t>(B, at::get_num_threads()));
  std::vector<Unit> u;
  for (int64_t n = 0; n < N; ++n)
    for (int64_t g = 0; g < s; ++g) u.push_back({n, B * g / s, B * (g + 1) / s});
  return u;
}

// dW[n] (m x k) += sum over model n's sequences b of D[n, b, :len]^T X[n, b, :len]: each sequence's own frames,
// one product each, in order, so the sum does not depend on the stack's padded length T.
inline void seq_weight_grad(int64_t n, int64_t B, int64_t T, int64_t m, int64_t k, const float* d, const float* x,
                            const int64_t* len, float* dw) {
  for (int64_t b = 0; b < B; ++b) {
    const int64_t ln = len[n * B + b];
    if (ln) mm(m, k, ln, d + (n * B + b) * T * m, m, x + (n * B + b) * T * k, k, 1.f, dw, k, true);
  }
}
}  // namespace

// gi: N x B x T x 4H (input part + both biases), w: N x 4H x H (weight_hh per model).
// Returns h and hprev (N, B, T, H: h_t and h_{t-1}, h_{-1} = 0), and for the backward A (T, N, B, 4H: sigmoid
// i, f, o and tanh g), C and TC = tanh(C) (T, N, B, H).
std::vector<at::Tensor> forward(at::Tensor gi, at::Tensor w) {
  gi = gi.contiguous();
  const int64_t N = gi.size(0), B = gi.size(1), T = gi.size(2), G = gi.size(3), H = G / 4, R = N * B;
  auto wt = w.transpose(1, 2).contiguous();  // N x H x 4H: row k holds h_k's weight in every gate
  auto opts = gi.options();
  auto A = at::empty({T, N, B, G}, opts);
  auto C = at::empty({T, N, B, H}, opts);
  auto TC = at::empty({T, N, B, H}, opts);
  auto h = at::empty({N, B, T, H}, opts);
  auto hprev = at::empty({N, B, T, H}, opts);
  auto hcur = at::zeros({N, B, H}, opts);  // h_{t-1}
  auto gbuf = at::empty({N, B, G}, opts);  // the step's gate pre-activations, per model
  float *ap = A.data_ptr<float>(), *cp = C.data_ptr<float>(), *tcp = TC.data_ptr<float>();
  float *hp = h.data_ptr<float>(), *hpp = hprev.data_ptr<float>(), *hcp = hcur.data_ptr<float>();
  const float *gip = gi.data_ptr<float>(), *wtp = wt.data_ptr<float>();
  float* gbp = gbuf.data_ptr<float>();
  on_threads(N, [&](int64_t n0, int64_t n1) {
    for (int64_t n = n0; n < n1; ++n) {
      const float* W = wtp + n * H * G;
      float* xb = gbp + n * B * G;
      for (int64_t t = 0; t < T; ++t) {
        for (int64_t b = 0; b < B; ++b) {  // this step's input part, then += h_{t-1} W_hh^T (B x 4H)
          const float* xi = gip + ((n * B + b) * T + t) * G;
          for (int64_t j = 0; j < G; ++j) xb[b * G + j] = xi[j];
        }
        mm(B, G, H, hcp + n * B * H, H, W, G, 1.f, xb, G);
        for (int64_t r = n * B; r < (n + 1) * B; ++r) {
          const float* x = xb + (r - n * B) * G;
          float* hc = hcp + r * H;
          float* a = ap + (t * R + r) * G;
          float* c = cp + (t * R + r) * H;
          float* tc = tcp + (t * R + r) * H;
          float* ho = hp + (r * T + t) * H;
          float* hq = hpp + (r * T + t) * H;
          const float* c0 = t ? cp + ((t - 1) * R + r) * H : nullptr;
#pragma omp simd
          for (int64_t j = 0; j < H; ++j) {
            const float i = sig(x[j]), f = sig(x[H + j]);
            const float gg = tanh_(x[2 * H + j]), o = sig(x[3 * H + j]);
            const float cv = i * gg + (c0 ? f * c0[j] : 0.f);
            const float tv = tanh_(cv);
            a[j] = i; a[H + j] = f; a[2 * H + j] = gg; a[3 * H + j] = o;
            c[j] = cv; tc[j] = tv;
            hq[j] = hc[j];
            hc[j] = o * tv;
            ho[j] = hc[j];
          }
        }
      }
    }
  });
  return {h, hprev, A, C, TC};
}

// dH: N x B x T x H, the gradient of h. Returns dG (N, B, T, 4H: the gradient of gi) and dW (N, 4H, H).
std::vector<at::Tensor> backward(at::Tensor dH, at::Tensor w, at::Tensor A, at::Tensor C, at::Tensor TC,
                                 at::Tensor hprev, at::Tensor len) {
  dH = dH.contiguous();
  w = w.contiguous();  // N x 4H x H
  const int64_t T = A.size(0), N = A.size(1), B = A.size(2), G = A.size(3), H = G / 4, R = N * B;
  auto dG = at::empty({N, B, T, G}, A.options());
  auto dW = at::zeros({N, G, H}, A.options());
  auto dh_next = at::zeros({N, B, H}, A.options());
  auto dc = at::zeros({R, H}, A.options());
  len = len.contiguous();
  const int64_t* lp = len.data_ptr<int64_t>();
  const float* hpp = hprev.data_ptr<float>();
  float* dwp = dW.data_ptr<float>();
  const float *ap = A.data_ptr<float>(), *cp = C.data_ptr<float>(), *tcp = TC.data_ptr<float>();
  const float *dhp = dH.data_ptr<float>(), *wp = w.data_ptr<float>();
  float *dgp = dG.data_ptr<float>(), *dnp = dh_next.data_ptr<float>(), *dcp = dc.data_ptr<float>();
  on_threads(N, [&](int64_t n0, int64_t n1) {
    for (int64_t n = n0; n < n1; ++n) {
      const float* W = wp + n * G * H;
      for (int64_t t = T - 1; t >= 0; --t) {
        for (int64_t r = n * B; r < (n + 1) * B; ++r) {
          const float* a = ap + (t * R + r) * G;
          const float* tc = tcp + (t * R + r) * H;
          const float* c0 = t ? cp + ((t - 1) * R + r) * H : nullptr;
          const float* dh0 = dhp + (r * T + t) * H;
          float* dn = dnp + r * H;
          float* dcr = dcp + r * H;
          float* d = dgp + (r * T + t) * G;
#pragma omp simd
          for (int64_t j = 0; j < H; ++j) {
            const float i = a[j], f = a[H + j], gg = a[2 * H + j], o = a[3 * H + j];
            const float dh = dh0[j] + dn[j];
            const float tv = tc[j];
            const float dcv = dcr[j] + dh * o * (1.f - tv * tv);
            d[j] = dcv * gg * i * (1.f - i);
            d[H + j] = c0 ? dcv * c0[j] * f * (1.f - f) : 0.f;
            d[2 * H + j] = dcv * i * (1.f - gg * gg);
            d[3 * H + j] = dh * tv * o * (1.f - o);
            dcr[j] = dcv * f;
          }
        }
        // dh for step t-1: dG_t W_hh (B x H), dG_t's rows T x 4H apart in dG
        mm(B, H, G, dgp + (n * B * T + t) * G, T * G, W, H, 0.f, dnp + n * B * H, H);
      }
      seq_weight_grad(n, B, T, G, H, dgp, hpp, lp, dwp + n * G * H);  // dW[n] = sum of dG^T h_{t-1}
    }
  });
  return {dG, dW};
}

// The stacked GRU recurrence (PyTorch's gate order r, z, n; h' = n + z (h - n), n = tanh(x_n + r (h W_n^T + b_n))),
// one model per thread as the LSTM's. gi: N x B x T x 3H (input part + b_ih), w: N x 3H x H, bh: N x 3H (b_hh,
// whose n part stays inside r (...)). Returns h and hprev (N, B, T, H) and, for the backward, S (T, N, B, 4H:
// r, z, n and the n gate's recurrent part h W_n^T + b_n).
std::vector<at::Tensor> gru_forward(at::Tensor gi, at::Tensor w, at::Tensor bh) {
  gi = gi.contiguous();
  bh = bh.contiguous();
  const int64_t N = gi.size(0), B = gi.size(1), T = gi.size(2), G = gi.size(3), H = G / 3, R = N * B;
  auto wt = w.transpose(1, 2).contiguous();  // N x H x 3H
  auto opts = gi.options();
  auto S = at::empty({T, N, B, 4 * H}, opts);
  auto h = at::empty({N, B, T, H}, opts);
  auto hprev = at::empty({N, B, T, H}, opts);
  auto hcur = at::zeros({N, B, H}, opts);  // h_{t-1}
  auto gbuf = at::empty({N, B, G}, opts);  // the step's h_{t-1} W_hh^T + b_hh, per model
  float *sp = S.data_ptr<float>(), *hp = h.data_ptr<float>(), *hpp = hprev.data_ptr<float>();
  float *hcp = hcur.data_ptr<float>(), *gbp = gbuf.data_ptr<float>();
  const float *gip = gi.data_ptr<float>(), *wtp = wt.data_ptr<float>(), *bp = bh.data_ptr<float>();
  on_threads(N, [&](int64_t n0, int64_t n1) {
    for (int64_t n = n0; n < n1; ++n) {
      const float* W = wtp + n * H * G;
      float* gb = gbp + n * B * G;
      for (int64_t t = 0; t < T; ++t) {
        for (int64_t b = 0; b < B; ++b)
          for (int64_t j = 0; j < G; ++j) gb[b * G + j] = bp[n * G + j];
        mm(B, G, H, hcp + n * B * H, H, W, G, 1.f, gb, G);
        for (int64_t r = n * B; r < (n + 1) * B; ++r) {
          const float* x = gip + (r * T + t) * G;
          const float* g = gb + (r - n * B) * G;
          float* hc = hcp + r * H;
          float* s = sp + (t * R + r) * 4 * H;
          float* ho = hp + (r * T + t) * H;
          float* hq = hpp + (r * T + t) * H;
#pragma omp simd
          for (int64_t j = 0; j < H; ++j) {
            const float rr = sig(x[j] + g[j]), z = sig(x[H + j] + g[H + j]);
            const float gn = g[2 * H + j], nv = tanh_(x[2 * H + j] + rr * gn);
            s[j] = rr; s[H + j] = z; s[2 * H + j] = nv; s[3 * H + j] = gn;
            hq[j] = hc[j];
            hc[j] = nv + z * (hc[j] - nv);
            ho[j] = hc[j];
          }
        }
      }
    }
  });
  return {h, hprev, S};
}

// dH: N x B x T x H, the gradient of h. Returns dGI (N, B, T, 3H: the gradient of gi), dW (N, 3H, H) and dbh (N, 3H).
std::vector<at::Tensor> gru_backward(at::Tensor dH, at::Tensor w, at::Tensor S, at::Tensor hprev, at::Tensor len) {
  dH = dH.contiguous();
  w = w.contiguous();  // N x 3H x H
  const int64_t T = S.size(0), N = S.size(1), B = S.size(2), H = S.size(3) / 4, G = 3 * H, R = N * B;
  auto dGI = at::empty({N, B, T, G}, S.options());
  auto dGH = at::empty({N, B, T, G}, S.options());  // the gradient of h_{t-1} W_hh^T + b_hh
  auto dh_next = at::zeros({N, B, H}, S.options());
  auto dW = at::zeros({N, G, H}, S.options());
  auto db = at::zeros({N, G}, S.options());
  len = len.contiguous();
  const int64_t* lp = len.data_ptr<int64_t>();
  float *dwp = dW.data_ptr<float>(), *dbp = db.data_ptr<float>();
  const float *sp = S.data_ptr<float>(), *hpp = hprev.data_ptr<float>(), *dhp = dH.data_ptr<float>();
  const float* wp = w.data_ptr<float>();
  float *dip = dGI.data_ptr<float>(), *dgp = dGH.data_ptr<float>(), *dnp = dh_next.data_ptr<float>();
  on_threads(N, [&](int64_t n0, int64_t n1) {
    for (int64_t n = n0; n < n1; ++n) {
      const float* W = wp + n * G * H;
      for (int64_t t = T - 1; t >= 0; --t) {
        for (int64_t r = n * B; r < (n + 1) * B; ++r) {
          const float* s = sp + (t * R + r) * 4 * H;
          const float* hq = hpp + (r * T + t) * H;
          const float* dh0 = dhp + (r * T + t) * H;
          float* dn = dnp + r * H;
          float* di = dip + (r * T + t) * G;
          float* dg = dgp + (r * T + t) * G;
#pragma omp simd
          for (int64_t j = 0; j < H; ++j) {
            const float rr = s[j], z = s[H + j], nv = s[2 * H + j], gn = s[3 * H + j];
            const float dh = dh0[j] + dn[j];
            const float dan = dh * (1.f - z) * (1.f - nv * nv);
            const float dar = dan * gn * rr * (1.f - rr);
            const float daz = dh * (hq[j] - nv) * z * (1.f - z);
            di[j] = dar; di[H + j] = daz; di[2 * H + j] = dan;
            dg[j] = dar; dg[H + j] = daz; dg[2 * H + j] = dan * rr;
            dn[j] = dh * z;
          }
        }
        // dh for step t-1 += dGH_t W_hh (B x H), dGH_t's rows T x 3H apart
        mm(B, H, G, dgp + (n * B * T + t) * G, T * G, W, H, 1.f, dnp + n * B * H, H);
      }
      seq_weight_grad(n, B, T, G, H, dgp, hpp, lp, dwp + n * G * H);
      for (int64_t b = 0; b < B; ++b)  // db[n]: the same frames, in the same order
        for (int64_t t = 0; t < lp[n * B + b]; ++t) {
          const float* dg = dgp + ((n * B + b) * T + t) * G;
          for (int64_t j = 0; j < G; ++j) dbp[n * G + j] += dg[j];
        }
    }
  });
  return {dGI, dW, db};
}

// The first layer on sequences left where they lie: model n's sequence k is x[off[n, k] : + len[n, k]]
// (len 0: an empty slot). w: N x O x D, b: N x O or undefined. Returns N x B x T x O, padded frames 0.
at::Tensor rows_forward(at::Tensor x, at::Tensor off, at::Tensor len, at::Tensor w, c10::optional<at::Tensor> b,
                        int64_t T) {
  x = x.contiguous();
  const int64_t N = off.size(0), B = off.size(1), O = w.size(1), D = x.size(1);
  auto wt = w.transpose(1, 2).contiguous();  // N x D x O: a plain (not transposed) operand is faster here
  auto bd = b.has_value() && b->defined() ? b->contiguous() : at::Tensor();
  auto out = at::zeros({N, B, T, O}, x.options());
  auto offa = off.accessor<int64_t, 2>();
  auto lena = len.accessor<int64_t, 2>();
  const float *xp = x.data_ptr<float>(), *wp = wt.data_ptr<float>();
  const float* bp = bd.defined() ? bd.data_ptr<float>() : nullptr;
  float* op = out.data_ptr<float>();
  on_threads(N * B, [&](int64_t s0, int64_t s1) {  // per sequence: even over the threads for any N
    for (int64_t q = s0; q < s1; ++q) {
      const int64_t n = q / B, k = q % B, o = offa[n][k], ln = lena[n][k];
      float* dst = op + q * T * O;
      if (bp)
        for (int64_t r = 0; r < ln; ++r)
          for (int64_t j = 0; j < O; ++j) dst[r * O + j] = bp[n * O + j];
      if (ln) mm(ln, O, D, xp + o * D, D, wp + n * D * O, O, bp ? 1.f : 0.f, dst, O);
    }
  });
  return out;
}

// The gradient of rows_forward on its valid frames: dW[n] = sum over k of dout[n, k, :len]^T x[off : off + len]
// (N x O x D) and, with bias, db[n] = the sum of dout[n, k, :len] over k (N x O; padded frames take no bias).
std::vector<at::Tensor> rows_backward(at::Tensor dout, at::Tensor x, at::Tensor off, at::Tensor len, bool bias) {
  dout = dout.contiguous();
  x = x.contiguous();
  const int64_t N = off.size(0), B = off.size(1), T = dout.size(2), O = dout.size(3), D = x.size(1);
  auto dw = at::zeros({N, O, D}, x.options());
  auto db = bias ? at::zeros({N, O}, x.options()) : at::Tensor();
  auto offa = off.accessor<int64_t, 2>();
  auto lena = len.accessor<int64_t, 2>();
  const float *xp = x.data_ptr<float>(), *dp = dout.data_ptr<float>();
  float* wp = dw.data_ptr<float>();
  float* bp = bias ? db.data_ptr<float>() : nullptr;
  const auto U = units(N, D);  // model n's columns [b0, b1) of dW: no two threads write the same weight
  on_threads((int64_t)U.size(), [&](int64_t u0, int64_t u1) {
    for (int64_t u = u0; u < u1; ++u) {
      const int64_t n = U[u].n, d0 = U[u].b0, d1 = U[u].b1;
      for (int64_t k = 0; k < B; ++k) {
        const int64_t o = offa[n][k], ln = lena[n][k];
        const float* d = dp + (n * B + k) * T * O;
        if (ln) mm(O, d1 - d0, ln, d, O, xp + o * D + d0, D, 1.f, wp + n * O * D + d0, D, true);
        if (bp && d0 == 0)
          for (int64_t r = 0; r < ln; ++r)
            for (int64_t j = 0; j < O; ++j) bp[n * O + j] += d[r * O + j];
      }
    }
  });
  return {dw, db};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("has_blas", [] { return sgemm_ != nullptr; }, "whether torch's BLAS sgemm was found");
  m.def("forward", &forward, "stacked LSTM recurrence, forward");
  m.def("backward", &backward, "stacked LSTM recurrence, backward");
  m.def("gru_forward", &gru_forward, "stacked GRU recurrence, forward");
  m.def("gru_backward", &gru_backward, "stacked GRU recurrence, backward");
  m.def("rows_forward", &rows_forward, "stacked first layer on sequences in place, forward");
  m.def("rows_backward", &rows_backward, "stacked first layer on sequences in place, weight gradient");
}
