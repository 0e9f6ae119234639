// The `coprou` tool's command line: usage on the right stream, options given twice, repeatable
// --set, the generated key list of `coprou loss --help`, and docs/cli.md against every --help.
#include <catch2/catch.hpp>

#include <regex>
#include <set>
#include <sstream>
#include <string>

#include "cli_run.hpp"
#include "coprou/loss/config.hpp"

namespace {

std::set<std::string> flags_in(const std::string& text) {
  std::set<std::string> out;
  const std::regex flag("--[a-z][a-z0-9-]*");
  for (auto it = std::sregex_iterator(text.begin(), text.end(), flag); it != std::sregex_iterator(); ++it)
    out.insert(it->str());
  return out;
}

// The commands of the usage list ("  name   summary" lines after "commands:").
std::set<std::string> commands_in(const std::string& usage) {
  std::set<std::string> out;
  std::istringstream in(usage.substr(usage.find("commands:")));
  std::string line;
  std::getline(in, line);
  while (std::getline(in, line)) {
    std::istringstream words(line);
    std::string name;
    if (words >> name) out.insert(name);
  }
  return out;
}

}  // namespace

TEST_CASE("coprou: usage on stdout when asked, on stderr with exit 1 when bare", "[cli]") {
  const std::string dir = cli_test::scratch("test_cli", "usage");
  const auto asked = cli_test::run("--help", dir);
  CHECK(asked.status == 0);
  CHECK(asked.out.find("commands:") != std::string::npos);
  CHECK(asked.err.empty());
  const auto bare = cli_test::run("", dir);
  CHECK(bare.status == 1);
  CHECK(bare.out.empty());
  CHECK(bare.err == asked.out);
  const auto unknown = cli_test::run("frobnicate", dir);
  CHECK(unknown.status == 1);
  CHECK(unknown.err == "coprou: error: unknown command 'frobnicate' (see coprou --help)\n");
}

TEST_CASE("coprou: an option given twice is one line, --set repeats and each applies", "[cli][errors]") {
  const std::string dir = cli_test::scratch("test_cli", "twice");
  const auto twice = cli_test::run("vo --weights a --weights b --sequence s --out o", dir);
  CHECK(twice.status == 1);
  CHECK(twice.err == "coprou: error: vo: option --weights is given twice\n");
  const auto flag = cli_test::run("loss --terms --terms --preset sc-depth --inputs x", dir);
  CHECK(flag.err == "coprou: error: loss: option --terms is given twice\n");
  // both --set values are applied, in order: whichever of the two is bad is reported
  for (const std::string args : {"--set bogus=1 --set sampling=exact", "--set sampling=exact --set bogus=1"}) {
    const auto r = cli_test::run("loss --preset coprou-official --inputs '" + dir + "' " + args, dir);
    INFO(args);
    CHECK(r.status == 1);
    CHECK(r.err == "coprou: error: unknown loss option 'bogus'\n");
  }
}

TEST_CASE("coprou loss --help lists every loss option the configuration accepts", "[cli]") {
  const std::string dir = cli_test::scratch("test_cli", "keys");
  const auto r = cli_test::run("loss --help", dir);
  REQUIRE(r.status == 0);
  const std::string keys = r.out.substr(r.out.find("keys:"));
  std::set<std::string> listed;
  std::istringstream words(keys.substr(5));
  std::string w;
  while (words >> w) listed.insert(w);
  for (const auto& k : coprou::LossConfig::option_names()) {
    INFO(k);
    CHECK(listed.count(k) == 1);
    coprou::LossConfig cfg;
    CHECK_THROWS_WITH(cfg.set(k, "?"), !Catch::Matchers::Contains("unknown loss option"));  // a real key
  }
  CHECK(listed.count("scales") == 1);
}

TEST_CASE("docs/cli.md names every command and every flag of each --help", "[cli][docs]") {
  const std::string dir = cli_test::scratch("test_cli", "docs");
  const std::string doc = cli_test::slurp(std::string(COPROU_SOURCE_DIR) + "/docs/cli.md");
  REQUIRE(!doc.empty());
  const auto usage = cli_test::run("--help", dir);
  const std::set<std::string> commands = commands_in(usage.out);
  CHECK(commands.size() >= 8);
  for (const auto& c : commands) {
    INFO("command " << c);
    const size_t at = doc.find("## `coprou " + c + "`");
    REQUIRE(at != std::string::npos);
    const size_t end = doc.find("\n## ", at + 1);
    const std::string section = doc.substr(at, end == std::string::npos ? std::string::npos : end - at);
    const auto help = cli_test::run(c + " --help", dir);
    REQUIRE(help.status == 0);
    for (const auto& f : flags_in(help.out)) {
      if (f == "--help") continue;
      INFO("flag " << f);
      CHECK(std::regex_search(section, std::regex(f + "(?![a-z0-9-])")));
    }
  }
}
