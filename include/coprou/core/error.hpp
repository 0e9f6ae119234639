// coprou::Error — the one exception type of the library. Its message is one line that names
// the file, key, line or tensor at fault; the tool prints it as `coprou: error: <message>`.
#pragma once

#include <sstream>
#include <stdexcept>
#include <string>
#include <utility>

namespace coprou {

class Error : public std::runtime_error {
 public:
  explicit Error(const std::string& message) : std::runtime_error(message) {}
};

namespace detail {
inline void append_all(std::ostringstream&) {}
template <typename First, typename... Rest>
void append_all(std::ostringstream& os, First&& first, Rest&&... rest) {
  os << std::forward<First>(first);
  append_all(os, std::forward<Rest>(rest)...);
}
}  // namespace detail

/// Builds a message from its parts (`fail("tgt_depth: expected ", 4, " dims")`) and throws.
template <typename... Parts>
[[noreturn]] void fail(Parts&&... parts) {
  std::ostringstream os;
  detail::append_all(os, std::forward<Parts>(parts)...);
  throw Error(os.str());
}

/// Throws coprou::Error with the concatenated parts unless `condition` holds.
template <typename... Parts>
void check(bool condition, Parts&&... parts) {
  if (!condition) fail(std::forward<Parts>(parts)...);
}

}  // namespace coprou
