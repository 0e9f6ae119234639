// safetensors: write → read round trips (F32, F64, I64, scalars), F16/BF16 widening, the
// reference PoseNet file, and one clear error for each kind of malformed file.
#include <catch2/catch.hpp>

#include <cmath>
#include <cstdint>
#include <fstream>
#include <sstream>
#include <string>
#include <vector>

#include "coprou/io/safetensors.hpp"
#include "skip.hpp"

using namespace coprou;

namespace {
std::string tmp_path(const std::string& name) { return std::string(COPROU_BINARY_DIR) + "/" + name; }
std::string file_with_header(const std::string& json, const std::string& data, uint64_t declared = 0) {
  std::string out(8, '\0');
  const uint64_t n = declared ? declared : json.size();
  for (int i = 0; i < 8; ++i) out[i] = static_cast<char>((n >> (8 * i)) & 0xff);
  return out + json + data;
}
void write_bytes(const std::string& path, const std::string& bytes) {
  std::ofstream(path, std::ios::binary) << bytes;
}
std::string read_error(const std::string& name, const std::string& bytes) {
  const std::string path = tmp_path(name);
  write_bytes(path, bytes);
  try {
    read_safetensors(path);
  } catch (const Error& e) {
    const std::string msg = e.what();
    CHECK(msg.find('\n') == std::string::npos);
    CHECK(msg.find(name) != std::string::npos);  // names the file
    return msg;
  }
  FAIL("no error for " << name);
  return "";
}
}  // namespace

TEST_CASE("safetensors round trip is identical", "[safetensors]") {
  std::vector<StTensorOut> t(4);
  t[0].name = "a.weight";
  t[0].dtype = StDtype::F32;
  t[0].shape = {2, 3};
  t[0].values = {0.5, -1.25, 3.0, 1e-3, 7.0, -0.0};
  t[1].name = "b.num_batches_tracked";
  t[1].dtype = StDtype::I64;
  t[1].shape = {};
  t[1].ints = {123456789012345};
  t[2].name = "c.double";
  t[2].dtype = StDtype::F64;
  t[2].shape = {3};
  t[2].values = {M_PI, -1e-300, 1e300};
  t[3].name = "d.empty";
  t[3].dtype = StDtype::F32;
  t[3].shape = {0, 4};
  const std::string path = tmp_path("roundtrip.safetensors");
  write_safetensors(path, t, {{"format", "pt"}});
  const auto f = read_safetensors(path);
  REQUIRE(f.tensors.size() == 4);
  CHECK(f.tensors[0].name == "a.weight");  // header order kept
  CHECK(f.metadata.at("format") == "pt");
  std::vector<double> a(6), c(3);
  f.copy_values(f.get("a.weight"), a.data());
  for (int i = 0; i < 6; ++i) CHECK(a[i] == static_cast<double>(static_cast<float>(t[0].values[i])));
  f.copy_values(f.get("c.double"), c.data());
  CHECK(c == t[2].values);
  CHECK(f.int_values(f.get("b.num_batches_tracked")) == t[1].ints);
  CHECK(f.get("b.num_batches_tracked").shape.empty());
  CHECK(f.get("d.empty").numel() == 0);
  // Writing what was read gives the same bytes.
  std::vector<StTensorOut> again;
  for (const auto& info : f.tensors) {
    StTensorOut o;
    o.name = info.name;
    o.dtype = info.dtype;
    o.shape = info.shape;
    if (info.dtype == StDtype::I64) o.ints = f.int_values(info);
    else {
      o.values.resize(static_cast<size_t>(info.numel()));
      f.copy_values(info, o.values.data());
    }
    again.push_back(o);
  }
  write_safetensors(tmp_path("roundtrip2.safetensors"), again, {{"format", "pt"}});
  std::ifstream x(path, std::ios::binary), y(tmp_path("roundtrip2.safetensors"), std::ios::binary);
  std::stringstream sx, sy;
  sx << x.rdbuf();
  sy << y.rdbuf();
  CHECK(sx.str() == sy.str());
  // 8-byte aligned header; the 8-byte dtypes sit first in the data.
  const std::string bytes = sx.str();
  uint64_t n = 0;
  for (int i = 0; i < 8; ++i) n |= uint64_t(static_cast<unsigned char>(bytes[i])) << (8 * i);
  CHECK(n % 8 == 0);
  CHECK(f.get("b.num_batches_tracked").begin == 8 + n);
}

TEST_CASE("safetensors F16 and BF16 are widened exactly", "[safetensors]") {
  // F16: 1.0 = 0x3c00, -2.5 = 0xc100, 2^-24 (smallest subnormal) = 0x0001, 65504 = 0x7bff.
  // BF16: 1.0 = 0x3f80, -3.0 = 0xc040.
  const std::string json =
      R"({"h":{"dtype":"F16","shape":[4],"data_offsets":[0,8]},"b":{"dtype":"BF16","shape":[2],"data_offsets":[8,12]}})";
  const unsigned char raw[] = {0x00, 0x3c, 0x00, 0xc1, 0x01, 0x00, 0xff, 0x7b, 0x80, 0x3f, 0x40, 0xc0};
  write_bytes(tmp_path("half.safetensors"), file_with_header(json, std::string(reinterpret_cast<const char*>(raw), 12)));
  const auto f = read_safetensors(tmp_path("half.safetensors"));
  std::vector<float> h(4), b(2);
  f.copy_values(f.get("h"), h.data());
  f.copy_values(f.get("b"), b.data());
  CHECK(h[0] == 1.0f);
  CHECK(h[1] == -2.5f);
  CHECK(h[2] == std::ldexp(1.0f, -24));
  CHECK(h[3] == 65504.0f);
  CHECK(b[0] == 1.0f);
  CHECK(b[1] == -3.0f);
}

