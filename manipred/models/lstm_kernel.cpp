// The stacked LSTM recurrence of manipred.models.stacked (N models x B rows each, PyTorch's gate order
// i, f, g, o), forward and backward: per time step one batched matmul (MKL) and one fused pass over the
// rows for the gate arithmetic, instead of ~30 small tensor ops dispatched from Python. Inputs and outputs
// keep the stacked net's N x B x T x . layout (no permute copies); what only the backward reads is kept
// time-major. Built at first use by manipred/models/lstm_kernel.py (torch.utils.cpp_extension); the Python
// loop in stacked.py is the fallback and the reference the tests compare against.
#include <torch/extension.h>
#include <ATen/Parallel.h>
#include <cmath>
#include <vector>

namespace {
// -ffast-math assumes no inf: exp's argument is clamped (sigmoid(±30) is 1 and 1e-13, fp32's own answer)
inline float sig(float x) { return 1.f / (1.f + std::exp(-std::fmin(std::fmax(x, -30.f), 30.f))); }
inline float tanh_(float x) { return 2.f * sig(2.f * x) - 1.f; }
constexpr int64_t GRAIN = 40;  // rows per thread chunk (B = 10 rows per model)
}  // namespace

// gi: N x B x T x 4H (input part + both biases), w: N x 4H x H (weight_hh per model).
// Returns h and hprev (N, B, T, H: h_t and h_{t-1}, h_{-1} = 0), and for the backward A (T, N, B, 4H: sigmoid
// i, f, o and tanh g), C and TC = tanh(C) (T, N, B, H).
std::vector<at::Tensor> forward(at::Tensor gi, at::Tensor w) {
  gi = gi.contiguous();
  const int64_t N = gi.size(0), B = gi.size(1), T = gi.size(2), G = gi.size(3), H = G / 4, R = N * B;
  auto wt = w.transpose(1, 2);  // N x H x 4H
  auto opts = gi.options();
  auto A = at::empty({T, N, B, G}, opts);
  auto C = at::empty({T, N, B, H}, opts);
  auto TC = at::empty({T, N, B, H}, opts);
  auto h = at::empty({N, B, T, H}, opts);
  auto hprev = at::empty({N, B, T, H}, opts);
  auto hcur = at::zeros({N, B, H}, opts);  // h_{t-1}, time-major for the matmul
  auto g = at::empty({N, B, G}, opts);
  float *ap = A.data_ptr<float>(), *cp = C.data_ptr<float>(), *tcp = TC.data_ptr<float>();
  float *hp = h.data_ptr<float>(), *hpp = hprev.data_ptr<float>(), *hcp = hcur.data_ptr<float>();
  const float *gp = g.data_ptr<float>(), *gip = gi.data_ptr<float>();
  for (int64_t t = 0; t < T; ++t) {
    at::bmm_out(g, hcur, wt);  // h_{t-1} W_hh^T, per model
    at::parallel_for(0, R, GRAIN, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const float* x = gp + r * G;
        const float* xi = gip + (r * T + t) * G;
        float* a = ap + (t * R + r) * G;
        float* c = cp + (t * R + r) * H;
        float* tc = tcp + (t * R + r) * H;
        float* hc = hcp + r * H;
        float* ho = hp + (r * T + t) * H;
        float* hq = hpp + (r * T + t) * H;
        const float* c0 = t ? cp + ((t - 1) * R + r) * H : nullptr;
#pragma omp simd
        for (int64_t j = 0; j < H; ++j) {
          const float i = sig(x[j] + xi[j]), f = sig(x[H + j] + xi[H + j]);
          const float gg = tanh_(x[2 * H + j] + xi[2 * H + j]), o = sig(x[3 * H + j] + xi[3 * H + j]);
          const float cv = i * gg + (c0 ? f * c0[j] : 0.f);
          const float tv = tanh_(cv);
          a[j] = i; a[H + j] = f; a[2 * H + j] = gg; a[3 * H + j] = o;
          c[j] = cv; tc[j] = tv;
          hq[j] = hc[j];
          hc[j] = o * tv;
          ho[j] = hc[j];
        }
      }
    });
  }
  return {h, hprev, A, C, TC};
}

// dH: N x B x T x H, the gradient of h. Returns dG (N, B, T, 4H: the gradient of gi) and dW (N, 4H, H).
std::vector<at::Tensor> backward(at::Tensor dH, at::Tensor w, at::Tensor A, at::Tensor C, at::Tensor TC,
                                 at::Tensor hprev) {
  dH = dH.contiguous();
  w = w.contiguous();
  const int64_t T = A.size(0), N = A.size(1), B = A.size(2), G = A.size(3), H = G / 4, R = N * B;
  auto dG = at::empty({N, B, T, G}, A.options());
  auto dGt = at::empty({N, B, G}, A.options());  // step t's dG, contiguous for the matmul
  auto dh_next = at::zeros({N, B, H}, A.options());
  auto dc = at::zeros({R, H}, A.options());
  const float *ap = A.data_ptr<float>(), *cp = C.data_ptr<float>(), *tcp = TC.data_ptr<float>();
  const float* dhp = dH.data_ptr<float>();
  float *dgp = dG.data_ptr<float>(), *dtp = dGt.data_ptr<float>(), *dnp = dh_next.data_ptr<float>();
  float* dcp = dc.data_ptr<float>();
  for (int64_t t = T - 1; t >= 0; --t) {
    at::parallel_for(0, R, GRAIN, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const float* a = ap + (t * R + r) * G;
        const float* tc = tcp + (t * R + r) * H;
        const float* c0 = t ? cp + ((t - 1) * R + r) * H : nullptr;
        const float* dh0 = dhp + (r * T + t) * H;
        const float* dn = dnp + r * H;
        float* dcr = dcp + r * H;
        float* d = dgp + (r * T + t) * G;
        float* dt = dtp + r * G;
#pragma omp simd
        for (int64_t j = 0; j < H; ++j) {
          const float i = a[j], f = a[H + j], gg = a[2 * H + j], o = a[3 * H + j];
          const float dh = dh0[j] + dn[j];
          const float tv = tc[j];
          const float dcv = dcr[j] + dh * o * (1.f - tv * tv);
          dt[j] = d[j] = dcv * gg * i * (1.f - i);
          dt[H + j] = d[H + j] = c0 ? dcv * c0[j] * f * (1.f - f) : 0.f;
          dt[2 * H + j] = d[2 * H + j] = dcv * i * (1.f - gg * gg);
          dt[3 * H + j] = d[3 * H + j] = dh * tv * o * (1.f - o);
          dcr[j] = dcv * f;
        }
      }
    });
    at::bmm_out(dh_next, dGt, w);  // dh for step t-1: dG_t (B x 4H) @ W_hh (4H x H), per model
  }
  // dW[n] = sum over b, t of dG[n, b, t]^T h_{t-1}[n, b]
  auto dW = at::bmm(dG.view({N, B * T, G}).transpose(1, 2), hprev.view({N, B * T, H}));
  return {dG, dW};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "stacked LSTM recurrence, forward");
  m.def("backward", &backward, "stacked LSTM recurrence, backward");
}
