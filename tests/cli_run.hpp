// Runs the built `coprou` tool from a test: exit status, stdout and stderr.
#pragma once

#include <cstdlib>
#include <fstream>
#include <iterator>
#include <sstream>
#include <string>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>
#include <sys/wait.h>
#include <unistd.h>

namespace cli_test {

struct Run {
  int status;
  std::string out, err;
};

/// A fresh scratch folder under the build tree, unique to this process and `name`.
inline std::string scratch(const std::string& tag, const std::string& name) {
  const std::string dir =
      std::string(COPROU_BINARY_DIR) + "/" + tag + "." + std::to_string(getpid()) + "/" + name;
  std::system(("rm -rf '" + dir + "' && mkdir -p '" + dir + "'").c_str());
  return dir;
}

inline std::string slurp(const std::string& path) {
  std::ifstream in(path, std::ios::binary);
  return std::string((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
}

/// `coprou ARGS` with stdout and stderr captured in `dir`.
inline Run run(const std::string& args, const std::string& dir) {
  const std::string cmd = std::string(COPROU_BINARY_DIR) + "/bin/coprou " + args + " >'" + dir + "/stdout' 2>'" + dir +
                          "/stderr'";
  const int rc = std::system(cmd.c_str());
  return Run{WEXITSTATUS(rc), slurp(dir + "/stdout"), slurp(dir + "/stderr")};
}

inline int count_lines(const std::string& s) {
  int n = 0;
  for (char c : s) n += c == '\n';
  return n;
}

/// The `loss.total` of every logged step of a `coprou train` log.jsonl (skipped steps left out).
inline std::vector<double> logged_totals(const std::string& log_path) {
  std::vector<double> v;
  std::istringstream in(slurp(log_path));
  std::string line;
  while (std::getline(in, line)) {
    const auto j = nlohmann::json::parse(line);
    if (j.contains("loss")) v.push_back(j["loss"]["total"].get<double>());
  }
  return v;
}

/// The mean of the first n and of the last n values.
inline std::pair<double, double> first_last_means(const std::vector<double>& t, size_t n) {
  double first = 0, last = 0;
  for (size_t i = 0; i < n && i < t.size(); ++i) first += t[i] / double(n), last += t[t.size() - 1 - i] / double(n);
  return {first, last};
}

}  // namespace cli_test
