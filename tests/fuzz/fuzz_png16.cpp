// 16-bit greyscale PNG (the depth labels) through decode_png16, the code behind read_png16.
#include "coprou/io/png16.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  accept_rejection([&] {
    const coprou::Image16 img = coprou::decode_png16(data, size, kInputName);
    require(img.pixels.size() == size_t(img.width) * img.height, "pixels match the size");
  });
  return 0;
}
