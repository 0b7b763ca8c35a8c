cmake_minimum_required(VERSION 3.25)
project(isoneedle VERSION 0.1.0 LANGUAGES C CXX
        DESCRIPTION "Real-time flexible needle steering by inverse FE simulation with isolated objective constraints")

set(CMAKE_CXX_STANDARD 20)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_POSITION_INDEPENDENT_CODE ON)
list(APPEND CMAKE_MODULE_PATH ${CMAKE_CURRENT_SOURCE_DIR}/cmake)
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(ISONEEDLE_TOP_LEVEL ${PROJECT_IS_TOP_LEVEL})
option(ISONEEDLE_BUILD_TESTS "Build the GoogleTest suite" ${ISONEEDLE_TOP_LEVEL})
option(ISONEEDLE_BUILD_BENCH "Build the benchmarks" ${ISONEEDLE_TOP_LEVEL})
option(ISONEEDLE_BUILD_GPU "Build the Vulkan compliance backend" ON)
option(ISONEEDLE_ASSERTS "Keep contract checks (ISONEEDLE_ASSERT) in release builds" ON)
# On in the build scripts/bootstrap.sh makes (the README's test command, CI): a warning fails it.
option(ISONEEDLE_WARNINGS_AS_ERRORS "Compile the project's own targets with -Werror" OFF)

include(GNUInstallDirs)

find_package(Eigen3 3.4 REQUIRED NO_MODULE)
find_package(CHOLMOD REQUIRED)
find_package(CLI11 REQUIRED)
find_package(nlohmann_json 3.10 REQUIRED)
find_package(fmt REQUIRED)
find_package(Threads REQUIRED)

# The warnings of every target of the project (libraries, CLI, tests, benchmarks, Python module);
# not exported (BUILD_INTERFACE only), so a consumer of the installed package keeps its own flags.
add_library(isoneedle_warnings INTERFACE)
target_compile_options(isoneedle_warnings INTERFACE
  $<$<CXX_COMPILER_ID:GNU,Clang>:-Wall -Wextra -Wpedantic -Wno-deprecated-copy>
  $<$<AND:$<BOOL:${ISONEEDLE_WARNINGS_AS_ERRORS}>,$<CXX_COMPILER_ID:GNU,Clang>>:-Werror>)

# Where the shipped scenarios and meshes are installed (the CLI's `info --selftest` looks there).
set(ISONEEDLE_INSTALL_DATADIR ${CMAKE_INSTALL_DATADIR}/isoneedle)
set(ISONEEDLE_INSTALL_SCENARIODIR ${ISONEEDLE_INSTALL_DATADIR}/scenarios)
add_subdirectory(core)
if(ISONEEDLE_BUILD_GPU)
  add_subdirectory(gpu)
endif()
add_subdirectory(host)

if(ISONEEDLE_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(ISONEEDLE_BUILD_BENCH)
  add_subdirectory(bench)
endif()

# ---- install + package config -------------------------------------------------
include(CMakePackageConfigHelpers)
install(EXPORT isoneedleTargets NAMESPACE isoneedle:: DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/isoneedle)
# The shipped scenarios and meshes, keeping their relative layout (scenarios refer to ../data/meshes).
install(DIRECTORY scenarios/ DESTINATION ${ISONEEDLE_INSTALL_SCENARIODIR} FILES_MATCHING PATTERN "*.jsonc")
install(DIRECTORY data/meshes/ DESTINATION ${ISONEEDLE_INSTALL_DATADIR}/data/meshes PATTERN "*.log" EXCLUDE)
install(FILES LICENSE CHANGELOG.md DESTINATION ${CMAKE_INSTALL_DOCDIR} OPTIONAL)
configure_package_config_file(cmake/isoneedleConfig.cmake.in
  ${CMAKE_CURRENT_BINARY_DIR}/isoneedleConfig.cmake
  INSTALL_DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/isoneedle
  PATH_VARS ISONEEDLE_INSTALL_DATADIR ISONEEDLE_INSTALL_SCENARIODIR)
write_basic_package_version_file(${CMAKE_CURRENT_BINARY_DIR}/isoneedleConfigVersion.cmake
  COMPATIBILITY SameMinorVersion)
install(FILES ${CMAKE_CURRENT_BINARY_DIR}/isoneedleConfig.cmake
              ${CMAKE_CURRENT_BINARY_DIR}/isoneedleConfigVersion.cmake
              cmake/FindCHOLMOD.cmake
        DESTINATION ${CMAKE_INSTALL_LIBDIR}/cmake/isoneedle)

# ---- Python bindings (python/): on when pybind11 and the Python 3 headers are found ----------------
option(ISONEEDLE_BUILD_PYTHON "Build the pybind11 module `isoneedle` (needs pybind11-dev, python3-dev)" ON)
if(ISONEEDLE_BUILD_PYTHON)
  add_subdirectory(python)
endif()
