// No allocation in steady state: once the networks have run at a size, a second forward and
// backward there allocates nothing (their buffers are owned and reused; an error message is
// built only on failure). Allocations are counted by coprou/testing/count_allocations.hpp, which
// replaces this executable's malloc family; under AddressSanitizer (its own malloc) the test is
// skipped.
#include <catch2/catch.hpp>

#include <vector>

#include "coprou/core/rng.hpp"
#include "coprou/nn/depthnet.hpp"
#include "coprou/nn/posenet.hpp"
#include "coprou/testing/count_allocations.hpp"
#include "skip.hpp"

using namespace coprou;

namespace {

template <typename Net>
void randomise(Net& net, Rng& rng) {
  net.visit("", nn::ParamVisitor<float>([&](nn::ParamRef<float>& r) {
    if (r.kind == nn::ParamKind::parameter)
      for (int64_t i = 0; i < r.size; ++i) r.value[i] = float(rng.uniform(-0.1, 0.1));
  }));
  net.set_training(true);
}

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
  randomise(depth, rng);
  randomise(pose, rng);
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
