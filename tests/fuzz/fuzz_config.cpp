// The trainer's JSON configuration: parse_config_json and config_from_json, the code behind
// read_config, then the loss it configures. An accepted configuration must read back from its own
// resolved form (config_to_json), as a checkpoint's copy of it is.
#include "coprou/train/config.hpp"
#include "fuzz.hpp"

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, size_t size) {
  using namespace coprou_fuzz;
  namespace train = coprou::train;
  accept_rejection([&] {
    const train::TrainConfig c = train::config_from_json(train::parse_config_json(as_text(data, size), kInputName), kInputName);
    c.loss_config();
    c.warmup_loss_config();
    const nlohmann::ordered_json resolved = train::config_to_json(c);
    try {
      const train::TrainConfig back = train::config_from_json(resolved, "resolved");
      require(train::config_to_json(back) == resolved, "the resolved configuration reads back to itself");
    } catch (const coprou::Error& e) {
      std::fprintf(stderr, "fuzz: the resolved configuration is refused: %s\n", e.what());
      std::abort();
    }
  });
  return 0;
}
