// The CPU takes over from the Vulkan backend (issue "Failures"; docs/gpu.md "Errors and limits"):
// FallbackComplianceBackend(VulkanComplianceBackend, CpuComplianceBackend) keeps a running liver
// simulation going through an injected device loss, with the same trajectory as a CPU-only run;
// and without any Vulkan driver ("no device": VK_ICD_FILENAMES/VK_DRIVER_FILES pointing at
// nothing, in a re-executed child) `auto` gives the CPU backend and `vulkan` throws InputError
// naming the reason. Validation layer on, zero validation errors required.
#include <gtest/gtest.h>

#include <cstdlib>
#include <cstring>
#include <iostream>
#include <memory>
#include <random>
#include <string>

#include <Eigen/Dense>

#include "isoneedle/core/checked_compliance_backend.hpp"
#include "isoneedle/core/error.hpp"
#include "isoneedle/gpu/vulkan_compliance_backend.hpp"
#include "isoneedle/host/backend_factory.hpp"
#include "isoneedle/core/cpu_compliance_backend.hpp"
#include "isoneedle/host/mesh_reader.hpp"
#include "isoneedle/host/cholmod_system_solver.hpp"
#include "support/liver_workload.hpp"
#include "support/seeded.hpp"

namespace isoneedle::gpu {
namespace {

using test::coupling_rows;
using test::liver_object;

bool cpu_only() {
  const char* v = std::getenv("ISONEEDLE_CPU_ONLY");
  return v != nullptr && std::strcmp(v, "1") == 0;
}

TEST(BackendFallback, DeviceLossMidSimulationContinuesOnCpu) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  SEEDED_RNG(rng);
  ContextOptions o;
  o.validation = true;
  auto context = std::make_shared<VulkanContext>(o);
  auto vulkan = std::make_unique<VulkanComplianceBackend>(context);
  VulkanComplianceBackend* vk = vulkan.get();
  FallbackComplianceBackend backend(std::move(vulkan), std::make_unique<CpuComplianceBackend>());
  CpuComplianceBackend reference;

