# One test executable per source file (tests/<area>/test_<name>.cpp -> test_<area>_<name>),
# so a change rebuilds and reruns only what it touches.
find_package(GTest REQUIRED)
include(GoogleTest)
add_library(isoneedle_test_support INTERFACE)
target_include_directories(isoneedle_test_support INTERFACE ${CMAKE_CURRENT_SOURCE_DIR})
target_compile_definitions(isoneedle_test_support INTERFACE
  ISONEEDLE_SOURCE_DIR="${PROJECT_SOURCE_DIR}" ISONEEDLE_BINARY_DIR="${PROJECT_BINARY_DIR}")

# The GPU tests run on lavapipe, whose speed depends on the load of a shared machine: a fence
# deadline of 5 s (the library's default) is a machine-speed assumption, so the suite allows 10 min.
# The deadline itself is tested with deliberately small values (tests/gpu/test_vulkan_context.cpp).
set(ISONEEDLE_TEST_ENVIRONMENT "OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1;ISONEEDLE_VK_FENCE_TIMEOUT_MS=600000")

function(isoneedle_add_tests area)
  file(GLOB sources CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${area}/test_*.cpp)
  foreach(src IN LISTS sources)
    get_filename_component(name ${src} NAME_WE)
    string(REPLACE "test_" "test_${area}_" target ${name})
    add_executable(${target} ${src})
    target_link_libraries(${target} PRIVATE ${ARGN} isoneedle_test_support GTest::gtest_main isoneedle_warnings)
    gtest_discover_tests(${target} DISCOVERY_MODE PRE_TEST DISCOVERY_TIMEOUT 60 PROPERTIES LABELS ${area})
    # The environment is set by a script that ctest includes after the discovered tests: passed as
    # gtest_discover_tests' PROPERTIES, the list would be flattened and every variable after the
    # first would become a property name of its own (CMake's GoogleTestAddTests).
    # ctest runs two test processes on two cores: BLAS/OpenMP threads that spin-wait for a busy
    # core only slow both down.
    set(environment_script ${CMAKE_CURRENT_BINARY_DIR}/${target}_environment.cmake)
    file(WRITE ${environment_script}
         "if(${target}_TESTS)\n"
         "  set_tests_properties(\${${target}_TESTS} PROPERTIES ENVIRONMENT \"${ISONEEDLE_TEST_ENVIRONMENT}\")\n"
         "endif()\n")
    set_property(DIRECTORY APPEND PROPERTY TEST_INCLUDE_FILES ${environment_script})
  endforeach()
endfunction()

isoneedle_add_tests(core isoneedle::core)
isoneedle_add_tests(host isoneedle::host CHOLMOD::CHOLMOD nlohmann_json::nlohmann_json)
# tests/host/test_cli.cpp runs the built command-line tool: its path, and a rebuild of it first.
if(TARGET test_host_cli AND TARGET isoneedle)
  target_compile_definitions(test_host_cli PRIVATE ISONEEDLE_CLI="$<TARGET_FILE:isoneedle>")
  add_dependencies(test_host_cli isoneedle)
endif()
if(TARGET isoneedle_gpu)
  isoneedle_add_tests(gpu isoneedle::gpu isoneedle::host)
endif()
option(ISONEEDLE_BUILD_FUZZERS "Build the libFuzzer targets of the mesh readers and the scenario parser (clang++ only)" OFF)
if(ISONEEDLE_BUILD_FUZZERS)
  add_subdirectory(fuzz)
endif()

# Installs this build into a fresh prefix and builds + runs examples/embed against it (find_package).
add_test(NAME package.find_package_embed
         COMMAND ${CMAKE_COMMAND} -DSOURCE_DIR=${PROJECT_SOURCE_DIR} -DBINARY_DIR=${PROJECT_BINARY_DIR}
                 -DWORK_DIR=${CMAKE_CURRENT_BINARY_DIR}/package_embed -DGENERATOR=${CMAKE_GENERATOR}
                 -DCXX_COMPILER=${CMAKE_CXX_COMPILER} -DBUILD_TYPE=${CMAKE_BUILD_TYPE}
                 -P ${CMAKE_CURRENT_SOURCE_DIR}/package/run_embed_test.cmake)
set_tests_properties(package.find_package_embed PROPERTIES LABELS package TIMEOUT 300 RESOURCE_LOCK isoneedle_install)
