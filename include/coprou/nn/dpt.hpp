// The DPT head of the paper's DepthNet (Depth-Anything-V2's DPTHead as released by CoProU, with
// two sigmoid branches; parity folder depthnet-vits-s5, README §5). Trained: forward and
// backward, parameters under the released names (`projects.K`, `resize_layers.K`,
// `scratch.layerK_rn`, `scratch.refinenetK.*`, `scratch.output_conv*`, `scratch.uncertainty_conv*`).
//   proj_k  = projects[k](feat_k)                                       1×1 conv, d → C_k
//   layer_1 = convT 4×4/4 (proj_1), layer_2 = convT 2×2/2 (proj_2), layer_3 = proj_3,
//   layer_4 = conv 3×3/2 pad 1 (proj_4);   rn_k = layerK_rn(layer_k)    3×3, C_k → F, no bias
//   path_4 = fuse4(rn_4; → size rn_3), path_3 = fuse3(path_4, rn_3; → rn_2),
//   path_2 = fuse2(path_3, rn_2; → rn_1), path_1 = fuse1(path_2, rn_1; ×2)
//   fuse(x0, x1; size) = out_conv(up(RCU2(x0 + RCU1(x1)), size)),  RCU(z) = conv2(ReLU(conv1(ReLU(z)))) + z
//   branch = sigmoid(conv2_2(ReLU(conv2_0(up(conv1(path_1), 14ph × 14pw)))))   (depth s and Σ)
//   out = up([s ; Σ], output size)  [B, 2, Ho, Wo];  every `up` bilinear, align_corners = True
// Depth is 1/(10·out₀ + 0.01) (split_depth_sigma_forward, nn/depthnet.hpp), never interpolated.
// Caches hold what backward reads (the inputs of every conv); gradient temporaries and the
// im2col columns are one workspace per module, reused by every call.
#pragma once

#include <array>
#include <string>

#include "coprou/nn/activations.hpp"
#include "coprou/nn/conv.hpp"
#include "coprou/nn/upsample.hpp"

namespace coprou {
namespace nn {

/// ConvTranspose2d with kernel = stride = k and no padding (no overlap):
///   out[o, k·y + i, k·x + j] = b[o] + Σ_c in[c, y, x] · W[c, o, i, j],   W stored [Cin, Cout, k, k]
/// As one GEMM per item: Z = Wᵀ·X ([Cout·k·k, H·W]) scattered to the k×k blocks.
template <typename T>
class ConvTranspose2d {
 public:
  Index in_channels = 0, out_channels = 0, kernel = 1;
  Param<T, 4> weight;  // [Cin, Cout, k, k]
  Param<T, 1> bias;    // [Cout]

  ConvTranspose2d() = default;
  ConvTranspose2d(Index in, Index out, Index k) : in_channels(in), out_channels(out), kernel(k) {
    check(in > 0 && out > 0 && k > 0, "ConvTranspose2d: invalid configuration");
    weight.resize({in, out, k, k});
    bias.resize({out});
  }
  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    weight.visit(prefix + "weight", fn);
    bias.visit(prefix + "bias", fn);
  }

  // x [B,Cin,H,W] → y [B,Cout,k·H,k·W]
  void forward(const Tensor4<T>& x, Tensor4<T>& y, ConvScratch<T>& scratch) const {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3), k = kernel, P = H * W;
    check(x.dimension(1) == in_channels, "ConvTranspose2d: input has ", x.dimension(1), " channels, expected ",
          in_channels);
    const Index R = out_channels * k * k, Wo = k * W;
    ensure_shape(y, {B, out_channels, k * H, k * W});
    ConstMatMap<T> Wm(weight.value.data(), in_channels, R);
    for (Index b = 0; b < B; ++b) {
      MatMap<T> Z = scratch.matrix(R, P);
      Z.noalias() = Wm.transpose() * ConstMatMap<T>(x.data() + b * in_channels * P, in_channels, P);
      parallel_items(out_channels, R * P, [&](int64_t o) {
        T* plane = y.data() + (b * out_channels + o) * k * H * Wo;
        const T add = bias.value(o);
        for (Index i = 0; i < k; ++i)
          for (Index j = 0; j < k; ++j) {
            const T* z = Z.data() + ((o * k + i) * k + j) * P;
            for (Index yy = 0; yy < H; ++yy)
              for (Index xx = 0; xx < W; ++xx) plane[(k * yy + i) * Wo + k * xx + j] = z[yy * W + xx] + add;
          }
      });
    }
  }

