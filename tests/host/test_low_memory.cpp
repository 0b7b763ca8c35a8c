// Under an address-space limit (ulimit -v) too tight for OpenBLAS's per-thread buffer, a supernodal
// factorization is a clear error instead of OpenBLAS's endless retry (host::reserve_blas_buffer).
#include <gtest/gtest.h>
#include <sys/resource.h>
#include <sys/wait.h>
#include <unistd.h>

#include <fstream>
#include <string>

#include "isoneedle/core/box_mesh.hpp"
#include "isoneedle/core/corotational_tetrahedra.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/core/implicit_euler.hpp"
#include "isoneedle/host/blas.hpp"
#include "isoneedle/host/cholmod_factorization.hpp"

namespace isoneedle::host {
namespace {

/// The process's address space in use (VmSize), bytes.
rlim_t address_space_in_use() {
  std::ifstream status("/proc/self/status");
  for (std::string line; std::getline(status, line);)
    if (line.rfind("VmSize:", 0) == 0) return static_cast<rlim_t>(std::stoul(line.substr(7))) * 1024;
  return 0;
}

TEST(LowMemory, ASupernodalFactorizationWithoutRoomForOpenBlasIsAnErrorNotAHang) {
  ASSERT_EQ(blas_vendor(), "OpenBLAS") << "the project runs on OpenBLAS (scripts/bootstrap.sh installs it)";
  const Mesh m = box_tetrahedra(Vec3(0, 0, 0), Vec3(0.03, 0.03, 0.03), 6, 6, 6);
  const CorotationalTetrahedra tets(m.vertices, m.tetrahedra, TetrahedronMaterial{5e3, 0.4, 1000.0});
  ObjectState state;
  state.positions = m.vertices;
  ImplicitEulerSystem system({&tets}, state.dof_count(), 3, ImplicitEulerParameters{});
  SparseMatrix A;
  VectorX b;
  system.assemble(state, VectorX(), A, b);
  const pid_t pid = fork();
  if (pid == 0) {
    alarm(60);  // a hang ends the child by SIGALRM: the test then fails
    CholmodFactorization factor({.kind = FactorKind::supernodal_llt});
    factor.analyze(A);
    rlimit limit{};
    getrlimit(RLIMIT_AS, &limit);
    limit.rlim_cur = address_space_in_use() + (rlim_t{48} << 20);  // room for CHOLMOD, not for OpenBLAS's buffer
    setrlimit(RLIMIT_AS, &limit);
    int code = 3;
    try {
      factor.factorize(A);
      code = 1;
    } catch (const Error& e) {
      code = std::string(e.what()).find("OpenBLAS needs") != std::string::npos ? 0 : 2;
    } catch (...) {
    }
    _exit(code);
  }
  int status = 0;
  waitpid(pid, &status, 0);
  ASSERT_TRUE(WIFEXITED(status)) << "the child hung or crashed (signal " << (WIFSIGNALED(status) ? WTERMSIG(status) : 0) << ")";
  EXPECT_EQ(WEXITSTATUS(status), 0) << "1: factorized, 2: another error, 3: another exception";
  // With room the same factorization works, and reserves once per thread.
  CholmodFactorization factor({.kind = FactorKind::supernodal_llt});
  EXPECT_NO_THROW(factor.factorize(A));
  EXPECT_NO_THROW(reserve_blas_buffer());
}

}  // namespace
}  // namespace isoneedle::host
