// KITTI times.txt through parse_timestamps, the code behind read_timestamps.
#include <cmath>

#include "coprou/io/pose_file.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  accept_rejection([&] {
    const std::vector<double> t = coprou::parse_timestamps(as_text(data, size), kInputName);
    require(!t.empty(), "a times file has timestamps");
    for (double v : t) require(std::isfinite(v), "timestamps are finite");
  });
  return 0;
}
