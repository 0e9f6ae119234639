// DINOv2 ViT-S/14, the frozen backbone of the paper's DepthNet (SPEC §4; the parity folder
// depthnet-vits-s5, README §4). Inference only: its tensors are exposed as buffers (no gradient,
// the optimiser skips them), under the released names `patch_embed.proj.*`, `cls_token`,
// `pos_embed`, `mask_token`, `blocks.N.*`, `norm.*`.
//   tokens = [cls ; patch_embed(x)ᵀ] + interp(pos_embed)             // [T = 1 + ph·pw, d]
//   per block (pre-norm):  x += ls1 ⊙ proj(attn(LN1(x)));  x += ls2 ⊙ fc2(GELU(fc1(LN2(x))))
//   attn: per head softmax_row((q·dh^−½)·kᵀ)·v, heads concatenated head-major
//   features k = norm(x after block out_index[k]) without the class token → [B, d, ph, pw]
// Position embedding: the class row is copied; the G×G grid (G = 37) is resized to ph×pw by
// PyTorch's bicubic interpolate(scale_factor=((ph+0.1)/G, (pw+0.1)/G), align_corners=False,
// antialias=False): src = (dst + ½)·(1/scale_factor) − ½, taps clamped to [0, G−1], A = −0.75,
// columns summed inside the rows. As the released code does, this step runs in float32 whatever
// T is (`pos_embed_float32`), unless the grid is G×G and the image square (then no resize).
// Hot paths are GEMMs over Eigen::Maps of one workspace reused between calls (no per-token
// allocation); Eigen's GEMMs use OpenMP, so float results may differ in the last bits between
// thread counts.
#pragma once

#include <array>
#include <cmath>
#include <functional>
#include <string>
#include <type_traits>
#include <vector>

#include <Eigen/Core>

#include "coprou/core/error.hpp"
#include "coprou/core/parallel.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/nn/conv.hpp"
#include "coprou/nn/param.hpp"

