// Runs the built `coprou` tool from a test: exit status, stdout and stderr.
#pragma once

#include <cstdlib>
#include <fstream>
#include <iterator>
#include <string>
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

}  // namespace cli_test