  // dy [B,Cout,k·H,k·W]; accumulates weight.grad, bias.grad and (if dx) dx [B,Cin,H,W]
  void backward(const Tensor4<T>& x, const Tensor4<T>& dy, Tensor4<T>* dx, ConvScratch<T>& scratch) {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3), k = kernel, P = H * W;
    const Index R = out_channels * k * k, Wo = k * W;
    expect_shape(dy, {B, out_channels, k * H, k * W}, "ConvTranspose2d backward: dy");
    if (dx) expect_shape(*dx, {B, in_channels, H, W}, "ConvTranspose2d backward: dx");
    ConstMatMap<T> Wm(weight.value.data(), in_channels, R);
    MatMap<T> dWm(weight.grad.data(), in_channels, R);
    for (Index b = 0; b < B; ++b) {
      MatMap<T> dZ = scratch.matrix(R, P);  // gather the k×k blocks back into rows (o, i, j)
      parallel_items(out_channels, R * P, [&](int64_t o) {
        const T* plane = dy.data() + (b * out_channels + o) * k * H * Wo;
        for (Index i = 0; i < k; ++i)
          for (Index j = 0; j < k; ++j) {
            T* z = dZ.data() + ((o * k + i) * k + j) * P;
            for (Index yy = 0; yy < H; ++yy)
              for (Index xx = 0; xx < W; ++xx) z[yy * W + xx] = plane[(k * yy + i) * Wo + k * xx + j];
          }
      });
      for (Index o = 0; o < out_channels; ++o) bias.grad(o) += dZ.middleRows(o * k * k, k * k).sum();
      ConstMatMap<T> X(x.data() + b * in_channels * P, in_channels, P);
      dWm.noalias() += X * dZ.transpose();  // forward: Z = Wᵀ·X  →  dW += X·dZᵀ, dX += W·dZ
      if (dx) MatMap<T>(dx->data() + b * in_channels * P, in_channels, P).noalias() += Wm * dZ;
    }
  }
};

/// What a residual conv unit's backward reads: a = ReLU(z), c = ReLU(conv1(a)).
template <typename T>
struct RcuCache {
  Tensor4<T> a, c;
};

/// Residual conv unit (use_bn = False): RCU(z) = conv2(ReLU(conv1(ReLU(z)))) + z, 3×3 convs with bias.
template <typename T>
class ResidualConvUnit {
 public:
  Conv2d<T> conv1, conv2;
  ResidualConvUnit() = default;
  explicit ResidualConvUnit(Index features)
      : conv1(features, features, 3, 1, 1, true), conv2(features, features, 3, 1, 1, true) {}
  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    conv1.visit(prefix + "conv1.", fn);
    conv2.visit(prefix + "conv2.", fn);
  }
  // z [B,F,H,W] → y [B,F,H,W]
  void forward(const Tensor4<T>& z, Tensor4<T>& y, RcuCache<T>& c, ConvScratch<T>& cols) const {
    relu_forward(z, c.a);
    conv1.forward(c.a, c.c, cols);
    relu_inplace(c.c);
    conv2.forward(c.c, y, cols);
    const T* zp = z.data();
    T* yp = y.data();
    for (Index i = 0; i < y.size(); ++i) yp[i] += zp[i];
  }
  // accumulates into dz (forward: y = conv2(c) + z, c = ReLU(conv1(a)), a = ReLU(z))
  void backward(const Tensor4<T>& dy, Tensor4<T>& dz, RcuCache<T>& c, ConvScratch<T>& cols) {
    auto& w = work_;
    resize_zero(w.dc, dims_of(c.c));
    conv2.backward(c.c, dy, &w.dc, cols);
    relu_mask_inplace(c.c, w.dc);
    resize_zero(w.da, dims_of(c.a));
    conv1.backward(c.a, w.dc, &w.da, cols);
    relu_mask_inplace(c.a, w.da);
    T* d = dz.data();
    const T *g = dy.data(), *ga = w.da.data();
    for (Index i = 0; i < dz.size(); ++i) d[i] += g[i] + ga[i];
  }

 private:
  struct Work {
    Tensor4<T> dc, da;
  };
  Scratch<Work> work_;
};

template <typename T>
struct FusionCache {
  RcuCache<T> rcu1, rcu2;
  Tensor4<T> sum;  // x0 + RCU1(x1) (x0 alone without a skip): the input of RCU2
  Tensor4<T> r2;   // RCU2(sum)
  Tensor4<T> up;   // up(r2): the input of out_conv
  BilinearCache taps;
};

