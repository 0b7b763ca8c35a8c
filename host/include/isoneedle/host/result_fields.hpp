#pragma once
/// The field lists of the result structs (results.hpp): each struct has one, `static constexpr auto
/// fields()`, a tuple of ResultField {name, unit, member, CSV format, presence}, from which its JSON
/// (to_json / from_json below), its CSV columns (StepRecord, steps.csv) and its Python class
/// (python/bindings.cpp) are all produced. A member of type nlohmann::json is not a key of its
/// own: its keys are written beside the struct's (StudySummary::extra).
#include <array>
#include <cstddef>
#include <limits>
#include <optional>
#include <set>
#include <string>
#include <tuple>
#include <type_traits>
#include <utility>
#include <vector>

#include <nlohmann/json.hpp>

#include "isoneedle/core/error.hpp"

namespace isoneedle::host {

/// Whether a field is written when it holds nothing.
enum class FieldPresence {
  always,    ///< always (an empty std::optional as null)
  when_set,  ///< left out when empty: an empty std::optional, string or vector
};

/// One field of a result struct.
template <class Struct, class Member>
struct ResultField {
  const char* name;         ///< the JSON key, CSV column and Python attribute
  const char* unit;         ///< "s", "mm", "Pa", …; "" for counts, flags and text
  Member Struct::*member;
  const char* format;       ///< fmt format of its CSV cell (steps.csv)
  FieldPresence presence;
};

template <class S, class M>
constexpr ResultField<S, M> field(const char* name, const char* unit, M S::*member, const char* format = "{}") {
  return {name, unit, member, format, FieldPresence::always};
}

/// A field left out of the JSON (and the Python dict) when empty.
template <class S, class M>
constexpr ResultField<S, M> field_when_set(const char* name, const char* unit, M S::*member) {
  return {name, unit, member, "{}", FieldPresence::when_set};
}

/// A struct with a field list.
template <class T>
concept Result = requires { T::fields(); };

/// Calls f(field) for every field of T, in the order of its list.
template <Result T, class F>
constexpr void for_each_field(F&& f) {
  std::apply([&](const auto&... each) { (f(each), ...); }, T::fields());
}

namespace detail {

template <class T> struct is_optional : std::false_type {};
template <class T> struct is_optional<std::optional<T>> : std::true_type {};
template <class T> struct is_vector : std::false_type {};
template <class T> struct is_vector<std::vector<T>> : std::true_type {};
template <class T> struct is_array : std::false_type {};
template <class T, std::size_t N> struct is_array<std::array<T, N>> : std::true_type {};

/// The free keys of a struct (a member of this type) rather than one key.
template <class V>
inline constexpr bool is_merged = std::is_same_v<V, nlohmann::json>;

/// Whether a FieldPresence::when_set field holding `v` is left out.
template <class V>
bool is_unset(const V& v) {
  if constexpr (is_optional<V>::value) return !v.has_value();
  else if constexpr (requires { v.empty(); }) return v.empty();
  else return false;
}

template <class V>
nlohmann::json json_value(const V& v);

template <class V>
void read_json_value(const nlohmann::json& j, V& v, const std::string& key);

}  // namespace detail

template <Result T>
void to_json(nlohmann::json& j, const T& value) {
  j = nlohmann::json::object();
  for_each_field<T>([&](const auto& f) {
    const auto& v = value.*(f.member);
    using V = std::remove_cvref_t<decltype(v)>;
    if constexpr (detail::is_merged<V>) {
      if (v.is_object())
        for (const auto& [key, x] : v.items()) j[key] = x;
    } else if (f.presence == FieldPresence::always || !detail::is_unset(v)) {
      j[f.name] = detail::json_value(v);
    }
  });
}

/// Reads what to_json wrote into `value` (default-made: a left-out field keeps its default): a key
/// missing for an `always` field, or a value of another type, is an InputError naming the key; keys
/// that are no field's go to a merged member (else ignored).
template <Result T>
void from_json(const nlohmann::json& j, T& value) {
  if (!j.is_object()) throw InputError("result JSON", std::string("expected an object, got ") + j.type_name());
  std::set<std::string> own;
  for_each_field<T>([&](const auto& f) {
    auto& v = value.*(f.member);
    using V = std::remove_cvref_t<decltype(v)>;
    if constexpr (!detail::is_merged<V>) {
      own.insert(f.name);
      const auto it = j.find(f.name);
      if (it != j.end()) detail::read_json_value(*it, v, f.name);
      else if (f.presence == FieldPresence::always) throw InputError(f.name, "missing key");
    }
  });
  for_each_field<T>([&](const auto& f) {
    auto& v = value.*(f.member);
    if constexpr (detail::is_merged<std::remove_cvref_t<decltype(v)>>) {
      v = nlohmann::json::object();
      for (const auto& [key, x] : j.items())
        if (!own.contains(key)) v[key] = x;
    }
  });
}

namespace detail {

template <class V>
nlohmann::json json_value(const V& v) {
  if constexpr (is_optional<V>::value) {
    return v ? json_value(*v) : nlohmann::json(nullptr);
  } else if constexpr (is_vector<V>::value || is_array<V>::value) {
    nlohmann::json a = nlohmann::json::array();
    for (const auto& e : v) a.push_back(json_value(e));
    return a;
  } else {
    return nlohmann::json(v);  // a number, bool, string, or a Result through to_json
  }
}

template <class V>
void read_json_value(const nlohmann::json& j, V& v, const std::string& key) {
  if constexpr (is_optional<V>::value) {
    if (j.is_null()) {
      v.reset();
    } else {
      v.emplace();
      read_json_value(j, *v, key);
    }
  } else if constexpr (is_vector<V>::value || is_array<V>::value) {
    if (!j.is_array()) throw InputError(key, std::string("expected an array, got ") + j.type_name());
    if constexpr (is_vector<V>::value) v.resize(j.size());
    else if (j.size() != v.size())
      throw InputError(key, "expected " + std::to_string(v.size()) + " values, got " + std::to_string(j.size()));
    for (std::size_t i = 0; i < v.size(); ++i) read_json_value(j[i], v[i], key + "/" + std::to_string(i));
  } else if constexpr (Result<V>) {
    ::isoneedle::host::from_json(j, v);
  } else if constexpr (std::is_floating_point_v<V>) {
    if (j.is_null()) v = std::numeric_limits<V>::quiet_NaN();  // to_json writes NaN and ±∞ as null
    else if (j.is_number()) v = j.template get<V>();
    else throw InputError(key, std::string("expected a number, got ") + j.type_name());
  } else {
    // An integer is read from any number, the rest only from its own type.
    const bool number = std::is_arithmetic_v<V> && !std::is_same_v<V, bool>;
    if (number ? !j.is_number() : std::is_same_v<V, bool> ? !j.is_boolean() : !j.is_string())
      throw InputError(key, std::string("expected a value of another type, got ") + j.type_name());
    v = j.template get<V>();
  }
}

}  // namespace detail
}  // namespace isoneedle::host
