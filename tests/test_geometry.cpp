// geometry/: pose vectors and their Jacobians, intrinsics operations, and the inverse warp
// (properties and gradient checks in both sampling conventions, with pixels leaving the image).
#include <catch2/catch.hpp>

#include "coprou/geometry/warp.hpp"
#include "coprou/testing/gradcheck.hpp"
#include "loss_fixtures.hpp"

using namespace coprou;
using testing::check_vjp;

namespace {
// ∂R/∂angles against central differences, for one parameterisation.
testing::GradCheckReport check_rotation_jacobian(RotationParam param, Vec3<double> angles) {
  auto forward = [&](double* y) {
    Vec6<double> p;
    p << 0, 0, 0, angles(0), angles(1), angles(2);
    const auto X = pose_vec2mat<double>(p.data(), param, false);
    for (int i = 0; i < 9; ++i) y[i] = X.R.data()[i];
  };
  auto vjp = [&](const double* w, double* g) {
    Vec6<double> p;
    p << 0, 0, 0, angles(0), angles(1), angles(2);
    const auto X = pose_vec2mat<double>(p.data(), param, true);
    for (int k = 0; k < 3; ++k)
      for (int i = 0; i < 9; ++i) g[k] += w[i] * X.dR[k].data()[i];
  };
  return check_vjp(param == RotationParam::euler ? "dR/d euler" : "dR/d axis-angle", angles.data(), 3, 9, forward, vjp);
}
}  // namespace

TEST_CASE("Euler rotation is Rx·Ry·Rz with the standard axis rotations", "[pose]") {
  const double a = 0.3;
  Mat3<double> Rx;
  Rx << 1, 0, 0, 0, std::cos(a), -std::sin(a), 0, std::sin(a), std::cos(a);
  CHECK((euler_to_rotation<double>(a, 0, 0) - Rx).norm() < 1e-15);
  Mat3<double> Ry;
  Ry << std::cos(a), 0, std::sin(a), 0, 1, 0, -std::sin(a), 0, std::cos(a);
  CHECK((euler_to_rotation<double>(0, a, 0) - Ry).norm() < 1e-15);
  const Mat3<double> R = euler_to_rotation<double>(0.1, -0.2, 0.3);
  const Mat3<double> expect = euler_to_rotation<double>(0.1, 0, 0) * euler_to_rotation<double>(0, -0.2, 0) *
                              euler_to_rotation<double>(0, 0, 0.3);
  CHECK((R - expect).norm() < 1e-15);
  CHECK((rotation_to_euler(R) - Vec3<double>(0.1, -0.2, 0.3)).norm() < 1e-14);
}

TEST_CASE("rotation Jacobians match finite differences", "[pose][gradcheck]") {
  for (const Vec3<double>& a : {Vec3<double>(0.1, -0.2, 0.3), Vec3<double>(1.2, 0.4, -2.0), Vec3<double>(0, 0, 0)}) {
    auto e = check_rotation_jacobian(RotationParam::euler, a);
    INFO(e.str());
    CHECK(e.ok);
  }
  for (const Vec3<double>& a : {Vec3<double>(0.1, -0.2, 0.3), Vec3<double>(1.2, 0.4, -2.0)}) {
    auto r = check_rotation_jacobian(RotationParam::axis_angle, a);
    INFO(r.str());
    CHECK(r.ok);
  }
}

TEST_CASE("axis-angle agrees with Eigen::AngleAxis and inverts", "[pose]") {
  const Vec3<double> w(0.3, -0.5, 0.8);
  const Mat3<double> R = axis_angle_to_rotation<double>(w);
  const Mat3<double> expect = Eigen::AngleAxis<double>(w.norm(), w.normalized()).toRotationMatrix();
  CHECK((R - expect).norm() < 1e-14);
  CHECK((rotation_to_axis_angle(R) - w).norm() < 1e-12);
  const Vec6<double> p = mat2pose_vec<double>(R, Vec3<double>(1, 2, 3), RotationParam::axis_angle);
  CHECK((p.tail<3>() - w).norm() < 1e-12);
  CHECK(parse_rotation_param("axis-angle") == RotationParam::axis_angle);
  CHECK_THROWS_WITH(parse_rotation_param("quaternion"), Catch::Contains("quaternion"));
}

TEST_CASE("rigid inverse composes to the identity", "[pose]") {
  const Mat3<double> R = euler_to_rotation<double>(0.2, 0.1, -0.4);
  const auto M = to_homogeneous<double>(R, Vec3<double>(0.5, -1, 2));
  CHECK((M * invert_rigid(M) - Eigen::Matrix4d::Identity()).norm() < 1e-14);
}

