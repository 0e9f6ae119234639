// The benchmarks' option parser: `--key value` pairs from argv[first] on, each key from a fixed
// list (anything else is a one-line error naming the program).
#pragma once

#include <algorithm>
#include <map>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"

namespace bench {

inline std::map<std::string, std::string> parse_options(int argc, char** argv, int first, const std::vector<std::string>& keys,
                                                        const std::string& program) {
  std::map<std::string, std::string> out;
  for (int i = first; i < argc; ++i) {
    const std::string a = argv[i];
    if (a.rfind("--", 0) != 0 || std::find(keys.begin(), keys.end(), a.substr(2)) == keys.end())
      coprou::fail(program, ": unknown argument '", a, "'");
    if (i + 1 >= argc) coprou::fail(program, ": option ", a, " needs a value");
    out[a.substr(2)] = argv[++i];
  }
  return out;
}

}  // namespace bench
