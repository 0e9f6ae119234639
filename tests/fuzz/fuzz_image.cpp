// PNG/JPEG through decode_image, the code behind read_image: the signature and header-size checks,
// then stb. Decoded as RGB and as grey (two of stb's conversion paths).
#include "coprou/io/image.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  for (int channels : {3, 1})
    accept_rejection([&] {
      const coprou::Image8 img = coprou::decode_image(data, size, kInputName, channels);
      require(img.width > 0 && img.height > 0 && img.width <= coprou::kMaxImageSide &&
                  img.height <= coprou::kMaxImageSide,
              "a decoded image has a size within the limits");
      require(img.pixels.size() == size_t(img.width) * img.height * channels, "pixels match the size");
    });
  return 0;
}
