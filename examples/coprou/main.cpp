// coprou — one binary, one subcommand per cmd_*.cpp. Errors: one line on stderr, exit 1.
#include <cstdio>
#include <exception>
#include <iostream>
#include <string>
#include <vector>

#include "cli.hpp"

namespace {
void print_usage(std::ostream& os) {
  os << "usage: coprou <command> [options]   (coprou <command> --help for details)\n\ncommands:\n";
  for (const auto& kv : coprou::cli::registry())
    os << "  " << kv.first << std::string(kv.first.size() < 9 ? 9 - kv.first.size() : 1, ' ') << kv.second.summary
       << "\n";
}
}  // namespace

int main(int argc, char** argv) {
  if (argc < 2 || std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h" ||
      std::string(argv[1]) == "help") {
    // asked for: the usage on stdout; a bare `coprou` is an error: the usage on stderr, exit 1
    print_usage(argc < 2 ? std::cerr : std::cout);
    return argc < 2 ? 1 : 0;
  }
  const std::string name = argv[1];
  auto& commands = coprou::cli::registry();
  auto it = commands.find(name);
  if (it == commands.end()) {
    std::cerr << "coprou: error: unknown command '" << name << "' (see coprou --help)\n";
    return 1;
  }
  std::vector<std::string> args(argv + 2, argv + argc);
  for (const auto& a : args)
    if (a == "--help" || a == "-h") {
      std::cout << it->second.help;
      return 0;
    }
  try {
    return it->second.run(args);
  } catch (const coprou::Error& e) {
    std::cerr << "coprou: error: " << e.what() << "\n";
  } catch (const std::bad_alloc&) {
    std::cerr << "coprou: error: out of memory\n";
  } catch (const std::exception& e) {
    std::cerr << "coprou: error: " << e.what() << "\n";
  }
  return 1;
}