/// FeatureFusionBlock (expand = False, align_corners = True):
///   out = out_conv(up(RCU2(x0 + RCU1(x1)), size)); without x1: out_conv(up(RCU2(x0), size))
template <typename T>
class FusionBlock {
 public:
  ResidualConvUnit<T> rcu1, rcu2;
  Conv2d<T> out_conv;
  FusionBlock() = default;
  explicit FusionBlock(Index features) : rcu1(features), rcu2(features), out_conv(features, features, 1, 1, 0, true) {}
  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    out_conv.visit(prefix + "out_conv.", fn);
    rcu1.visit(prefix + "resConfUnit1.", fn);
    rcu2.visit(prefix + "resConfUnit2.", fn);
  }
  // x0, x1 (or null) [B,F,H,W] → y [B,F,Ho,Wo]
  void forward(const Tensor4<T>& x0, const Tensor4<T>* x1, Index Ho, Index Wo, Tensor4<T>& y, FusionCache<T>& c,
               ConvScratch<T>& cols) const {
    if (x1) {
      expect_shape(*x1, dims_of(x0), "FusionBlock: skip input");
      rcu1.forward(*x1, c.sum, c.rcu1, cols);
      T* s = c.sum.data();
      const T* a = x0.data();
      for (Index i = 0; i < c.sum.size(); ++i) s[i] = a[i] + s[i];
    } else {
      c.sum = x0;
    }
    rcu2.forward(c.sum, c.r2, c.rcu2, cols);
    upsample_bilinear_forward(c.r2, c.up, Ho, Wo, true, c.taps);
    out_conv.forward(c.up, y, cols);
  }
  // accumulates into dx0 and (with a skip) dx1
  void backward(const Tensor4<T>& dy, Tensor4<T>& dx0, Tensor4<T>* dx1, FusionCache<T>& c, ConvScratch<T>& cols) {
    auto& w = work_;
    resize_zero(w.dup, dims_of(c.up));
    out_conv.backward(c.up, dy, &w.dup, cols);
    resize_zero(w.dr2, dims_of(c.r2));
    upsample_bilinear_backward(w.dup, w.dr2, true, c.taps);
    resize_zero(w.dsum, dims_of(c.sum));
    rcu2.backward(w.dr2, w.dsum, c.rcu2, cols);
    T* d = dx0.data();
    const T* g = w.dsum.data();
    for (Index i = 0; i < dx0.size(); ++i) d[i] += g[i];
    if (dx1) rcu1.backward(w.dsum, *dx1, c.rcu1, cols);
  }

 private:
  struct Work {
    Tensor4<T> dup, dr2, dsum;
  };
  Scratch<Work> work_;
};

/// One output branch: sigmoid(conv2_2(ReLU(conv2_0(up(conv1(path_1), H×W))))).
template <typename T>
struct DptBranchCache {
  Tensor4<T> c1, up, c2, s;  // conv1 out, its upsampling, ReLU(conv2_0), sigmoid [B,1,H,W]
  BilinearCache taps;
};

template <typename T>
struct DptCache {
  std::array<Tensor4<T>, 4> proj, layer, rn, path;  // layer[2] unused (identity: proj[2])
  std::array<FusionCache<T>, 4> fuse;
  std::array<DptBranchCache<T>, 2> branch;  // 0: depth, 1: uncertainty
  Tensor4<T> sig;                           // [s ; Σ] [B,2,14ph,14pw]
  Tensor4<T> out;                           // up(sig) [B,2,Ho,Wo]
  BilinearCache out_taps;
  const Tensor4<T>& layer_k(int k) const { return k == 2 ? proj[2] : layer[size_t(k)]; }
};

template <typename T>
class DptHead {
 public:
  Index in_dim = 384, features = 64, head_features_2 = 32, patch = 14;
  std::array<Index, 4> out_channels{{48, 96, 192, 384}};
  std::array<Conv2d<T>, 4> projects;
  ConvTranspose2d<T> resize0, resize1;
  Conv2d<T> resize3;
  std::array<Conv2d<T>, 4> layer_rn;
  std::array<FusionBlock<T>, 4> refinenet;  // refinenet[k] = `scratch.refinenet<k+1>`
  std::array<Conv2d<T>, 2> conv1, conv2_0, conv2_2;  // [0] output (depth), [1] uncertainty