TEST_CASE("safetensors reads the reference PoseNet file", "[safetensors][parity]") {
  const std::string dir = std::string(COPROU_SHARED_DIR) + "/parity/posenet-s3";
  fixtures_skip::require(dir + "/posenet.safetensors");
  const auto f = read_safetensors(dir + "/posenet.safetensors");
  CHECK(f.tensors.size() == 130);
  std::ifstream names(dir + "/names.txt");
  std::string line;
  std::getline(names, line);  // comment
  size_t i = 0;
  int64_t floats = 0;
  while (std::getline(names, line)) {
    std::istringstream ls(line);
    std::string name, dtype, shape;
    ls >> name >> dtype >> shape;
    REQUIRE(i < f.tensors.size());
    CHECK(f.tensors[i].name == name);  // state_dict order
    CHECK(st_dtype_name(f.tensors[i].dtype) == dtype);
    CHECK(SafeTensorsFile::shape_str(f.tensors[i].shape) == shape);
    if (f.tensors[i].dtype == StDtype::F32) floats += f.tensors[i].numel();
    ++i;
  }
  CHECK(i == 130);
  CHECK(floats == 13021550);
}

TEST_CASE("safetensors rejects malformed files with one line naming file and tensor", "[safetensors]") {
  const std::string ok_entry = R"("t":{"dtype":"F32","shape":[2],"data_offsets":[0,8]})";
  const std::string data8(8, '\0');
  CHECK_THAT(read_error("short.safetensors", "abc"), Catch::Contains("no header length"));
  CHECK_THAT(read_error("huge.safetensors", file_with_header("{}", "", 200000000ull)), Catch::Contains("exceeds 100 MB"));
  CHECK_THAT(read_error("past.safetensors", file_with_header("{}", "", 1000)), Catch::Contains("past the end"));
  CHECK_THAT(read_error("badjson.safetensors", file_with_header("{\"t\": [", data8)), Catch::Contains("not valid JSON"));
  CHECK_THAT(read_error("array.safetensors", file_with_header("[1,2]", data8)), Catch::Contains("not a JSON object"));
  CHECK_THAT(read_error("nofields.safetensors", file_with_header(R"({"t":{"dtype":"F32"}})", data8)),
             Catch::Contains("'t'") && Catch::Contains("dtype, shape and data_offsets"));
  CHECK_THAT(read_error("dtype.safetensors",
                        file_with_header(R"({"t":{"dtype":"U8","shape":[8],"data_offsets":[0,8]}})", data8)),
             Catch::Contains("'t'") && Catch::Contains("unsupported dtype 'U8'"));
  CHECK_THAT(read_error("negshape.safetensors",
                        file_with_header(R"({"t":{"dtype":"F32","shape":[-2],"data_offsets":[0,8]}})", data8)),
             Catch::Contains("non-negative"));
  CHECK_THAT(read_error("outside.safetensors",
                        file_with_header(R"({"t":{"dtype":"F32","shape":[4],"data_offsets":[0,16]}})", data8)),
             Catch::Contains("'t'") && Catch::Contains("outside the data"));
  CHECK_THAT(read_error("reversed.safetensors",
                        file_with_header(R"({"t":{"dtype":"F32","shape":[0],"data_offsets":[8,0]}})", data8)),
             Catch::Contains("outside the data"));
  CHECK_THAT(read_error("mismatch.safetensors",
                        file_with_header(R"({"t":{"dtype":"F64","shape":[2],"data_offsets":[0,8]}})", data8)),
             Catch::Contains("'t'") && Catch::Contains("needs 16"));
  CHECK_THAT(read_error("overlap.safetensors",
                        file_with_header("{" + ok_entry + R"(,"u":{"dtype":"F32","shape":[1],"data_offsets":[4,8]}})",
                                         data8)),
             Catch::Contains("overlap") && Catch::Contains("'u'"));
  CHECK_THAT(read_error("meta.safetensors", file_with_header(R"({"__metadata__":{"k":1}})", "")),
             Catch::Contains("__metadata__"));
  CHECK_THAT(read_error("missing.safetensors", ""), Catch::Contains("no header length"));
  // 2^61 float64s are 2^64 bytes, which wraps round to the 0 bytes data_offsets [0,0] give.
  CHECK_THAT(read_error("wrap.safetensors",
                        file_with_header(R"({"t":{"dtype":"F64","shape":[2305843009213693952],"data_offsets":[0,0]}})", "")),
             Catch::Contains("'t': shape is too large"));
  CHECK_THROWS_WITH(read_safetensors(tmp_path("does-not-exist.safetensors")), Catch::Contains("cannot open"));

  // A good file for comparison, and type errors when reading values.
  write_bytes(tmp_path("good.safetensors"), file_with_header("{" + ok_entry + "}", data8));
  const auto f = read_safetensors(tmp_path("good.safetensors"));
  CHECK_THROWS_WITH(f.get("nope"), Catch::Contains("'nope' is missing"));
  CHECK_THROWS_WITH(f.int_values(f.get("t")), Catch::Contains("'t' is F32, expected I64"));
}