  const Mesh mesh = host::read_mesh(std::string(ISONEEDLE_SOURCE_DIR) + "/data/meshes/liver_500.msh");
  auto tested_object = liver_object(mesh);     // driven by the fallback backend's W
  auto reference_object = liver_object(mesh);  // driven by the CPU reference's W
  const Index n = tested_object->state().dof_count();
  const SparseMatrix H_O = coupling_rows(mesh.tetrahedra, n, 3, rng);  // any k rows
  const int steps = 6, fault_step = 3;
  for (int step = 0; step < steps; ++step) {
    const SparseMatrix H = coupling_rows(mesh.tetrahedra, n, 30, rng);
    // External force Hᵀ λ with λ = W⁻¹ g: the backend's W feeds back into the trajectory.
    const VectorX g = VectorX::Constant(H.rows(), 1e-4);
    MatrixX W, W_O, W_ref, W_O_ref;
    VectorX f_tested = VectorX::Zero(n), f_reference = VectorX::Zero(n);
    if (step > 0) {
      backend.set_factor(tested_object->factor_view());
      reference.set_factor(reference_object->factor_view());
      // The fallback destroys its primary when it fails over: `vk` dangles from then on (the lost
      // backend's stickiness is VulkanBackendTest.InjectedDeviceLossIsReportedAndSticky).
      if (step == fault_step) vk->inject_fault_for_test(InjectedFault::device_lost);
      ASSERT_NO_THROW(backend.compute(H, H_O, W, W_O)) << "step " << step;
      reference.compute(H, H_O, W_ref, W_O_ref);
      EXPECT_LE(compare(W, W_ref).max_relative, 1e-10) << "step " << step;
      EXPECT_LE(compare(W_O, W_O_ref).max_relative, 1e-10) << "step " << step;
      EXPECT_EQ(backend.fell_back(), step >= fault_step) << "step " << step;
      f_tested = H.transpose() * W.ldlt().solve(g);
      f_reference = H.transpose() * W_ref.ldlt().solve(g);
      tested_object->finish_step();
      reference_object->finish_step();
    }
    tested_object->compute_free_motion(f_tested);
    reference_object->compute_free_motion(f_reference);
  }
  EXPECT_TRUE(backend.fell_back());
  EXPECT_NE(backend.failure().find("VK_ERROR_DEVICE_LOST"), std::string::npos) << backend.failure();
  EXPECT_NE(backend.failure().find("vkWaitForFences"), std::string::npos) << backend.failure();
  const double scale = reference_object->state().positions.cwiseAbs().maxCoeff();
  EXPECT_LE((tested_object->state().positions - reference_object->state().positions).cwiseAbs().maxCoeff(),
            1e-9 * scale);
  EXPECT_EQ(context->validation_error_count(), 0u) << [&] {
    std::string all;
    for (const auto& msg : context->validation_error_messages()) all += msg + "\n";
    return all;
  }();
}

TEST(BackendFallback, FenceTimeoutFallsBackToo) {
  if (cpu_only()) GTEST_SKIP() << "ISONEEDLE_CPU_ONLY=1: no Vulkan device expected";
  SEEDED_RNG(rng);
  ContextOptions o;
  o.validation = true;
  auto context = std::make_shared<VulkanContext>(o);
  auto vulkan = std::make_unique<VulkanComplianceBackend>(context);
  VulkanComplianceBackend* vk = vulkan.get();
  FallbackComplianceBackend backend(std::move(vulkan), std::make_unique<CpuComplianceBackend>());
  CpuComplianceBackend reference;
  const Mesh mesh = host::read_mesh(std::string(ISONEEDLE_SOURCE_DIR) + "/data/meshes/liver_500.msh");
  auto object = liver_object(mesh);
  object->compute_free_motion();
  const Index n = object->state().dof_count();
  const SparseMatrix H = coupling_rows(mesh.tetrahedra, n, 20, rng);
  const SparseMatrix H_O = coupling_rows(mesh.tetrahedra, n, 2, rng);
  backend.set_factor(object->factor_view());
  reference.set_factor(object->factor_view());
  MatrixX W, W_O, W_ref, W_O_ref;
  reference.compute(H, H_O, W_ref, W_O_ref);
  backend.compute(H, H_O, W, W_O);
  EXPECT_FALSE(backend.fell_back());
  EXPECT_NE(backend.name().find("vulkan"), std::string::npos) << backend.name();
  vk->inject_fault_for_test(InjectedFault::fence_timeout);
  backend.compute(H, H_O, W, W_O);
  EXPECT_TRUE(backend.fell_back());
  EXPECT_NE(backend.failure().find("VK_TIMEOUT"), std::string::npos) << backend.failure();
  EXPECT_LE(compare(W, W_ref).max_relative, 1e-10);
  EXPECT_LE(compare(W_O, W_O_ref).max_relative, 1e-10);
  EXPECT_EQ(context->validation_error_count(), 0u);
}

/// In the re-executed child: no Vulkan driver at all. Exit code 0 only if `auto` is the CPU
/// backend and `vulkan` throws InputError naming the reason; messages go to stderr.
int no_device_child() {
  const char* nothing = "/nonexistent/isoneedle_no_icd.json";
  setenv("VK_ICD_FILENAMES", nothing, 1);
  setenv("VK_DRIVER_FILES", nothing, 1);
  unsetenv("ISONEEDLE_VK_DEVICE");
  std::string reason;
  if (host::vulkan_available(&reason)) {
    std::cerr << "a Vulkan device is still visible\n";
    return 2;
  }
  const auto automatic = host::make_compliance_backend("auto");
  if (automatic->name().rfind("cpu", 0) != 0) {
    std::cerr << "auto gave " << automatic->name() << "\n";
    return 3;
  }
  try {
    host::make_compliance_backend("vulkan");
    std::cerr << "vulkan did not throw\n";
    return 4;
  } catch (const InputError& e) {
    const std::string what = e.what();
    if (what.find("Vulkan device") == std::string::npos || what.find(reason) == std::string::npos) {
      std::cerr << "message lacks the reason: " << what << "\n";
      return 5;
    }
    std::cerr << "no-device-ok: " << what << "\n";
    return 0;
  } catch (const std::exception& e) {
    std::cerr << "vulkan threw the wrong type: " << e.what() << "\n";
    return 6;
  }
}

TEST(BackendFallbackDeathTest, NoDeviceGivesCpuForAutoAndInputErrorForVulkan) {
  GTEST_FLAG_SET(death_test_style, "threadsafe");  // re-executed child: a fresh Vulkan loader
  EXPECT_EXIT(std::exit(no_device_child()), ::testing::ExitedWithCode(0), "no-device-ok: .*Vulkan device");
}

}  // namespace
}  // namespace isoneedle::gpu
