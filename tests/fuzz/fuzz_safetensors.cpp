// safetensors through SafeTensorsFile::from_bytes, the code behind read_safetensors; every tensor
// of an accepted file is then read out, as a weight loader would.
#include "coprou/io/safetensors.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  accept_rejection([&] {
    const coprou::SafeTensorsFile f = coprou::SafeTensorsFile::from_bytes(as_bytes(data, size), kInputName);
    for (const coprou::StTensorInfo& t : f.tensors) {
      require(t.begin <= t.end && t.end <= size, "a tensor lies inside the file");
      if (t.dtype == coprou::StDtype::I64) {
        require(static_cast<int64_t>(f.int_values(t).size()) == t.numel(), "I64 values match the shape");
      } else {
        std::vector<double> v(static_cast<size_t>(t.numel()));
        f.copy_values(t, v.data());
      }
      require(f.find(t.name) != nullptr, "every tensor can be found by its name");
    }
  });
  return 0;
}
