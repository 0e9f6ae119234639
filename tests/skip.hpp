// Honest skips: a test that cannot run (its shared data is absent) exits with code 77, which
// ctest reports as skipped (SKIP_RETURN_CODE in tests/CMakeLists.txt), never as passed.
#pragma once

#include <cstdio>
#include <cstdlib>
#include <string>
#include <sys/stat.h>

namespace fixtures_skip {

inline bool exists(const std::string& p) {
  struct stat st;
  return stat(p.c_str(), &st) == 0;
}

[[noreturn]] inline void skip(const std::string& why) {
  std::fprintf(stderr, "skipped: %s\n", why.c_str());
  std::fflush(stderr);
  std::_Exit(77);
}

/// Skips the calling test unless `path` (shared data, a reference file) exists.
inline void require(const std::string& path) {
  if (!exists(path)) skip(path + " not found (set COPROU_SHARED_DIR)");
}

}  // namespace fixtures_skip
