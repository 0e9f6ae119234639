// No allocation in steady state: once the networks have run at a size, a second forward and
// backward there allocates nothing (their buffers are owned and reused; an error message is
// built only on failure). Allocations are counted by coprou/testing/count_allocations.hpp, which
// replaces this executable's malloc family. The sanitizer build leaves this test out
// (tests/CMakeLists.txt: AddressSanitizer has its own malloc); without glibc it is skipped.
#include <catch2/catch.hpp>

#include <vector>

#include "coprou/core/rng.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/testing/count_allocations.hpp"
#include "coprou/train/init.hpp"
#include "skip.hpp"

using namespace coprou;

namespace {

template <int R>
void fill(Tensor<float, R>& t, Rng& rng) {
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = float(rng.uniform(-1, 1));
}

}  // namespace

TEST_CASE("the networks allocate nothing in steady state: a second forward and backward at one size",
          "[nn][memory]") {
#ifndef COPROU_COUNT_ALLOCATIONS
  fixtures_skip::skip("allocations are not counted in this build (AddressSanitizer's malloc, or no glibc)");
#endif
  Rng rng(5);
  nn::DepthNet<float> depth(0.25);
  nn::PoseNet<float> pose(0.25);
  train::init_weights(depth, 5);
  train::init_weights(pose, 6);
  depth.set_training(true);
  pose.set_training(true);
  Tensor4<float> x(2, 3, 64, 96), pair(2, 6, 64, 96), d_out(2, 2, 64, 96);
  Tensor2<float> d_pose(2, 6);
  fill(x, rng);
  fill(pair, rng);
  fill(d_out, rng);
  fill(d_pose, rng);
  nn::DepthNetCache<float> dc;
  nn::PoseNetCache<float> pc;
  auto run = [&] {
    depth.forward(x, dc);
    pose.forward(pair, pc);
    depth.backward(x, {&d_out, nullptr, nullptr, nullptr}, nullptr, dc);
    pose.backward(pair, d_pose, nullptr, pc);
  };
  for (bool shared : {false, true}) {  // each on its own scratch, then both on one (train::TrainStep)
    CAPTURE(shared);
    nn::SharedNetScratch<float> scratch;
    depth.share_scratch(shared ? &scratch : nullptr, true);
    pose.share_scratch(shared ? &scratch : nullptr, true);
    const testing::AllocationCount first = testing::count_allocations(run);
    const testing::AllocationCount second = testing::count_allocations(run);
    if (!shared) CHECK(first.allocations > 0);  // the counter sees the first call's buffers
    CHECK(first.bytes_kept > 0);
    CHECK(second.allocations == 0);
    CHECK(second.bytes_kept == 0);
    depth.share_scratch(nullptr, true);
    pose.share_scratch(nullptr, true);
  }
}