TEST_CASE("intrinsics follow resize, crop and flip", "[camera]") {
  Mat3<double> K;
  K << 700, 0, 600, 0, 710, 180, 0, 0, 1;
  const Mat3<double> S = scale_intrinsics(K, 0.5, 0.25);
  CHECK(S(0, 0) == 350);
  CHECK(S(0, 2) == 300);
  CHECK(S(1, 1) == 177.5);
  CHECK(S(1, 2) == 45);
  const Mat3<double> C = crop_intrinsics(K, 10.0, 20.0);
  CHECK(C(0, 2) == 590);
  CHECK(C(1, 2) == 160);
  CHECK(flip_intrinsics(K, 1241.0)(0, 2) == 641);
  CHECK((invert_intrinsics(K) * K - Mat3<double>::Identity()).norm() < 1e-15);
  Mat3<double> bad = K;
  bad(2, 0) = 1;
  CHECK_THROWS_WITH(check_intrinsics(bad, "intrinsics.npy"), Catch::Contains("intrinsics.npy") && Catch::Contains("last row"));
}

namespace {
struct WarpSetup {
  Tensor4<double> depth, src;
  Tensor2<double> pose;
  Tensor3<double> K;
};
WarpSetup warp_setup(double fx, double tx) {
  WarpSetup s;
  const Index H = 8, W = 10;
  s.depth.resize(1, 1, H, W);
  s.depth.setConstant(4.0);
  s.src.resize(1, 2, H, W);
  for (Index i = 0; i < s.src.size(); ++i) s.src.data()[i] = std::sin(0.37 * i) + 0.01 * i;
  s.pose.resize(1, 6);
  s.pose.setZero();
  s.pose(0, 0) = tx;
  s.K.resize(1, 3, 3);
  s.K.setZero();
  s.K(0, 0, 0) = fx;
  s.K(0, 1, 1) = fx;
  s.K(0, 0, 2) = 4.5;
  s.K(0, 1, 2) = 3.5;
  s.K(0, 2, 2) = 1;
  return s;
}
/// Warps s.src with the exact convention; returns the sampled map, fills the cache.
Tensor4<double> warp_exact(const WarpSetup& s, WarpCache<double>& c) {
  WarpOptions o;
  o.sampling = Sampling::exact;
  warp_forward(s.depth, s.pose, s.K, o, c);
  Tensor4<double> out;
  sample_forward(s.src, c, out);
  return out;
}
}  // namespace

TEST_CASE("zero pose warps to the identity (exact sampling)", "[warp]") {
  WarpSetup s = warp_setup(8.0, 0.0);
  WarpCache<double> c;
  const Tensor4<double> out = warp_exact(s, c);
  for (Index ch = 0; ch < 2; ++ch)
    for (Index y = 1; y < 7; ++y)
      for (Index x = 1; x < 9; ++x) {
        CHECK(c.valid(0, y, x) == 1.0);
        CHECK(out(0, ch, y, x) == Approx(s.src(0, ch, y, x)).margin(1e-12));
        CHECK(c.computed_depth(0, y, x) == Approx(4.0));
      }
}

TEST_CASE("official sampling reads at u·W/(W−1) − ½ (the released mismatch)", "[warp]") {
  WarpSetup s = warp_setup(8.0, 0.0);
  WarpCache<double> c;
  warp_forward(s.depth, s.pose, s.K, WarpOptions{}, c);
  for (Index x = 0; x < 10; ++x) CHECK(c.ix(0, 3, x) == Approx(x * 10.0 / 9.0 - 0.5).margin(1e-12));
  CHECK(c.iy(0, 5, 2) == Approx(5 * 8.0 / 7.0 - 0.5).margin(1e-12));
}

TEST_CASE("an integer translation warps to a shift, and pixels beyond the edge are invalid", "[warp]") {
  // u = x + fx·tx/D: with fx = 8, D = 4, tx = 1 the shift is exactly 2 pixels.
  WarpSetup s = warp_setup(8.0, 1.0);
  WarpCache<double> c;
  const Tensor4<double> out = warp_exact(s, c);
  for (Index y = 0; y < 8; ++y)
    for (Index x = 0; x < 10; ++x) {
      if (x + 2 <= 9) {
        CHECK(c.valid(0, y, x) == 1.0);
        CHECK(out(0, 1, y, x) == Approx(s.src(0, 1, y, x + 2)).margin(1e-12));
      } else {
        CHECK(c.valid(0, y, x) == 0.0);
        CHECK(out(0, 1, y, x) == 0.0);
      }
    }
}

