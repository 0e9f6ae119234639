// The C++ example of README.md, built and run by ctest (example_readme) so that it stays true.
#include <coprou/coprou.hpp>
#include <algorithm>
#include <cmath>
#include <iostream>
#include <sys/stat.h>

int main(int argc, char** argv) {
  const std::string dir = argc > 1 ? argv[1] : "../shared/parity/loss-coprou-official-s1/inputs";
  struct stat st;
  if (stat(dir.c_str(), &st) != 0) {
    std::cerr << "readme_example: skipped, " << dir << " not found (set COPROU_SHARED_DIR)\n";
    return 77;  // ctest's SKIP_RETURN_CODE
  }
  auto load4 = [&](const char* name) { return coprou::read_npy_tensor<double, 4>(dir + "/" + name + ".npy"); };
  auto load2 = [&](const char* name) { return coprou::read_npy_tensor<double, 2>(dir + "/" + name + ".npy"); };
  // --- README snippet begins ---
  coprou::Tensor4<double> tgt = load4("tgt_img"), ref = load4("ref_img_0"), depth = load4("tgt_depth"),
                          sigma = load4("tgt_sigma"), ref_depth = load4("ref_depth_0"), ref_sigma = load4("ref_sigma_0");
  coprou::Tensor2<double> pose = load2("pose_0"), pose_inv = load2("pose_inv_0");
  coprou::Tensor3<double> K = coprou::read_npy_tensor<double, 3>(dir + "/intrinsics.npy");

  coprou::Objective<double> objective(coprou::LossConfig::preset_config("coprou-official"));
  coprou::ObjectiveInputs<double> in{&tgt, &K, &depth, &sigma, {&ref}, {&ref_depth}, {&ref_sigma}, {&pose}, {&pose_inv}};
  coprou::LossValues v = objective.forward(in);

  coprou::Tensor4<double> d_depth(depth.dimensions());
  d_depth.setZero();                      // backward accumulates: zero first
  coprou::ObjectiveGrads<double> grads;
  grads.tgt_depth = &d_depth;             // ask only for what you need
  objective.backward(grads);
  std::cout << "total " << v.total << ", |d total/d depth|_max " << d_depth.abs().maximum() << "\n";

  v = objective.forward_backward(in, grads);  // or both in one call, as the trainer does
  // --- README snippet ends ---
  // forward_backward added its gradient to d_depth's: twice backward's, up to rounding
  coprou::Tensor4<double> once(depth.dimensions());
  once.setZero();
  grads.tgt_depth = &once;
  objective.backward(grads);
  double diff = 0, scale = 0;
  for (coprou::Index i = 0; i < once.size(); ++i) {
    diff = std::max(diff, std::abs(d_depth.data()[i] - 2 * once.data()[i]));
    scale = std::max(scale, std::abs(once.data()[i]));
  }
  std::cout << "forward_backward: total " << v.total << ", max |its d depth - backward's| " << diff << "\n";
  return v.total == v.total && scale > 0 && diff <= 1e-12 * scale ? 0 : 1;
}
