find_package(benchmark REQUIRED)
file(GLOB ISONEEDLE_BENCH_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/bench_*.cpp)
foreach(src IN LISTS ISONEEDLE_BENCH_SOURCES)
  get_filename_component(name ${src} NAME_WE)
  # bench_compliance times the Vulkan backend against the CPU: only with the GPU library.
  if(name STREQUAL "bench_compliance" AND NOT TARGET isoneedle_gpu)
    continue()
  endif()
  add_executable(${name} ${src})
  target_link_libraries(${name} PRIVATE isoneedle::host benchmark::benchmark CLI11::CLI11 nlohmann_json::nlohmann_json fmt::fmt
                                        isoneedle_warnings)
  if(TARGET isoneedle_gpu)
    target_link_libraries(${name} PRIVATE isoneedle::gpu)
  endif()
  target_compile_definitions(${name} PRIVATE ISONEEDLE_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
  # The compliance workload (tests/support/liver_workload.hpp) is the one the GPU tests check.
  target_include_directories(${name} PRIVATE ${PROJECT_SOURCE_DIR}/tests)
endforeach()

# The peer comparison (bench/peers/, docs/BENCHMARKS.md "GPU against NVIDIA's libraries"): on lavapipe,
# bench_compliance --export on the smallest liver, then cusparse_compliance.py --cpu (the scipy form
# of the cuSPARSE path) must verify it, and must fail on a W.mtx off by 1e-6. Skipped (exit code 77)
# when the interpreter lacks numpy or scipy; the same interpreter as python/CMakeLists.txt prefers.
if(ISONEEDLE_BUILD_TESTS AND TARGET bench_compliance)
  if(DEFINED Python3_EXECUTABLE)
    set(isoneedle_peers_python ${Python3_EXECUTABLE})
  elseif(EXISTS /usr/bin/python3)
    set(isoneedle_peers_python /usr/bin/python3)
  else()
    find_program(isoneedle_peers_python NAMES python3)
  endif()
  if(isoneedle_peers_python)
    add_test(NAME bench.peers_cpu_path
             COMMAND ${isoneedle_peers_python} ${CMAKE_CURRENT_SOURCE_DIR}/peers/check_cpu_path.py
                     --bench $<TARGET_FILE:bench_compliance> --meshes ${PROJECT_SOURCE_DIR}/data/meshes
                     --script ${CMAKE_CURRENT_SOURCE_DIR}/peers/cusparse_compliance.py
                     --python ${isoneedle_peers_python})
    # The environment of the GPU tests (tests/CMakeLists.txt, ISONEEDLE_TEST_ENVIRONMENT): one BLAS
    # thread, and a fence deadline long enough for lavapipe on a loaded 2-core machine.
    set_tests_properties(bench.peers_cpu_path PROPERTIES LABELS gpu TIMEOUT 300 SKIP_RETURN_CODE 77
      ENVIRONMENT "OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1;ISONEEDLE_VK_FENCE_TIMEOUT_MS=600000")
    # solve_table.py (the variants' solve times side by side) on two lavapipe runs of the bench.
    add_test(NAME bench.solve_table
             COMMAND ${isoneedle_peers_python} ${CMAKE_CURRENT_SOURCE_DIR}/check_solve_table.py
                     --bench $<TARGET_FILE:bench_compliance> --meshes ${PROJECT_SOURCE_DIR}/data/meshes
                     --script ${CMAKE_CURRENT_SOURCE_DIR}/solve_table.py)
    set_tests_properties(bench.solve_table PROPERTIES LABELS gpu TIMEOUT 300
      ENVIRONMENT "OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1;ISONEEDLE_VK_FENCE_TIMEOUT_MS=600000")
  endif()
endif()
