#pragma once
// The validating reader of JSON-with-comments input files (private to host/; the scenario's schema
// is in scenario.cpp, docs/scenario.md): parsing with line/column syntax errors and rejected
// duplicate keys, and Reader/Section/Range, which check types, ranges and unknown keys (with a
// "did you mean" suggestion). Every error is an InputError naming "<file>:<JSON pointer>".
#include <cstddef>
#include <filesystem>
#include <initializer_list>
#include <limits>
#include <nlohmann/json.hpp>
#include <string>
#include <string_view>
#include <utility>

#include "isoneedle/core/types.hpp"

namespace isoneedle::host::json_input {

using Json = nlohmann::json;

// JSON pointers (RFC 6901) name every field in error messages.

/// `path` + "/" + `key`, with '~' and '/' of the key escaped.
std::string child(const std::string& path, std::string_view key);
/// `path` + "/" + `index`.
std::string child(const std::string& path, std::size_t index);

/// Levenshtein distance, for "did you mean" suggestions on unknown fields.
std::size_t edit_distance(std::string_view a, std::string_view b);

/// `v` for messages, as fmt writes it (the shortest text that reads back as `v`: "0.5", "1e-06").
std::string number_text(double v);

/// "a string", "an array", … for "got …" in messages.
std::string describe(const Json& j);

/// An open/closed numeric interval with its description for messages ("> 0", "in (-1, 0.5)").
struct Range {
  double lo = -std::numeric_limits<double>::infinity();
  double hi = std::numeric_limits<double>::infinity();
  bool lo_open = true;
  bool hi_open = true;

  static Range any() { return {}; }
  static Range greater(double v) { return {v, std::numeric_limits<double>::infinity(), true, true}; }
  static Range at_least(double v) { return {v, std::numeric_limits<double>::infinity(), false, true}; }
  static Range open(double a, double b) { return {a, b, true, true}; }
  static Range closed(double a, double b) { return {a, b, false, false}; }

  bool contains(double v) const {
    const bool lo_ok = lo_open ? v > lo : v >= lo;
    const bool hi_ok = hi_open ? v < hi : v <= hi;
    return lo_ok && hi_ok;
  }
  std::string text() const;
};

/// Reads one input document; every error names "<file>:<json pointer>".
class Reader {
public:
  /// `name`: the document's name in messages (the file name); `base_dir`: the folder relative
  /// paths in it resolve against.
  Reader(std::string name, std::filesystem::path base_dir) : m_name(std::move(name)), m_base_dir(std::move(base_dir)) {}

  [[noreturn]] void fail(const std::string& path, const std::string& message) const;
  std::string where(const std::string& path) const { return m_name + ":" + (path.empty() ? std::string("/") : path); }
  const std::filesystem::path& base_dir() const { return m_base_dir; }

  void expect_object(const Json& j, const std::string& path) const;

  /// Rejects any member of `j` not in `allowed`, suggesting the closest allowed name.
  void allow_only(const Json& j, const std::string& path, std::initializer_list<std::string_view> allowed) const;

  /// A finite number in `range`; `unit` (e.g. "m") is named in the message.
  double number(const Json& j, const std::string& path, const Range& range = Range::any(),
                std::string_view unit = {}) const;
  /// An integer in [min, max]; a float is accepted when it is integral.
  long long integer(const Json& j, const std::string& path, long long min, long long max) const;
  std::string string(const Json& j, const std::string& path, bool non_empty = true) const;
  bool boolean(const Json& j, const std::string& path) const;
  /// An array of 3 finite numbers.
  Vec3 vec3(const Json& j, const std::string& path, std::string_view unit = {}) const;

private:
  std::string m_name;
  std::filesystem::path m_base_dir;
};

/// A JSON object under validation: its reader, its value and its JSON pointer. Construction
/// checks that `j` is an object with no member outside `allowed`.
class Section {
public:
  Section(const Reader& reader, const Json& j, std::string path, std::initializer_list<std::string_view> allowed);

  const Reader& reader() const { return m_reader; }
  const std::string& path() const { return m_path; }
  std::string path(std::string_view key) const { return child(m_path, key); }
  bool has(std::string_view key) const { return m_json.contains(key); }
  const Json& at(std::string_view key) const { return m_json.at(key); }

  /// The member `key`, or an error naming it as missing.
  const Json& required(std::string_view key, std::string_view expected) const;

  /// Optional number: `out` keeps its default when the member is absent.
  void number(std::string_view key, double& out, const Range& range = Range::any(), std::string_view unit = {}) const {
    if (has(key)) out = m_reader.number(at(key), path(key), range, unit);
  }
  void integer(std::string_view key, int& out, int min, int max = std::numeric_limits<int>::max()) const {
    if (has(key)) out = static_cast<int>(m_reader.integer(at(key), path(key), min, max));
  }
  void vec3(std::string_view key, Vec3& out, std::string_view unit = {}) const {
    if (has(key)) out = m_reader.vec3(at(key), path(key), unit);
  }
  void boolean(std::string_view key, bool& out) const {
    if (has(key)) out = m_reader.boolean(at(key), path(key));
  }
  void string(std::string_view key, std::string& out, bool non_empty = true) const {
    if (has(key)) out = m_reader.string(at(key), path(key), non_empty);
  }

private:
  const Reader& m_reader;
  const Json& m_json;
  std::string m_path;
};

/// Parses `text` (JSON with // and /* */ comments). Throws InputError: "<name>:<line>:<column>"
/// for a syntax error, "<name>:<json pointer>" (through `reader`) for a duplicate key, which
/// nlohmann would silently collapse to the last one, and "<name>:<line>:<column>" of the token
/// for a number out of the range of a double.
Json parse_json(const Reader& reader, const std::string& text, const std::string& name);

}  // namespace isoneedle::host::json_input
