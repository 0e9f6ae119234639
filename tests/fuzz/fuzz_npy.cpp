// .npy through parse_npy, the code behind read_npy.
#include "coprou/io/npy.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  accept_rejection([&] {
    const coprou::NpyArray a = coprou::parse_npy(reinterpret_cast<const char*>(data), size, kInputName);
    require(static_cast<int64_t>(a.values.size()) == a.size(), "values match the shape");
  });
  return 0;
}
