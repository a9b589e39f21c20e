// The Mamba block's inference forwards on the CPU, fused (built by cpu_fused.py through
// torch.utils.cpp_extension). The selective scan makes one pass per step over the state instead of
// PyTorch's five small kernels, with the softplus of delta before and the D skip and silu(z) gate after:
// the arguments and float32 math of selective_scan.py. The causal conv adds its taps and the silu in one
// pass per row.
#include <torch/extension.h>

#include <ATen/Parallel.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <utility>
#include <vector>

// glibc declares its vector expf and log1pf (libmvec) only under __FAST_MATH__, which GCC defines only with
// every fast-math flag on; cpu_fused.py turns -ffinite-math-only off (with it, silu(-89) was NaN), so the
// loops below declare them here to keep calling them.
#if defined(__x86_64__) && !defined(__FAST_MATH__)
extern "C" {
#pragma omp declare simd notinbranch
float expf(float) noexcept;
#pragma omp declare simd notinbranch
float log1pf(float) noexcept;
}
#endif

namespace {

// Rows of a (batch, L, width) tensor whose last dimension is contiguous.
struct Rows {
  const float* data;
  int64_t batch_stride, time_stride;
  const float* at(int64_t b, int64_t t) const { return data + b * batch_stride + t * time_stride; }
};

Rows rows(const torch::Tensor& x) { return {x.data_ptr<float>(), x.stride(0), x.stride(1)}; }

}  // namespace

// One batch item's scan. The options are template parameters: a branch inside a `simd` loop keeps GCC
// from vectorizing it (measured 4x slower).
template <bool HAS_BIAS, bool SOFTPLUS, bool HAS_D, bool HAS_Z>
void scan_item(int64_t b, int64_t L, int64_t d, int64_t n, const Rows& ur, const Rows& dr, const Rows& br,
               const Rows& cr, const Rows& zr, const float* a, const float* dv, const float* bias, float* yp,
               float* h, float* dl, float* du) {
  std::fill(h, h + n * d, 0.0f);
  for (int64_t t = 0; t < L; ++t) {
    const float *ut = ur.at(b, t), *dt = dr.at(b, t), *bt = br.at(b, t), *ct = cr.at(b, t);
    float* yt = yp + (b * L + t) * d;
#pragma omp simd
    for (int64_t j = 0; j < d; ++j) {
      float x = dt[j];
      if constexpr (HAS_BIAS) x += bias[j];
      if constexpr (SOFTPLUS) x = x > 20.0f ? x : std::log1p(std::exp(x));  // F.softplus's threshold
      dl[j] = x;
      du[j] = x * ut[j];
      yt[j] = 0.0f;
    }
    for (int64_t k = 0; k < n; ++k) {
      const float bk = bt[k], ck = ct[k];
      const float* ak = a + k * d;
      float* hk = h + k * d;
#pragma omp simd
      for (int64_t j = 0; j < d; ++j) {
        const float hv = std::exp(dl[j] * ak[j]) * hk[j] + bk * du[j];
        hk[j] = hv;
        yt[j] += ck * hv;
      }
    }
    if constexpr (HAS_D || HAS_Z) {
      const float* zt = HAS_Z ? zr.at(b, t) : nullptr;
#pragma omp simd
      for (int64_t j = 0; j < d; ++j) {
        float v = yt[j];
        if constexpr (HAS_D) v += dv[j] * ut[j];
        if constexpr (HAS_Z) v *= zt[j] / (1.0f + std::exp(-zt[j]));
        yt[j] = v;
      }
    }
  }
}

// The instantiation for these options: index bias | softplus << 1 | D << 2 | z << 3.
template <size_t... I>
constexpr auto make_table(std::index_sequence<I...>) {
  return std::array{&scan_item<bool(I & 1), bool(I & 2), bool(I & 4), bool(I & 8)>...};
}
constexpr auto SCAN_ITEMS = make_table(std::make_index_sequence<16>{});

// u, delta, z: (batch, L, d_inner); At: (d_state, d_inner) contiguous, the transposed A; B, C: (batch, L,
// d_state); D, delta_bias: (d_inner,) or empty. All float32 with a contiguous last dimension.
torch::Tensor scan_forward(const torch::Tensor& u, const torch::Tensor& delta, const torch::Tensor& At,
                           const torch::Tensor& B, const torch::Tensor& C, const torch::Tensor& D,
                           const torch::Tensor& z, const torch::Tensor& delta_bias, bool delta_softplus) {
  const int64_t nb = u.size(0), L = u.size(1), d = u.size(2), n = At.size(0);
  auto y = torch::empty({nb, L, d}, u.options());
  const bool has_bias = delta_bias.numel() > 0, has_d = D.numel() > 0, has_z = z.numel() > 0;
  const Rows ur = rows(u), dr = rows(delta), br = rows(B), cr = rows(C);
  const Rows zr = has_z ? rows(z) : Rows{nullptr, 0, 0};
  const float* a = At.data_ptr<float>();
  const float* dv = has_d ? D.data_ptr<float>() : nullptr;
  const float* bias = has_bias ? delta_bias.data_ptr<float>() : nullptr;
  float* yp = y.data_ptr<float>();
  const auto item = SCAN_ITEMS[has_bias | delta_softplus << 1 | has_d << 2 | has_z << 3];
  at::parallel_for(0, nb, 1, [&](int64_t begin, int64_t end) {
    std::vector<float> h(n * d), dl(d), du(d);  // the running state and one step's delta and delta * u
    for (int64_t b = begin; b < end; ++b)
      item(b, L, d, n, ur, dr, br, cr, zr, a, dv, bias, yp, h.data(), dl.data(), du.data());
  });
  return y;
}

// silu(causal depthwise conv1d(x) + bias): x (batch, L, d_inner) with a contiguous last dimension, weight
// (d_inner, 1, K), bias (d_inner,) or empty; returns (batch, L, d_inner) contiguous, float32.
torch::Tensor conv_silu_forward(const torch::Tensor& x, const torch::Tensor& weight, const torch::Tensor& bias) {
  const int64_t nb = x.size(0), L = x.size(1), d = x.size(2), K = weight.size(2);
  auto out = torch::empty({nb, L, d}, x.options());
  const Rows xr = rows(x);
  const auto wt = weight.reshape({d, K}).t().contiguous();  // (K, d): tap k of every channel in a row
  const float* w = wt.data_ptr<float>();
  const float* bv = bias.numel() > 0 ? bias.data_ptr<float>() : nullptr;
  float* op = out.data_ptr<float>();
  at::parallel_for(0, nb * L, 1, [&](int64_t begin, int64_t end) {
    for (int64_t row = begin; row < end; ++row) {
      const int64_t b = row / L, t = row % L;
      float* ot = op + row * d;
#pragma omp simd
      for (int64_t j = 0; j < d; ++j) ot[j] = bv ? bv[j] : 0.0f;
      for (int64_t k = std::max<int64_t>(0, K - 1 - t); k < K; ++k) {  // tap k reads x at t - (K - 1) + k
        const float *xt = xr.at(b, t - (K - 1) + k), *wk = w + k * d;
#pragma omp simd
        for (int64_t j = 0; j < d; ++j) ot[j] += wk[j] * xt[j];
      }
#pragma omp simd
      for (int64_t j = 0; j < d; ++j) ot[j] = ot[j] / (1.0f + std::exp(-ot[j]));
    }
  });
  return out;
}

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("scan_forward", &scan_forward);
  m.def("conv_silu_forward", &conv_silu_forward);
}