namespace coprou {
namespace nn {

/// Exposes a Param-holding sub-module's tensors as buffers (frozen: no gradient).
template <typename T>
ParamVisitor<T> as_buffers(const ParamVisitor<T>& fn) {
  return [&fn](ParamRef<T>& r) {
    r.kind = ParamKind::buffer;
    r.grad = nullptr;
    fn(r);
  };
}

/// y = x·Wᵀ + b over row-major [n, in] rows, W stored [out, in] (PyTorch's Linear).
template <typename T>
struct Linear {
  Index in = 0, out = 0;
  Tensor2<T> weight;  // [out, in]
  Tensor1<T> bias;    // [out]
  Linear() = default;
  Linear(Index in_, Index out_) : in(in_), out(out_) {
    resize_zero(weight, {out, in});
    resize_zero(bias, {out});
  }
  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    visit_buffer(prefix + "weight", weight, fn);
    visit_buffer(prefix + "bias", bias, fn);
  }
  // x [n, in] → y [n, out]
  void forward(const T* x, Index n, T* y) const {
    MatMap<T> Y(y, n, out);
    Y.noalias() = ConstMatMap<T>(x, n, in) * ConstMatMap<T>(weight.data(), out, in).transpose();
    Y.rowwise() += Eigen::Map<const Eigen::Matrix<T, 1, Eigen::Dynamic>>(bias.data(), out);
  }
};

/// LayerNorm over the last dimension: (x − μ)/sqrt(var + eps)·γ + β, biased variance.
template <typename T>
struct LayerNorm {
  Index dim = 0;
  double eps = 1e-6;
  Tensor1<T> weight, bias;  // [dim]
  LayerNorm() = default;
  explicit LayerNorm(Index d, double eps_ = 1e-6) : dim(d), eps(eps_) {
    resize_zero(weight, {d});
    resize_zero(bias, {d});
  }
  void visit(const std::string& prefix, const ParamVisitor<T>& fn) {
    visit_buffer(prefix + "weight", weight, fn);
    visit_buffer(prefix + "bias", bias, fn);
  }
  // x [n, dim] → y [n, dim] (y may be x)
  void forward(const T* x, Index n, T* y) const {
    const Index d = dim;
    const T* g = weight.data();
    const T* b = bias.data();
    parallel_items(n, n * d, [&](int64_t r) {
      const T* xr = x + r * d;
      T* yr = y + r * d;
      T mean = 0;
      for (Index i = 0; i < d; ++i) mean += xr[i];
      mean /= T(d);
      T var = 0;
      for (Index i = 0; i < d; ++i) var += (xr[i] - mean) * (xr[i] - mean);
      var /= T(d);
      const T inv = T(1) / std::sqrt(var + T(eps));
      for (Index i = 0; i < d; ++i) yr[i] = (xr[i] - mean) * inv * g[i] + b[i];
    });
  }
};

template <typename T>
struct VitBlock {
  LayerNorm<T> norm1, norm2;
  Linear<T> qkv, proj, fc1, fc2;
  Tensor1<T> ls1, ls2;  // LayerScale gammas [d]
  VitBlock() = default;
  VitBlock(Index d, Index hidden) : norm1(d), norm2(d), qkv(d, 3 * d), proj(d, d), fc1(d, hidden), fc2(hidden, d) {
    resize_zero(ls1, {d});
    resize_zero(ls2, {d});
  }
  void visit(const std::string& p, const ParamVisitor<T>& fn) {
    norm1.visit(p + "norm1.", fn);
    qkv.visit(p + "attn.qkv.", fn);
    proj.visit(p + "attn.proj.", fn);
    visit_buffer(p + "ls1.gamma", ls1, fn);
    norm2.visit(p + "norm2.", fn);
    fc1.visit(p + "mlp.fc1.", fn);
    fc2.visit(p + "mlp.fc2.", fn);
    visit_buffer(p + "ls2.gamma", ls2, fn);
  }
};

/// The backbone's outputs: four normalised patch-token maps and their class tokens.
template <typename T>
struct VitFeatures {
  std::array<Tensor4<T>, 4> feat;  // [B, d, ph, pw]
  std::array<Tensor2<T>, 4> cls;   // [B, d] (unused by the head: use_clstoken = False)
  Index ph = 0, pw = 0;
};

/// Optional observer of one item's intermediates (name, data, rows, cols; row-major).
template <typename T>
using VitTap = std::function<void(const std::string&, const T*, Index, Index)>;

/// The workspace of the backbone: reused by every call (calls run one at a time).
template <typename T>
struct VitWorkspace {
  ConvScratch<T> cols;
  Tensor4<T> patches;  // [B, d, ph, pw]
  RowMatrix<T> pos;    // [T, d] the added embedding
  RowMatrix<T> x, h, qkv, scores, o, a, hidden;
  std::vector<float> pos_src, pos_dst;  // the float32 interpolation's grids
};

namespace detail {
/// PyTorch's bicubic tap weights (A = −0.75) for a fractional offset t, in S.
template <typename S>
void cubic_weights(S t, S w[4]) {
  const S A = S(-0.75);
  auto c1 = [A](S x) { return ((A + S(2)) * x - (A + S(3))) * x * x + S(1); };          // |x| ≤ 1
  auto c2 = [A](S x) { return ((A * x - S(5) * A) * x + S(8) * A) * x - S(4) * A; };  // 1 < |x| < 2
  w[0] = c2(t + S(1));
  w[1] = c1(t);
  w[2] = c1(S(1) - t);
  w[3] = c2(S(1) - t + S(1));
}

/// Bicubic resize of a [G, G, d] grid (row-major, channel last) to [oh, ow, d] with PyTorch's
/// scale_factor mapping, every step in S. src/dst are [rows, cols, d].
template <typename S>
void bicubic_grid(const S* src, Index G, Index d, Index oh, Index ow, double sf_y, double sf_x, S* dst) {
  auto taps = [G](Index n, double sf, std::vector<std::array<Index, 4>>& idx, std::vector<std::array<S, 4>>& w) {
    const S step = S(1.0 / sf);  // PyTorch: compute_scales_value = 1/scale_factor, cast to S
    idx.resize(size_t(n));
    w.resize(size_t(n));
    for (Index o = 0; o < n; ++o) {
      const S real = step * (S(o) + S(0.5)) - S(0.5);
      Index i0 = static_cast<Index>(std::floor(real));
      if (i0 > G - 1) i0 = G - 1;
      S t = real - S(i0);
      t = std::min(std::max(t, S(0)), S(1));
      S ww[4];
      cubic_weights<S>(t, ww);
      for (int j = 0; j < 4; ++j) {
        Index k = i0 - 1 + j;
        idx[size_t(o)][size_t(j)] = k < 0 ? 0 : (k > G - 1 ? G - 1 : k);
        w[size_t(o)][size_t(j)] = ww[j];
      }
    }
  };
  std::vector<std::array<Index, 4>> iy, ix;
  std::vector<std::array<S, 4>> wy, wx;
  taps(oh, sf_y, iy, wy);
  taps(ow, sf_x, ix, wx);
  for (Index y = 0; y < oh; ++y)
    for (Index x = 0; x < ow; ++x) {
      S* out = dst + (y * ow + x) * d;
      for (Index c = 0; c < d; ++c) {
        S acc = 0;
        for (int j = 0; j < 4; ++j) {
          const S* row = src + iy[size_t(y)][size_t(j)] * G * d;
          S inner = 0;
          for (int i = 0; i < 4; ++i) {
            const S a = row[ix[size_t(x)][size_t(i)] * d + c], b = wx[size_t(x)][size_t(i)];
            inner = i == 0 ? a * b : inner + a * b;
          }
          const S v = inner * wy[size_t(y)][size_t(j)];
          acc = j == 0 ? v : acc + v;
        }
        out[c] = acc;
      }
    }
}
}  // namespace detail

template <typename T>
class Vit {
 public:
  Index embed_dim = 384, depth = 12, num_heads = 6, patch = 14, grid = 37, hidden = 1536;
  double interpolate_offset = 0.1;
  bool pos_embed_float32 = true;  ///< interpolate the position embedding in float32 (as released)
  std::array<int, 4> out_indices{{2, 5, 8, 11}};

