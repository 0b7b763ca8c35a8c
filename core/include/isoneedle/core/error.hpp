#pragma once
/// Typed exceptions for bad input and failed numerics. Every message names where the problem is
/// (file and line or byte offset, element or node index, scenario field path) and what was expected.
#include <stdexcept>
#include <string>

namespace isoneedle {

/// Base of every error the library throws on purpose.
class Error : public std::runtime_error {
public:
  using std::runtime_error::runtime_error;
};

/// Bad user input: a file, a scenario field, a parameter. `where()` is "file:line", "file@byte",
/// "element 12" or a JSON path; `what()` is the full message including it.
class InputError : public Error {
public:
  InputError(std::string where, const std::string& message)
      : Error(where.empty() ? message : where + ": " + message), m_where(std::move(where)) {}
  const std::string& where() const noexcept { return m_where; }

private:
  std::string m_where;
};

/// A numerical failure that cannot be reported as a value (e.g. a matrix that must be SPD is not).
class NumericalError : public Error {
public:
  using Error::Error;
};

}  // namespace isoneedle
