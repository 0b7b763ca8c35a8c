// The one validation of a factor's pattern (validate_factor_pattern), which both compliance
// backends apply to a new pattern: every malformation is an InputError naming what and where.
#include <gtest/gtest.h>

#include <string>

#include "isoneedle/core/error.hpp"
#include "isoneedle/core/sparse_factor.hpp"

namespace isoneedle {
namespace {

/// L of a 3 × 3 matrix with L(1,0), L(2,0), L(2,1) ≠ 0: parent = {1, 2, −1}, P = (2 0 1).
SparseFactor valid_factor() {
  SparseFactor f;
  f.n = 3;
  f.perm = {2, 0, 1};
  f.col_ptr = {0, 3, 5, 6};
  f.row_index = {0, 1, 2, 1, 2, 2};
  f.values = {1.0, 0.5, 0.5, 1.0, 0.25, 1.0};
  f.diagonal = {2.0, 1.0, 3.0};
  f.parent = {1, 2, -1};
  return f;
}

void expect_rejected(const SparseFactor& f, const std::string& expected) {
  try {
    validate_factor_pattern(f);
    FAIL() << "accepted; expected an error mentioning \"" << expected << "\"";
  } catch (const InputError& e) {
    EXPECT_NE(std::string(e.what()).find(expected), std::string::npos) << e.what();
  }
}

TEST(ValidateFactorPattern, AcceptsAValidFactorAndReturnsTheInversePermutation) {
  EXPECT_EQ(validate_factor_pattern(valid_factor()), (std::vector<int>{1, 2, 0}));
}

TEST(ValidateFactorPattern, EveryMalformationIsNamed) {
  SparseFactor f = valid_factor();
  f.perm = {0, 0, 1};
  expect_rejected(f, "perm is not a permutation");
  f = valid_factor();
  f.parent = {2, 2, -1};
  expect_rejected(f, "parent[0]");
  f = valid_factor();
  f.row_index = {1, 0, 2, 1, 2, 2};
  expect_rejected(f, "column 0 of L does not start with its diagonal");
  f = valid_factor();
  f.row_index = {0, 2, 1, 1, 2, 2};
  expect_rejected(f, "rows must ascend");
  f = valid_factor();
  f.col_ptr = {0, 3, 5};
  expect_rejected(f, "col_ptr has 3 entries");
  f = valid_factor();
  f.diagonal = {1.0};
  expect_rejected(f, "diagonal");
  // L(2,0) ≠ 0 but the parent column 1 has no row 2: a pruned solve would miss fill.
  f.diagonal = {1.0, 1.0, 1.0};
  f.col_ptr = {0, 3, 4, 5};
  f.row_index = {0, 1, 2, 1, 2};
  f.values = {1.0, 0.5, 0.5, 1.0, 1.0};
  f.parent = {1, -1, -1};
  expect_rejected(f, "elimination-tree property");
}

}  // namespace
}  // namespace isoneedle
