// The BLAS probe (isoneedle/host/blas.hpp, host/src/blas_probe.cpp). Included first: the header
// stands alone.
#include "isoneedle/host/blas.hpp"

#include <gtest/gtest.h>

#include <set>
#include <string>

#include "isoneedle/core/assert.hpp"

namespace isoneedle::host {
namespace {

TEST(Blas, VendorIsOneOfTheNamedImplementations) {
  const std::string v = blas_vendor();
  const std::set<std::string> names = {"OpenBLAS", "Intel MKL", "BLIS", "ATLAS", "reference BLAS", "unknown"};
  EXPECT_TRUE(names.count(v)) << v;
  EXPECT_EQ(blas_vendor(), v) << "the probe must give the same answer every time";
  EXPECT_EQ(blas_is_optimized(), v == "OpenBLAS" || v == "Intel MKL" || v == "BLIS" || v == "ATLAS");
}

TEST(Blas, SetThreadsReturnsThePreviousCountWhereOpenBlasIsLoaded) {
  const int before = blas_threads();
  if (before < 1) {
    // No OpenBLAS thread control: nothing to set, and the vendor is not OpenBLAS.
    EXPECT_EQ(before, -1);
    EXPECT_EQ(set_blas_threads(1), -1);
    EXPECT_EQ(blas_threads(), -1);
    EXPECT_NE(blas_vendor(), "OpenBLAS") << "OpenBLAS is loaded but its thread control was not found";
    return;
  }
  EXPECT_EQ(set_blas_threads(1), before);
  EXPECT_EQ(blas_threads(), 1);
  EXPECT_EQ(set_blas_threads(before), 1);
  EXPECT_EQ(blas_threads(), before);
}

TEST(Blas, SetThreadsNeedsAtLeastOneThread) { EXPECT_THROW(set_blas_threads(0), ContractViolation); }

}  // namespace
}  // namespace isoneedle::host