  Conv2d<T> patch_embed;  // `patch_embed.proj`, d × 3 × p × p, stride p
  Tensor3<T> cls_token;   // [1, 1, d]
  Tensor3<T> pos_embed;   // [1, 1 + G², d]
  Tensor2<T> mask_token;  // [1, d] (unused)
  std::vector<VitBlock<T>> blocks;
  LayerNorm<T> norm;

  Vit() : Vit(384, 12, 6) {}
  /// ViT-S/14: Vit(384, 12, 6). Smaller configurations serve the tests.
  Vit(Index dim, Index depth_, Index heads, Index patch_ = 14, Index grid_ = 37, Index mlp_ratio = 4)
      : embed_dim(dim), depth(depth_), num_heads(heads), patch(patch_), grid(grid_), hidden(mlp_ratio * dim),
        patch_embed(3, dim, patch_, patch_, 0, true), norm(dim) {
    check(dim % heads == 0, "Vit: embed_dim ", dim, " is not a multiple of num_heads ", heads);
    resize_zero(cls_token, {1, 1, dim});
    resize_zero(pos_embed, {1, 1 + grid * grid, dim});
    resize_zero(mask_token, {1, dim});
    for (Index i = 0; i < depth; ++i) blocks.emplace_back(dim, hidden);
  }
  /// A shallow configuration must name its own feature blocks.
  void set_out_indices(std::array<int, 4> idx) {
    for (auto& k : idx) check(k >= 0 && k < depth, "Vit: out index ", k, " outside ", depth, " blocks");
    out_indices = idx;
  }

  void visit(const std::string& p, const ParamVisitor<T>& fn) {
    visit_buffer(p + "cls_token", cls_token, fn);
    visit_buffer(p + "pos_embed", pos_embed, fn);
    visit_buffer(p + "mask_token", mask_token, fn);
    patch_embed.visit(p + "patch_embed.proj.", as_buffers<T>(fn));
    for (Index i = 0; i < depth; ++i) blocks[size_t(i)].visit(p + "blocks." + std::to_string(i) + ".", fn);
    norm.visit(p + "norm.", fn);
  }