  DptHead() : DptHead(384, 64, {{48, 96, 192, 384}}) {}
  DptHead(Index in_dim_, Index features_, std::array<Index, 4> out_ch, Index head_features_2_ = 32, Index patch_ = 14)
      : in_dim(in_dim_), features(features_), head_features_2(head_features_2_), patch(patch_), out_channels(out_ch) {
    for (int k = 0; k < 4; ++k) {
      projects[size_t(k)] = Conv2d<T>(in_dim, out_ch[size_t(k)], 1, 1, 0, true);
      layer_rn[size_t(k)] = Conv2d<T>(out_ch[size_t(k)], features, 3, 1, 1, false);
      refinenet[size_t(k)] = FusionBlock<T>(features);
    }
    resize0 = ConvTranspose2d<T>(out_ch[0], out_ch[0], 4);
    resize1 = ConvTranspose2d<T>(out_ch[1], out_ch[1], 2);
    resize3 = Conv2d<T>(out_ch[3], out_ch[3], 3, 2, 1, true);
    for (int b = 0; b < 2; ++b) {
      conv1[size_t(b)] = Conv2d<T>(features, features / 2, 3, 1, 1, true);
      conv2_0[size_t(b)] = Conv2d<T>(features / 2, head_features_2, 3, 1, 1, true);
      conv2_2[size_t(b)] = Conv2d<T>(head_features_2, 1, 1, 1, 0, true);
    }
  }

  /// No BatchNorm in the head: fn is never called (train/replica.hpp asks every network).
  template <typename Fn>
  void for_each_batchnorm(Fn&&) {}

  void visit(const std::string& p, const ParamVisitor<T>& fn) {
    for (int k = 0; k < 4; ++k) projects[size_t(k)].visit(p + "projects." + std::to_string(k) + ".", fn);
    resize0.visit(p + "resize_layers.0.", fn);
    resize1.visit(p + "resize_layers.1.", fn);
    resize3.visit(p + "resize_layers.3.", fn);
    for (int k = 0; k < 4; ++k) layer_rn[size_t(k)].visit(p + "scratch.layer" + std::to_string(k + 1) + "_rn.", fn);
    for (int k = 0; k < 4; ++k) refinenet[size_t(k)].visit(p + "scratch.refinenet" + std::to_string(k + 1) + ".", fn);
    const char* names[2] = {"output", "uncertainty"};
    for (int b = 0; b < 2; ++b) {
      const std::string n = p + "scratch." + names[b];
      conv1[size_t(b)].visit(n + "_conv1.", fn);
      conv2_0[size_t(b)].visit(n + "_conv2.0.", fn);
      conv2_2[size_t(b)].visit(n + "_conv2.2.", fn);
    }
  }

  /// feat[k] [B,d,ph,pw] → c.out [B,2,Ho,Wo] (channel 0 the disparity sigmoid s, 1 the Σ)
  void forward(const std::array<Tensor4<T>, 4>& feat, Index Ho, Index Wo, DptCache<T>& c) {
    const Index ph = feat[0].dimension(2), pw = feat[0].dimension(3);
    for (int k = 0; k < 4; ++k) {
      check(feat[size_t(k)].dimension(1) == in_dim, "DptHead: feature ", k, " has ", feat[size_t(k)].dimension(1),
            " channels, expected ", in_dim);
      expect_shape(feat[size_t(k)], dims_of(feat[0]), "DptHead: feature map");
      projects[size_t(k)].forward(feat[size_t(k)], c.proj[size_t(k)], cols_);
    }
    resize0.forward(c.proj[0], c.layer[0], cols_);
    resize1.forward(c.proj[1], c.layer[1], cols_);
    resize3.forward(c.proj[3], c.layer[3], cols_);
    for (int k = 0; k < 4; ++k) layer_rn[size_t(k)].forward(c.layer_k(k), c.rn[size_t(k)], cols_);
    const auto& rn = c.rn;
    refinenet[3].forward(rn[3], nullptr, rn[2].dimension(2), rn[2].dimension(3), c.path[3], c.fuse[3], cols_);
    for (int k = 2; k >= 0; --k) {
      const Index h = k > 0 ? rn[size_t(k - 1)].dimension(2) : 2 * rn[0].dimension(2);
      const Index w = k > 0 ? rn[size_t(k - 1)].dimension(3) : 2 * rn[0].dimension(3);
      refinenet[size_t(k)].forward(c.path[size_t(k + 1)], &rn[size_t(k)], h, w, c.path[size_t(k)], c.fuse[size_t(k)],
                                   cols_);
    }
    for (int b = 0; b < 2; ++b) {
      auto& br = c.branch[size_t(b)];
      conv1[size_t(b)].forward(c.path[0], br.c1, cols_);
      upsample_bilinear_forward(br.c1, br.up, patch * ph, patch * pw, true, br.taps);
      conv2_0[size_t(b)].forward(br.up, br.c2, cols_);
      relu_inplace(br.c2);
      conv2_2[size_t(b)].forward(br.c2, br.s, cols_);
      sigmoid_inplace(br.s);
    }
    concat_channels_forward(c.branch[0].s, c.branch[1].s, c.sig);
    upsample_bilinear_forward(c.sig, c.out, Ho, Wo, true, c.out_taps);
  }

