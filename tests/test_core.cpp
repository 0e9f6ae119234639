// core/: .npy round trips and errors, shape checks, the RNG, and the gradient checker itself
// (it must pass a right gradient and fail a wrong or all-zero one).
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdio>
#include <fstream>
#include <string>
#include <vector>

#include "coprou/io/npy.hpp"
#include "coprou/core/rng.hpp"
#include "coprou/core/tensor.hpp"
#include "coprou/testing/gradcheck.hpp"

using namespace coprou;

namespace {
std::string tmp_path(const std::string& name) { return std::string(COPROU_BINARY_DIR) + "/" + name; }
void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}
std::string npy_bytes(const std::string& header_dict, size_t payload_bytes) {
  std::string h = header_dict;
  while ((10 + h.size() + 1) % 64) h += ' ';
  h += '\n';
  std::string out("\x93NUMPY\x01\x00", 8);
  out += char(h.size() & 0xff);
  out += char(h.size() >> 8);
  out += h;
  out.append(payload_bytes, '\0');
  return out;
}
}  // namespace

TEST_CASE("npy round trip float64 and float32", "[npy]") {
  Tensor4<double> t(2, 3, 4, 5);
  for (Index i = 0; i < t.size(); ++i) t.data()[i] = std::sin(0.1 * i) * 1e3;
  write_npy(tmp_path("rt64.npy"), t);
  auto back = read_npy_tensor<double, 4>(tmp_path("rt64.npy"));
  REQUIRE(back.dimension(3) == 5);
  for (Index i = 0; i < t.size(); ++i) REQUIRE(back.data()[i] == t.data()[i]);

  Tensor2<float> f(3, 6);
  for (Index i = 0; i < f.size(); ++i) f.data()[i] = 0.25f * float(i) - 1.0f;
  write_npy(tmp_path("rt32.npy"), f);
  const NpyArray a = read_npy(tmp_path("rt32.npy"));
  REQUIRE(a.was_float32);
  REQUIRE(a.shape == std::vector<int64_t>{3, 6});
  for (Index i = 0; i < f.size(); ++i) REQUIRE(a.values[i] == double(f.data()[i]));
}

TEST_CASE("npy 1-D and scalar shapes are written as numpy does", "[npy]") {
  std::vector<double> v{1, 2, 3};
  write_npy(tmp_path("v.npy"), v.data(), {3});
  REQUIRE(read_npy(tmp_path("v.npy")).shape == std::vector<int64_t>{3});
}

TEST_CASE("npy errors name the file and the problem", "[npy][errors]") {
  const std::string p = tmp_path("bad.npy");
  write_bytes(p, "hello world, not numpy");
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("bad.npy") && Catch::Contains("magic"));
  write_bytes(p, npy_bytes("{'descr': '<i4', 'fortran_order': False, 'shape': (2,), }", 8));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("dtype") && Catch::Contains("<i4"));
  write_bytes(p, npy_bytes("{'descr': '>f8', 'fortran_order': False, 'shape': (2,), }", 16));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains(">f8"));
  write_bytes(p, npy_bytes("{'descr': '<f8', 'fortran_order': True, 'shape': (2, 2), }", 32));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("Fortran"));
  write_bytes(p, npy_bytes("{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }", 40));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("does not match shape"));
  REQUIRE_THROWS_WITH(read_npy(tmp_path("missing.npy")), Catch::Contains("cannot open"));
  // 2^61 float64s are 2^64 bytes: the byte count wraps round to 0, which once matched an empty payload.
  write_bytes(p, npy_bytes("{'descr': '<f8', 'fortran_order': False, 'shape': (2147483648, 1073741824), }", 0));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("bad.npy: .npy shape [2147483648,1073741824] of <f8 is too large"));
  write_bytes(p, npy_bytes("{'descr': '<f4', 'fortran_order': False, 'shape': (4294967296, 4294967296), }", 0));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("is too large to be real"));
  // A dimension past int64 once escaped as std::out_of_range from std::stoll.
  write_bytes(p, npy_bytes("{'descr': '<f8', 'fortran_order': False, 'shape': (99999999999999999999,), }", 0));
  REQUIRE_THROWS_WITH(read_npy(p), Catch::Contains("bad.npy: .npy shape (99999999999999999999,) has a dimension too large"));
  write_bytes(p, npy_bytes("{'descr': '<f8', 'fortran_order': False, 'shape': (0, 99999999999), }", 0));
  CHECK(read_npy(p).values.empty());
  write_bytes(p, npy_bytes("{'descr': '<f8', 'fortran_order': False, 'shape': (2, 3), }", 48));
  REQUIRE_NOTHROW(read_npy(p));
  REQUIRE_THROWS_WITH((read_npy_tensor<double, 4>(p)), Catch::Contains("4-D"));
  REQUIRE_THROWS_WITH((read_npy_tensor<double, 2>(p, {3, 3})), Catch::Contains("expected shape [3,3]"));
}