  /// The position embedding added for an H×W input ([1 + ph·pw, d], class row first). Recomputed
  /// on every call (it is cheap next to one block, and never stale after new weights are loaded)
  /// into buffers of the workspace.
  const RowMatrix<T>& pos_embed_for(Index H, Index W) {
    auto& w = work_;
    const Index ph = H / patch, pw = W / patch, d = embed_dim, n = grid * grid;
    w.pos.resize(1 + ph * pw, d);
    const T* pe = pos_embed.data();
    if (ph * pw == n && H == W) {  // the released early return: no interpolation at all
      std::copy(pe, pe + (1 + n) * d, w.pos.data());
      return w.pos;
    }
    for (Index c = 0; c < d; ++c) w.pos(0, c) = pe[c];
    const double sf_y = (double(ph) + interpolate_offset) / double(grid);
    const double sf_x = (double(pw) + interpolate_offset) / double(grid);
    check(Index(std::floor(grid * sf_y)) == ph && Index(std::floor(grid * sf_x)) == pw,
          "Vit: position-embedding resize does not give the ", ph, "x", pw, " patch grid");
    if (pos_embed_float32 || std::is_same<T, float>::value) {
      w.pos_src.resize(size_t(n * d));
      w.pos_dst.resize(size_t(ph * pw * d));
      for (Index i = 0; i < n * d; ++i) w.pos_src[size_t(i)] = float(pe[d + i]);
      detail::bicubic_grid<float>(w.pos_src.data(), grid, d, ph, pw, sf_y, sf_x, w.pos_dst.data());
      for (Index i = 0; i < ph * pw * d; ++i) w.pos.data()[d + i] = T(w.pos_dst[size_t(i)]);
    } else {
      detail::bicubic_grid<T>(pe + d, grid, d, ph, pw, sf_y, sf_x, w.pos.data() + d);
    }
    return w.pos;
  }

  // x [B, 3, H, W] (H, W multiples of the patch) → out.feat[k] [B, d, H/p, W/p]
  void forward(const Tensor4<T>& x, VitFeatures<T>& out, const VitTap<T>& tap = {}) {
    const Index B = x.dimension(0), H = x.dimension(2), W = x.dimension(3), d = embed_dim;
    check(x.dimension(1) == 3, "Vit: input has ", x.dimension(1), " channels, expected 3");
    check(H % patch == 0 && W % patch == 0 && H > 0 && W > 0, "Vit: input ", W, "x", H,
          " is not a multiple of the patch size ", patch);
    for (auto& k : out_indices) check(k >= 0 && k < depth, "Vit: out index ", k, " outside ", depth, " blocks");
    const Index ph = H / patch, pw = W / patch, n = ph * pw, Tn = n + 1;
    auto& w = work_;
    out.ph = ph, out.pw = pw;
    for (int k = 0; k < 4; ++k) {
      ensure_shape(out.feat[size_t(k)], {B, d, ph, pw});
      ensure_shape(out.cls[size_t(k)], {B, d});
    }
    patch_embed.forward(x, w.patches, w.cols);
    const RowMatrix<T>& pos = pos_embed_for(H, W);
    w.x.resize(Tn, d);
    w.h.resize(Tn, d);
    for (Index b = 0; b < B; ++b) {
      const T* pe = w.patches.data() + b * d * n;  // [d, n]
      if (tap) {
        RowMatrix<T> t = ConstMatMap<T>(pe, d, n).transpose();
        tap("patch_embed", t.data(), n, d);
        tap("pos_embed_added", pos.data(), Tn, d);
      }
      for (Index c = 0; c < d; ++c) w.x(0, c) = cls_token.data()[c] + pos(0, c);
      for (Index c = 0; c < d; ++c)
        for (Index p = 0; p < n; ++p) w.x(1 + p, c) = pe[c * n + p] + pos(1 + p, c);
      if (tap) tap("tokens_in", w.x.data(), Tn, d);
      for (Index i = 0; i < depth; ++i) {
        block_forward(blocks[size_t(i)], Tn, tap && i == 0 ? &tap : nullptr);
        if (tap) tap("block" + two_digits(i), w.x.data(), Tn, d);
        for (int k = 0; k < 4; ++k) {
          if (out_indices[size_t(k)] != i) continue;
          norm.forward(w.x.data(), Tn, w.h.data());
          T* f = out.feat[size_t(k)].data() + b * d * n;  // token 1 + p → pixel p
          for (Index p = 0; p < n; ++p)
            for (Index c = 0; c < d; ++c) f[c * n + p] = w.h(1 + p, c);
          for (Index c = 0; c < d; ++c) out.cls[size_t(k)](b, c) = w.h(0, c);
        }
      }
    }
  }