TEST_CASE("parse_sampling rejects unknown names", "[warp][errors]") {
  CHECK(parse_sampling("exact") == Sampling::exact);
  CHECK_THROWS_WITH(parse_sampling("nearest"), Catch::Contains("nearest"));
}

TEST_CASE("warp gradients: sampled values and computed depth w.r.t. depth, pose and the map", "[warp][gradcheck]") {
  for (Sampling sampling : {Sampling::official, Sampling::exact})
    for (RotationParam rot : {RotationParam::euler, RotationParam::axis_angle}) {
      auto d = fixtures::random_inputs(11, 2, 9, 11);
      WarpOptions o;
      o.sampling = sampling;
      o.rotation = rot;
      Tensor4<double>& depth = d.tgt_depth;
      Tensor2<double>& pose = d.pose[0];
      pose(0, 0) = 0.4;  // pushes a band of pixels out of the image
      Tensor4<double> src = d.ref_img[0];
      const Index B = 2, C = 3, H = 9, W = 11, m = B * C * H * W + B * H * W;
      WarpCache<double> c;
      Tensor4<double> out;
      warp_forward(depth, pose, d.K, o, c);
      double invalid = 0;
      for (Index i = 0; i < c.valid.size(); ++i) invalid += 1 - c.valid.data()[i];
      REQUIRE(invalid > 5);  // some pixels leave the image
      auto forward = [&](double* y) {
        warp_forward(depth, pose, d.K, o, c);
        sample_forward(src, c, out);
        std::copy(out.data(), out.data() + out.size(), y);
        std::copy(c.computed_depth.data(), c.computed_depth.data() + c.computed_depth.size(), y + out.size());
      };
      auto vjp_into = [&](const double* w, Tensor4<double>* d_depth, Tensor2<double>* d_pose, Tensor4<double>* d_src) {
        warp_forward(depth, pose, d.K, o, c);
        sample_forward(src, c, out);
        Tensor4<double> d_out(B, C, H, W);
        std::copy(w, w + d_out.size(), d_out.data());
        Tensor3<double> d_Z(B, H, W), d_ix(B, H, W), d_iy(B, H, W);
        std::copy(w + d_out.size(), w + m, d_Z.data());
        d_ix.setZero();
        d_iy.setZero();
        sample_backward(src, c, d_out, d_src, &d_ix, &d_iy);
        warp_backward(depth, c, &d_ix, &d_iy, &d_Z, d_depth, d_pose);
      };
      const std::string tag = std::string(sampling == Sampling::official ? "official" : "exact") +
                              (rot == RotationParam::euler ? "/euler" : "/axis-angle");
      auto rd = check_vjp("warp d/d depth " + tag, depth.data(), depth.size(), m, forward,
                          [&](const double* w, double* g) {
                            Tensor4<double> gd(B, 1, H, W);
                            gd.setZero();
                            vjp_into(w, &gd, nullptr, nullptr);
                            for (Index i = 0; i < gd.size(); ++i) g[i] += gd.data()[i];
                          });
      INFO(rd.str());
      CHECK(rd.ok);
      auto rp = check_vjp("warp d/d pose " + tag, pose.data(), pose.size(), m, forward,
                          [&](const double* w, double* g) {
                            Tensor2<double> gp(B, 6);
                            gp.setZero();
                            vjp_into(w, nullptr, &gp, nullptr);
                            for (Index i = 0; i < gp.size(); ++i) g[i] += gp.data()[i];
                          });
      INFO(rp.str());
      CHECK(rp.ok);
      auto rs = check_vjp("warp d/d sampled map " + tag, src.data(), src.size(), m, forward,
                          [&](const double* w, double* g) {
                            Tensor4<double> gs(B, C, H, W);
                            gs.setZero();
                            vjp_into(w, nullptr, nullptr, &gs);
                            for (Index i = 0; i < gs.size(); ++i) g[i] += gs.data()[i];
                          });
      INFO(rs.str());
      CHECK(rs.ok);
    }
}

TEST_CASE("warp rejects bad shapes with the tensor's name", "[warp][errors]") {
  WarpSetup s = warp_setup(8.0, 0.0);
  Tensor2<double> bad_pose(1, 5);
  WarpCache<double> c;
  CHECK_THROWS_WITH(warp_forward(s.depth, bad_pose, s.K, WarpOptions{}, c), Catch::Contains("pose") && Catch::Contains("[1,6]"));
  Tensor3<double> bad_K(2, 3, 3);
  CHECK_THROWS_WITH(warp_forward(s.depth, s.pose, bad_K, WarpOptions{}, c), Catch::Contains("intrinsics"));
}
