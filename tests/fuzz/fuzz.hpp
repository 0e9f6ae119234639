// What every libFuzzer harness of tests/fuzz/ shares: an input that a parser refuses with a
// coprou::Error is a clean rejection; anything else escaping the parser (another exception type, a
// crash, a sanitizer report, a hang) is a finding, which libFuzzer reports and keeps.
#pragma once

#include <cstddef>
#include <cstdint>
#include <cstdio>
#include <cstdlib>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"

namespace coprou_fuzz {

/// The name the parsers give the input in their messages.
inline const std::string kInputName = "fuzz-input";

inline std::string as_text(const uint8_t* data, size_t size) { return std::string(reinterpret_cast<const char*>(data), size); }
inline std::vector<char> as_bytes(const uint8_t* data, size_t size) {
  return std::vector<char>(reinterpret_cast<const char*>(data), reinterpret_cast<const char*>(data) + size);
}

/// Runs `parse`; a coprou::Error is the parser's answer to a bad input, so it is swallowed.
template <typename Fn>
void accept_rejection(Fn&& parse) {
  try {
    parse();
  } catch (const coprou::Error&) {
  }
}

/// A property that must hold for every input the parser accepted; a broken one aborts (a finding).
inline void require(bool condition, const char* what) {
  if (!condition) {
    std::fprintf(stderr, "fuzz: property violated: %s\n", what);
    std::abort();
  }
}

}  // namespace coprou_fuzz