  /// d_out [B,2,Ho,Wo]; accumulates into the parameter gradients and (if given) d_feat[k].
  void backward(const std::array<Tensor4<T>, 4>& feat, const Tensor4<T>& d_out,
                const std::array<Tensor4<T>*, 4>& d_feat, DptCache<T>& c) {
    auto& w = work_;
    expect_shape(d_out, dims_of(c.out), "DptHead backward: d_out");
    resize_zero(w.d_sig, dims_of(c.sig));
    upsample_bilinear_backward(d_out, w.d_sig, true, c.out_taps);
    resize_zero(w.d_path[0], dims_of(c.path[0]));
    for (int b = 0; b < 2; ++b) {
      auto& br = c.branch[size_t(b)];
      resize_zero(w.d_s, dims_of(br.s));
      const Index n = br.s.size(), B = br.s.dimension(0);
      for (Index i = 0; i < B; ++i)  // channel b of d_sig
        std::copy(w.d_sig.data() + (i * 2 + b) * (n / B), w.d_sig.data() + (i * 2 + b + 1) * (n / B),
                  w.d_s.data() + i * (n / B));
      resize_zero(w.d_z, dims_of(br.s));
      sigmoid_backward(br.s, w.d_s, w.d_z);
      resize_zero(w.d_c2, dims_of(br.c2));
      conv2_2[size_t(b)].backward(br.c2, w.d_z, &w.d_c2, cols_);
      relu_mask_inplace(br.c2, w.d_c2);
      resize_zero(w.d_up, dims_of(br.up));
      conv2_0[size_t(b)].backward(br.up, w.d_c2, &w.d_up, cols_);
      resize_zero(w.d_c1, dims_of(br.c1));
      upsample_bilinear_backward(w.d_up, w.d_c1, true, br.taps);
      conv1[size_t(b)].backward(c.path[0], w.d_c1, &w.d_path[0], cols_);
    }
    for (int k = 0; k < 4; ++k) resize_zero(w.d_rn[size_t(k)], dims_of(c.rn[size_t(k)]));
    for (int k = 1; k < 4; ++k) resize_zero(w.d_path[size_t(k)], dims_of(c.path[size_t(k)]));
    for (int k = 0; k < 3; ++k)
      refinenet[size_t(k)].backward(w.d_path[size_t(k)], w.d_path[size_t(k + 1)], &w.d_rn[size_t(k)],
                                    c.fuse[size_t(k)], cols_);
    refinenet[3].backward(w.d_path[3], w.d_rn[3], nullptr, c.fuse[3], cols_);
    for (int k = 0; k < 4; ++k) {
      resize_zero(w.d_layer[size_t(k)], dims_of(c.layer_k(k)));
      layer_rn[size_t(k)].backward(c.layer_k(k), w.d_rn[size_t(k)], &w.d_layer[size_t(k)], cols_);
    }
    for (int k = 0; k < 4; ++k) resize_zero(w.d_proj[size_t(k)], dims_of(c.proj[size_t(k)]));
    resize0.backward(c.proj[0], w.d_layer[0], &w.d_proj[0], cols_);
    resize1.backward(c.proj[1], w.d_layer[1], &w.d_proj[1], cols_);
    std::swap(w.d_proj[2], w.d_layer[2]);  // identity
    resize3.backward(c.proj[3], w.d_layer[3], &w.d_proj[3], cols_);
    for (int k = 0; k < 4; ++k)
      projects[size_t(k)].backward(feat[size_t(k)], w.d_proj[size_t(k)], d_feat[size_t(k)], cols_);
  }

 private:
  struct Work {
    Tensor4<T> d_sig, d_s, d_z, d_c2, d_up, d_c1;
    std::array<Tensor4<T>, 4> d_path, d_rn, d_layer, d_proj;
  };
  Scratch<Work> work_;
  ConvScratch<T> cols_;
};

}  // namespace nn
}  // namespace coprou
