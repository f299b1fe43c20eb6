// The stacked LSTM recurrence of manipred.models.stacked (N models x B rows each, PyTorch's gate order
// i, f, g, o), forward and backward: per time step one batched matmul (MKL) and one fused pass over the
// rows for the gate arithmetic, instead of ~30 small tensor ops dispatched from Python. Built at first use by
// manipred/models/lstm_kernel.py (torch.utils.cpp_extension); the Python loop in stacked.py is the fallback
// and the reference the tests compare against.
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

// gi: T x N x B x 4H (input part + both biases), w: N x 4H x H (weight_hh per model).
// Returns Hs (T+1, N, B, H; Hs[0] = 0), A (T, N, B, 4H: sigmoid i, f, o and tanh g), C and TC = tanh(C) (T, N, B, H).
std::vector<at::Tensor> forward(at::Tensor gi, at::Tensor w) {
  gi = gi.contiguous();
  const int64_t T = gi.size(0), N = gi.size(1), B = gi.size(2), G = gi.size(3), H = G / 4, R = N * B;
  auto wt = w.transpose(1, 2);  // N x H x 4H
  auto A = at::empty_like(gi);
  auto C = at::empty({T, N, B, H}, gi.options());
  auto TC = at::empty({T, N, B, H}, gi.options());
  auto Hs = at::empty({T + 1, N, B, H}, gi.options());
  Hs[0].zero_();
  auto g = at::empty({N, B, G}, gi.options());
  float *ap = A.data_ptr<float>(), *cp = C.data_ptr<float>(), *tcp = TC.data_ptr<float>(), *hp = Hs.data_ptr<float>();
  const float* gp = g.data_ptr<float>();
  for (int64_t t = 0; t < T; ++t) {
    at::baddbmm_out(g, gi[t], Hs[t], wt);  // the input part + h_{t-1} W_hh^T, per model
    at::parallel_for(0, R, GRAIN, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const float* x = gp + r * G;
        float* a = ap + (t * R + r) * G;
        float* c = cp + (t * R + r) * H;
        float* tc = tcp + (t * R + r) * H;
        float* h = hp + ((t + 1) * R + r) * H;
        const float* c0 = t ? cp + ((t - 1) * R + r) * H : nullptr;
#pragma omp simd
        for (int64_t j = 0; j < H; ++j) {
          const float i = sig(x[j]), f = sig(x[H + j]), gg = tanh_(x[2 * H + j]), o = sig(x[3 * H + j]);
          const float cv = i * gg + (c0 ? f * c0[j] : 0.f);
          const float tv = tanh_(cv);
          a[j] = i; a[H + j] = f; a[2 * H + j] = gg; a[3 * H + j] = o;
          c[j] = cv; tc[j] = tv; h[j] = o * tv;
        }
      }
    });
  }
  return {Hs, A, C, TC};
}

// dH: T x N x B x H, the gradient of the outputs Hs[1:]. Returns dG (T, N, B, 4H: the gradient of gi) and dW.
std::vector<at::Tensor> backward(at::Tensor dH, at::Tensor w, at::Tensor A, at::Tensor C, at::Tensor TC, at::Tensor Hs) {
  dH = dH.contiguous();
  w = w.contiguous();
  const int64_t T = A.size(0), N = A.size(1), B = A.size(2), G = A.size(3), H = G / 4, R = N * B;
  auto dG = at::empty_like(A);
  auto dh_next = at::zeros({N, B, H}, A.options());
  auto dc = at::zeros({R, H}, A.options());
  const float *ap = A.data_ptr<float>(), *cp = C.data_ptr<float>(), *tcp = TC.data_ptr<float>();
  const float* dhp = dH.data_ptr<float>();
  float *dgp = dG.data_ptr<float>(), *dnp = dh_next.data_ptr<float>(), *dcp = dc.data_ptr<float>();
  for (int64_t t = T - 1; t >= 0; --t) {
    at::parallel_for(0, R, GRAIN, [&](int64_t r0, int64_t r1) {
      for (int64_t r = r0; r < r1; ++r) {
        const float* a = ap + (t * R + r) * G;
        const float* tc = tcp + (t * R + r) * H;
        const float* c0 = t ? cp + ((t - 1) * R + r) * H : nullptr;
        const float* dh0 = dhp + (t * R + r) * H;
        float* dn = dnp + r * H;
        float* dcr = dcp + r * H;
        float* d = dgp + (t * R + r) * G;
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
    });
    at::bmm_out(dh_next, dG[t], w);  // dh for step t-1: dG_t (B x 4H) @ W_hh (4H x H), per model
  }
  // dW[n] = sum over t, b of dG[t, n, b]^T Hs[t, n, b] (h of the step before)
  auto dGn = dG.permute({1, 3, 0, 2}).reshape({N, G, T * B});
  auto Hn = Hs.slice(0, 0, T).permute({1, 0, 2, 3}).reshape({N, T * B, H});
  return {dG, at::bmm(dGn, Hn)};
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("forward", &forward, "stacked LSTM recurrence, forward");
  m.def("backward", &backward, "stacked LSTM recurrence, backward");
}
