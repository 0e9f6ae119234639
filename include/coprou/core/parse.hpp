// Strict number parsing for options and configs (the whole text must be the number), and lists
// of names split on a separator.
#pragma once

#include <cmath>
#include <string>
#include <vector>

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

/// "a,b,c" → {a, b, c} for separator ','; an empty item ("a,,b", a trailing separator, "") is an
/// error naming `what`.
inline std::vector<std::string> split_items(const std::string& s, char separator, const std::string& what) {
  std::vector<std::string> out;
  size_t start = 0;
  while (true) {
    const size_t at = s.find(separator, start);
    const std::string item = s.substr(start, at == std::string::npos ? std::string::npos : at - start);
    if (item.empty()) fail(what, ": empty name in the list '", s, "'");
    out.push_back(item);
    if (at == std::string::npos) break;
    start = at + 1;
  }
  return out;
}

}  // namespace coprou
