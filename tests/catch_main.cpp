// The one Catch2 main of every test executable. It also removes the scratch folders the tests
// made under the build tree: they are named with the process id (tests/cli_run.hpp's
// `TAG.PID/...` and the test files' own `NAME.PID`), one per ctest process, and some hold
// gigabytes (test_train_vit's backbone weights), so repeated runs filled the disk. They go when
// the process ends without a failure (a skip, exit status 77, included); after a failure they
// stay for a look.
#define CATCH_CONFIG_RUNNER
#include <catch2/catch.hpp>

#include <cstdlib>
#include <filesystem>
#include <string>
#include <system_error>

#include <unistd.h>

namespace {

bool g_failed = false;

void remove_scratch() {
  if (g_failed) return;
  namespace fs = std::filesystem;
  const std::string suffix = "." + std::to_string(::getpid());
  std::error_code ec;
  for (fs::directory_iterator it(COPROU_BINARY_DIR, ec), end; !ec && it != end; it.increment(ec)) {
    const std::string name = it->path().filename().string();
    if (name.size() > suffix.size() && name.compare(name.size() - suffix.size(), suffix.size(), suffix) == 0) {
      std::error_code rm;
      fs::remove_all(it->path(), rm);
    }
  }
}

}  // namespace

int main(int argc, char** argv) {
  std::atexit(remove_scratch);
  const int failures = Catch::Session().run(argc, argv);
  g_failed = failures != 0;
  return failures;
}