TEST_CASE("check_shape reports the tensor name and both shapes", "[tensor]") {
  Tensor4<float> t(1, 2, 3, 4);
  REQUIRE_NOTHROW(check_shape<float, 4>(t, {-1, 2, 3, 4}, "x"));
  REQUIRE_THROWS_WITH((check_shape<float, 4>(t, {1, 1, 3, 4}, "tgt_depth")),
                      Catch::Contains("tgt_depth") && Catch::Contains("[1,1,3,4]") && Catch::Contains("[1,2,3,4]"));
}

TEST_CASE("Rng is deterministic and roughly uniform", "[rng]") {
  Rng a(42), b(42), c(43);
  double mean = 0;
  bool differs = false;
  for (int i = 0; i < 10000; ++i) {
    const double x = a.uniform();
    REQUIRE(x == b.uniform());
    differs = differs || x != c.uniform();
    mean += x;
  }
  REQUIRE(differs);
  REQUIRE(std::abs(mean / 10000 - 0.5) < 0.02);
}

TEST_CASE("gradient checker passes right, fails wrong and zero gradients", "[gradcheck]") {
  std::vector<double> x{0.3, -1.2, 2.0, 0.7};
  auto f = [&] { return std::sin(x[0]) * x[1] + x[2] * x[2] * x[3]; };
  std::vector<double> g{std::cos(x[0]) * x[1], std::sin(x[0]), 2 * x[2] * x[3], x[2] * x[2]};
  auto good = testing::check_gradient("f", x.data(), 4, g.data(), f);
  INFO(good.str());
  REQUIRE(good.ok);
  REQUIRE(good.max_error < 1e-7);

  std::vector<double> wrong = g;
  wrong[2] *= 1.01;
  auto bad = testing::check_gradient("f", x.data(), 4, wrong.data(), f);
  REQUIRE_FALSE(bad.ok);
  REQUIRE(bad.worst_index == 2);

  std::vector<double> zero(4, 0.0);
  auto z = testing::check_gradient("f", x.data(), 4, zero.data(), f);
  REQUIRE_FALSE(z.ok);
  REQUIRE(z.all_zero);
  REQUIRE(z.str().find("all zero") != std::string::npos);
}

TEST_CASE("check_vjp uses a random cotangent on vector outputs", "[gradcheck]") {
  std::vector<double> x{0.5, -0.25, 1.5};
  auto forward = [&](double* y) {
    y[0] = x[0] * x[1];
    y[1] = std::exp(x[2]);
  };
  auto vjp = [&](const double* w, double* g) {
    g[0] += w[0] * x[1];
    g[1] += w[0] * x[0];
    g[2] += w[1] * std::exp(x[2]);
  };
  auto r = testing::check_vjp("vec", x.data(), 3, 2, forward, vjp);
  INFO(r.str());
  REQUIRE(r.ok);
  auto wrong_vjp = [&](const double* w, double* g) {
    g[0] += w[0] * x[1];
    g[1] += w[0] * x[0];
    g[2] += w[1];
  };
  REQUIRE_FALSE(testing::check_vjp("vec", x.data(), 3, 2, forward, wrong_vjp).ok);
}