 private:
  static std::string two_digits(Index i) { return (i < 10 ? "0" : "") + std::to_string(i); }

  // One block on work_.x [Tn, d] in place.
  void block_forward(const VitBlock<T>& blk, Index Tn, const VitTap<T>* tap) {
    auto& w = work_;
    const Index d = embed_dim, nh = num_heads, dh = d / nh;
    w.qkv.resize(Tn, 3 * d);
    w.scores.resize(Tn, Tn);
    w.o.resize(Tn, d);
    w.a.resize(Tn, d);
    w.hidden.resize(Tn, hidden);
    blk.norm1.forward(w.x.data(), Tn, w.h.data());
    if (tap) (*tap)("block00_norm1", w.h.data(), Tn, d);
    blk.qkv.forward(w.h.data(), Tn, w.qkv.data());  // column which·d + head·dh + k
    const T scale = T(1) / std::sqrt(T(dh));
    using Strided = Eigen::Map<RowMatrix<T>, 0, Eigen::OuterStride<>>;
    for (Index hd = 0; hd < nh; ++hd) {
      Strided q(w.qkv.data() + hd * dh, Tn, dh, Eigen::OuterStride<>(3 * d));
      Strided k(w.qkv.data() + d + hd * dh, Tn, dh, Eigen::OuterStride<>(3 * d));
      Strided v(w.qkv.data() + 2 * d + hd * dh, Tn, dh, Eigen::OuterStride<>(3 * d));
      q *= scale;  // q is scaled before the product, as released
      w.scores.noalias() = q * k.transpose();
      parallel_items(Tn, Tn * Tn, [&](int64_t r) {  // softmax over each row
        T* s = w.scores.data() + r * Tn;
        T mx = s[0];
        for (Index j = 1; j < Tn; ++j) mx = std::max(mx, s[j]);
        T sum = 0;
        for (Index j = 0; j < Tn; ++j) {
          s[j] = std::exp(s[j] - mx);
          sum += s[j];
        }
        const T inv = T(1) / sum;
        for (Index j = 0; j < Tn; ++j) s[j] *= inv;
      });
      Strided o(w.o.data() + hd * dh, Tn, dh, Eigen::OuterStride<>(d));
      o.noalias() = w.scores * v;
    }
    blk.proj.forward(w.o.data(), Tn, w.a.data());
    if (tap) (*tap)("block00_attn", w.a.data(), Tn, d);
    add_scaled(w.a, blk.ls1);
    blk.norm2.forward(w.x.data(), Tn, w.h.data());
    blk.fc1.forward(w.h.data(), Tn, w.hidden.data());
    T* z = w.hidden.data();
    parallel_items(Tn, Tn * hidden, [&](int64_t r) {  // exact GELU: ½·z·(1 + erf(z/√2))
      T* zr = z + r * hidden;
      for (Index j = 0; j < hidden; ++j) zr[j] = T(0.5) * zr[j] * (T(1) + std::erf(zr[j] * T(M_SQRT1_2)));
    });
    blk.fc2.forward(w.hidden.data(), Tn, w.a.data());
    if (tap) (*tap)("block00_mlp", w.a.data(), Tn, d);
    add_scaled(w.a, blk.ls2);
  }

  // x += gamma ⊙ a (LayerScale and the residual)
  void add_scaled(const RowMatrix<T>& a, const Tensor1<T>& gamma) {
    auto& x = work_.x;
    const Index d = embed_dim;
    for (Index r = 0; r < x.rows(); ++r)
      for (Index c = 0; c < d; ++c) x(r, c) += gamma.data()[c] * a(r, c);
  }

  Scratch<VitWorkspace<T>> work_;
};

}  // namespace nn
}  // namespace coprou
