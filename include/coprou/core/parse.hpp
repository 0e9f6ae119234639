// Strict number parsing for options and configs: the whole text must be the number.
#pragma once

#include <cmath>
#include <string>

#include "coprou/core/error.hpp"

namespace coprou {

/// Parses `text` as a finite double; on failure throws "<what>: expected a number, got '<text>'".
inline double parse_number(const std::string& text, const std::string& what) {
  size_t used = 0;
  double v = 0;
  try {
    v = std::stod(text, &used);
  } catch (...) {
    used = 0;
  }
  if (used == 0 || used != text.size() || !std::isfinite(v)) fail(what, ": expected a number, got '", text, "'");
  return v;
}

/// Parses `text` as an integer; on failure throws "<what>: expected an integer, got '<text>'".
inline long long parse_integer(const std::string& text, const std::string& what) {
  size_t used = 0;
  long long v = 0;
  try {
    v = std::stoll(text, &used);
  } catch (...) {
    used = 0;
  }
  if (used == 0 || used != text.size()) fail(what, ": expected an integer, got '", text, "'");
  return v;
}

}  // namespace coprou
