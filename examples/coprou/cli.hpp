// The `coprou` tool's small command-line layer: a registry of subcommands (each in its own
// cmd_*.cpp, registered by a static Command object) and an option parser that rejects unknown
// options with one clear line.
#pragma once

#include <functional>
#include <map>
#include <set>
#include <string>
#include <vector>

#include "coprou/core/error.hpp"
#include "coprou/core/parse.hpp"

namespace coprou {
namespace cli {

/// Parsed `--key value` options and `--flag` switches of one subcommand.
class Args {
 public:
  /// `value_options` take a value, `flag_options` do not; anything else is an error. An option
  /// given twice is an error unless it is `repeatable` (then `all` lists its values in order).
  Args(const std::string& command, const std::vector<std::string>& argv,
       const std::set<std::string>& value_options, const std::set<std::string>& flag_options,
       const std::set<std::string>& repeatable = {})
      : command_(command) {
    for (size_t i = 0; i < argv.size(); ++i) {
      const std::string& a = argv[i];
      if (a == "--help" || a == "-h") {
        help_ = true;
        continue;
      }
      if (a.rfind("--", 0) != 0) fail(command, ": unexpected argument '", a, "'");
      std::string key = a.substr(2), value;
      const size_t eq = key.find('=');
      bool has_inline = false;
      if (eq != std::string::npos) {
        value = key.substr(eq + 1);
        key = key.substr(0, eq);
        has_inline = true;
      }
      if (flag_options.count(key)) {
        if (has_inline) fail(command, ": option --", key, " takes no value");
        if (flags_.count(key)) fail(command, ": option --", key, " is given twice");
        flags_.insert(key);
      } else if (value_options.count(key)) {
        if (!has_inline) {
          if (i + 1 >= argv.size()) fail(command, ": option --", key, " needs a value");
          value = argv[++i];
        }
        if (values_.count(key) && !repeatable.count(key)) fail(command, ": option --", key, " is given twice");
        values_[key] = value;
        all_[key].push_back(value);
      } else {
        fail(command, ": unknown option --", key, " (see coprou ", command, " --help)");
      }
    }
  }
  bool help() const { return help_; }
  bool has(const std::string& key) const { return values_.count(key) > 0 || flags_.count(key) > 0; }
  bool flag(const std::string& key) const { return flags_.count(key) > 0; }
  /// Every value of a repeatable option, in the order given (empty when absent).
  std::vector<std::string> all(const std::string& key) const {
    auto it = all_.find(key);
    return it == all_.end() ? std::vector<std::string>() : it->second;
  }
  std::string get(const std::string& key, const std::string& fallback) const {
    auto it = values_.find(key);
    return it == values_.end() ? fallback : it->second;
  }
  std::string require(const std::string& key) const {
    auto it = values_.find(key);
    if (it == values_.end()) fail(command_, ": missing required option --", key);
    return it->second;
  }
  long long get_int(const std::string& key, long long fallback) const {
    if (!values_.count(key)) return fallback;
    return parse_int(key, values_.at(key));
  }
  double get_double(const std::string& key, double fallback) const {
    if (!values_.count(key)) return fallback;
    return parse_double(key, values_.at(key));
  }
  long long parse_int(const std::string& key, const std::string& s) const {
    return parse_integer(s, command_ + ": --" + key);
  }
  double parse_double(const std::string& key, const std::string& s) const {
    return parse_number(s, command_ + ": --" + key);
  }

 private:
  std::string command_;
  std::map<std::string, std::string> values_;
  std::map<std::string, std::vector<std::string>> all_;
  std::set<std::string> flags_;
  bool help_ = false;
};

/// "a,b,c" → {a, b, c}; an empty item ("a,,b", a trailing comma, "") is an error naming `what`.
inline std::vector<std::string> split_list(const std::string& s, const std::string& what) {
  return split_items(s, ',', what);
}

struct CommandInfo {
  std::string summary;
  std::string help;  ///< full usage text printed by `coprou NAME --help`
  std::function<int(const std::vector<std::string>&)> run;
};

inline std::map<std::string, CommandInfo>& registry() {
  static std::map<std::string, CommandInfo> commands;
  return commands;
}

/// `static coprou::cli::Command reg("loss", "summary", "usage…", run_loss);` in a cmd_*.cpp.
struct Command {
  Command(const std::string& name, const std::string& summary, const std::string& help,
          std::function<int(const std::vector<std::string>&)> run) {
    registry()[name] = CommandInfo{summary, help, std::move(run)};
  }
};

}  // namespace cli
}  // namespace coprou
