# package.find_package_embed: installs the current build into a fresh prefix, then configures,
# builds and runs examples/embed against it as an outside project would (find_package CONFIG):
# a closed-loop insertion (ControlLoop, inverse controller) driving a simulated robot at 50 Hz.
# Run with: cmake -DSOURCE_DIR=<repo> -DBINARY_DIR=<build> -DWORK_DIR=<scratch> [-DGENERATOR=..]
#   [-DCXX_COMPILER=..] [-DBUILD_TYPE=..] [-DPERIODS=50] -P run_embed_test.cmake
foreach(var SOURCE_DIR BINARY_DIR WORK_DIR)
  if(NOT DEFINED ${var})
    message(FATAL_ERROR "run_embed_test.cmake: -D${var}=... is required")
  endif()
endforeach()
if(NOT DEFINED PERIODS)
  set(PERIODS 50)
endif()
if(NOT DEFINED BUILD_TYPE OR BUILD_TYPE STREQUAL "")
  set(BUILD_TYPE Release)
endif()

set(prefix ${WORK_DIR}/prefix)
set(build ${WORK_DIR}/embed-build)
file(REMOVE_RECURSE ${WORK_DIR})
file(MAKE_DIRECTORY ${WORK_DIR})

function(run_step what)
  execute_process(COMMAND ${ARGN} RESULT_VARIABLE rc OUTPUT_VARIABLE out ERROR_VARIABLE err)
  if(NOT rc EQUAL 0)
    message(FATAL_ERROR "${what} failed (${rc}):\n${out}\n${err}")
  endif()
  set(step_output "${out}" PARENT_SCOPE)
endfunction()

# 1. A fresh install of the current build.
run_step("cmake --install" ${CMAKE_COMMAND} --install ${BINARY_DIR} --prefix ${prefix})
file(GLOB_RECURSE config_file ${prefix}/*/isoneedleConfig.cmake)
if(NOT config_file)
  message(FATAL_ERROR "no isoneedleConfig.cmake under ${prefix}")
endif()
set(scenario ${prefix}/share/isoneedle/scenarios/gel_curve.jsonc)
if(NOT EXISTS ${scenario})
  message(FATAL_ERROR "the install has no shipped scenario ${scenario}")
endif()

# 2. Configure the example out of tree; only the install prefix may provide the package.
set(configure_args -S ${SOURCE_DIR}/examples/embed -B ${build} -DCMAKE_BUILD_TYPE=${BUILD_TYPE}
    -DCMAKE_PREFIX_PATH=${prefix} -DCMAKE_FIND_USE_PACKAGE_REGISTRY=OFF)
if(DEFINED GENERATOR AND NOT GENERATOR STREQUAL "")
  list(APPEND configure_args -G ${GENERATOR})
endif()
if(DEFINED CXX_COMPILER AND NOT CXX_COMPILER STREQUAL "")
  list(APPEND configure_args -DCMAKE_CXX_COMPILER=${CXX_COMPILER})
endif()
run_step("configure examples/embed" ${CMAKE_COMMAND} ${configure_args})
file(STRINGS ${build}/CMakeCache.txt found_dir REGEX "^isoneedle_DIR:")
string(FIND "${found_dir}" "${prefix}" at)
if(at EQUAL -1)
  message(FATAL_ERROR "find_package(isoneedle) did not use the fresh install: ${found_dir}")
endif()

# 3. Build and run it on the installed scenario.
run_step("build examples/embed" ${CMAKE_COMMAND} --build ${build} -j 2)
find_program(embed_exe embed PATHS ${build} ${build}/${BUILD_TYPE} NO_DEFAULT_PATH REQUIRED)
run_step("run embed" ${embed_exe} ${scenario} ${PERIODS})
if(NOT step_output MATCHES "tip advanced ([0-9.]+) mm in ${PERIODS} periods")
  message(FATAL_ERROR "unexpected output of embed:\n${step_output}")
endif()
set(advanced ${CMAKE_MATCH_1})
# The example's default is the asynchronous factor update (docs/BENCHMARKS.md "Accuracy guard").
if(NOT step_output MATCHES "factor update: async")
  message(FATAL_ERROR "embed did not run with the asynchronous factor update by default:\n${step_output}")
endif()
# The timing statistics of the facade are printed, with every update counted.
if(NOT step_output MATCHES "update time p50 [0-9.]+ ms, p99 [0-9.]+ ms, max [0-9.]+ ms; [0-9]+ of ${PERIODS} over")
  message(FATAL_ERROR "embed printed no timing statistics over ${PERIODS} updates:\n${step_output}")
endif()
if(NOT step_output MATCHES "tip-target error ([0-9.]+) mm -> ([0-9.]+) mm")
  message(FATAL_ERROR "embed printed no tip-target error:\n${step_output}")
endif()
message(STATUS "embed: tip advanced ${advanced} mm in ${PERIODS} periods, tip-target ${CMAKE_MATCH_1} -> ${CMAKE_MATCH_2} mm")
