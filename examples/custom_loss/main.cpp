// A user's own loss term, written as a forward/backward pair on top of coprou's warp and
// gradient-checked with coprou::testing — the workflow of docs/adding-a-loss-term.md.
//
// The term: a Charbonnier photometric error over the valid pixels of the warped reference,
//   L = Σ_valid sqrt((I_t − Ĩ)² + ε²) / (3·n_valid),
// differentiated with respect to the target depth and the pose.
#include <coprou/coprou.hpp>

#include <cmath>
#include <iostream>

using namespace coprou;

template <typename T>
struct CharbonnierTerm {
  WarpCache<T> warp;
  Tensor4<T> warped, d_warped;
  Tensor3<T> d_ix, d_iy;
  double count = 0;
  T eps = T(1e-2);

  // forward: L = Σ_valid ρ(I_t − Ĩ) / (3 n),  ρ(e) = sqrt(e² + ε²)
  double forward(const Tensor4<T>& tgt, const Tensor4<T>& ref, const Tensor4<T>& depth, const Tensor2<T>& pose,
                 const Tensor3<T>& K) {
    warp_forward(depth, pose, K, WarpOptions{}, warp);
    sample_forward(ref, warp, warped);
    double sum = 0;
    count = 0;
    for (Index b = 0; b < tgt.dimension(0); ++b)
      for (Index y = 0; y < tgt.dimension(2); ++y)
        for (Index x = 0; x < tgt.dimension(3); ++x) {
          if (warp.valid(b, y, x) == T(0)) continue;
          count += 3;
          for (Index c = 0; c < 3; ++c) {
            const T e = tgt(b, c, y, x) - warped(b, c, y, x);
            sum += std::sqrt(static_cast<double>(e * e + eps * eps));
          }
        }
    return count > 0 ? sum / count : 0.0;
  }

  // backward: ∂L/∂Ĩ = −e / (ρ(e)·3n), then through the sampler and the warp (accumulating).
  void backward(const Tensor4<T>& tgt, const Tensor4<T>& ref, const Tensor4<T>& depth, double d_loss,
                Tensor4<T>* d_depth, Tensor2<T>* d_pose) {
    resize_zero(d_warped, dims_of(tgt));
    for (Index b = 0; b < tgt.dimension(0); ++b)
      for (Index y = 0; y < tgt.dimension(2); ++y)
        for (Index x = 0; x < tgt.dimension(3); ++x) {
          if (warp.valid(b, y, x) == T(0)) continue;
          for (Index c = 0; c < 3; ++c) {
            const T e = tgt(b, c, y, x) - warped(b, c, y, x);
            d_warped(b, c, y, x) = static_cast<T>(-d_loss / count) * e / std::sqrt(e * e + eps * eps);
          }
        }
    resize_zero(d_ix, dims_of(warp.ix));
    resize_zero(d_iy, dims_of(warp.iy));
    sample_backward(ref, warp, d_warped, static_cast<Tensor4<T>*>(nullptr), &d_ix, &d_iy);
    warp_backward(depth, warp, &d_ix, &d_iy, static_cast<Tensor3<T>*>(nullptr), d_depth, d_pose);
  }
};

int main() {
  // Small synthetic inputs: a smooth texture, a slanted depth, a forward motion.
  const Index B = 1, H = 12, W = 16;
  Tensor4<double> tgt(B, 3, H, W), ref(B, 3, H, W), depth(B, 1, H, W);
  for (Index c = 0; c < 3; ++c)
    for (Index y = 0; y < H; ++y)
      for (Index x = 0; x < W; ++x) {
        tgt(0, c, y, x) = std::sin(0.5 * x + c) * std::cos(0.4 * y);
        ref(0, c, y, x) = std::sin(0.5 * x + 0.3 + c) * std::cos(0.4 * y - 0.2);
      }
  for (Index y = 0; y < H; ++y)
    for (Index x = 0; x < W; ++x) depth(0, 0, y, x) = 3.0 + 0.2 * y + 0.05 * x;
  Tensor2<double> pose(B, 6);
  pose.setValues({{0.05, -0.02, 0.2, 0.01, -0.02, 0.005}});
  Tensor3<double> K(B, 3, 3);
  K.setValues({{{12.0, 0.0, 7.5}, {0.0, 12.0, 5.5}, {0.0, 0.0, 1.0}}});

  CharbonnierTerm<double> term;
  term.forward(tgt, ref, depth, pose, K);
  Tensor4<double> d_depth(B, 1, H, W);
  Tensor2<double> d_pose(B, 6);
  d_depth.setZero();
  d_pose.setZero();
  term.backward(tgt, ref, depth, 1.0, &d_depth, &d_pose);

  auto loss = [&] { return term.forward(tgt, ref, depth, pose, K); };
  testing::GradCheckOptions opts;
  opts.tolerance = 1e-5;
  opts.step = 1e-5;  // a mean over many pixels is O(1): h ≈ (ε_machine)^(1/3) balances round-off
  const auto r_depth = testing::check_gradient("charbonnier d/d depth", depth.data(), depth.size(), d_depth.data(), loss, opts);
  opts.step = 1e-7;  // a pose moves every pixel: keep the bilinear cells fixed within the step
  const auto r_pose = testing::check_gradient("charbonnier d/d pose", pose.data(), pose.size(), d_pose.data(), loss, opts);
  std::cout << r_depth.str() << "\n" << r_pose.str() << "\n";
  return r_depth.ok && r_pose.ok ? 0 : 1;
}
