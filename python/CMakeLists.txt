# The pybind11 module `isoneedle` (python/bindings.cpp): scenario loading, stepping, results and the
# matrices of a step as numpy arrays. Skipped, with a message, when pybind11 or the Python 3 headers
# are missing (Debian: pybind11-dev, python3-dev). Python API: docs/api.md.
if(NOT DEFINED Python3_EXECUTABLE AND EXISTS /usr/bin/python3)
  set(Python3_EXECUTABLE /usr/bin/python3)
endif()
find_package(Python3 COMPONENTS Interpreter Development)
if(Python3_FOUND)
  set(PYBIND11_FINDPYTHON ON)
  find_package(pybind11 CONFIG)
endif()
if(NOT Python3_FOUND OR NOT pybind11_FOUND)
  message(STATUS "isoneedle: Python bindings skipped (need Python 3 development files and pybind11)")
  return()
endif()

# The package `isoneedle` (python/isoneedle/): __init__.py re-exports the extension
# `isoneedle._isoneedle`; study.py is `python3 -m isoneedle.study` (Dask, docs/studies.md); plot.py
# and view.py draw a study's figures and a run's 3D picture (also embedded in the host library);
# bridge.py is the robot bridge's client, `python3 -m isoneedle.bridge` (docs/bridge.md). In the
# build tree it is build/python/isoneedle/ (PYTHONPATH=build/python): the .py files are copied there
# whenever they change, before the extension is linked.
set(ISONEEDLE_PYTHON_PACKAGE_DIR ${PROJECT_BINARY_DIR}/python/isoneedle)
# _isoneedle.pyi and py.typed: the extension's type stubs (PEP 561; tests/python/test_stubs.py keeps
# them complete).
set(ISONEEDLE_PYTHON_SOURCES __init__.py study.py plot.py view.py bridge.py _isoneedle.pyi py.typed)
set(ISONEEDLE_PYTHON_COPIES)
foreach(file IN LISTS ISONEEDLE_PYTHON_SOURCES)
  add_custom_command(OUTPUT ${ISONEEDLE_PYTHON_PACKAGE_DIR}/${file}
    COMMAND ${CMAKE_COMMAND} -E copy_if_different ${CMAKE_CURRENT_SOURCE_DIR}/isoneedle/${file} ${ISONEEDLE_PYTHON_PACKAGE_DIR}/${file}
    DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/isoneedle/${file} COMMENT "Copying isoneedle/${file} into the build tree")
  list(APPEND ISONEEDLE_PYTHON_COPIES ${ISONEEDLE_PYTHON_PACKAGE_DIR}/${file})
endforeach()
add_custom_target(isoneedle_python_package ALL DEPENDS ${ISONEEDLE_PYTHON_COPIES})

# NO_EXTRAS: no link-time optimization (nothing to gain for a binding layer, and GCC's LTO link
# warns that it serializes its jobs) and no strip (debuggers keep the symbols).
pybind11_add_module(isoneedle_python MODULE NO_EXTRAS bindings.cpp result_classes.cpp scenario_object.cpp)
set_target_properties(isoneedle_python PROPERTIES OUTPUT_NAME _isoneedle
  LIBRARY_OUTPUT_DIRECTORY ${ISONEEDLE_PYTHON_PACKAGE_DIR})
add_dependencies(isoneedle_python isoneedle_python_package)
target_link_libraries(isoneedle_python PRIVATE isoneedle::host nlohmann_json::nlohmann_json $<BUILD_INTERFACE:isoneedle_warnings>)
target_compile_definitions(isoneedle_python PRIVATE ISONEEDLE_VERSION_STRING="${PROJECT_VERSION}")

# Where `cmake --install` puts the package, relative to the prefix: a folder the interpreter itself
# searches for CMAKE_INSTALL_PREFIX (cmake/python_install_dir.py; with Debian's python3 and the
# default prefix /usr/local, lib/python3.X/dist-packages), so that `import isoneedle` needs no
# PYTHONPATH; lib/python3/dist-packages for a prefix it does not search. The cache variable
# ISONEEDLE_PYTHON_INSTALL_DIR (relative to the prefix, or absolute) replaces the choice.
set(ISONEEDLE_PYTHON_INSTALL_DIR "" CACHE STRING
    "Folder of the installed Python package isoneedle, relative to the install prefix (empty: chosen from the interpreter's sys.path)")
if(ISONEEDLE_PYTHON_INSTALL_DIR)
  set(ISONEEDLE_PYTHON_SITE_DIR ${ISONEEDLE_PYTHON_INSTALL_DIR})
else()
  execute_process(
    COMMAND ${CMAKE_COMMAND} -E env --unset=PYTHONPATH --unset=PYTHONHOME --unset=PYTHONUSERBASE
            ${Python3_EXECUTABLE} -s ${PROJECT_SOURCE_DIR}/cmake/python_install_dir.py ${CMAKE_INSTALL_PREFIX}
    OUTPUT_VARIABLE ISONEEDLE_PYTHON_SITE_DIR OUTPUT_STRIP_TRAILING_WHITESPACE RESULT_VARIABLE site_dir_result)
  if(NOT site_dir_result EQUAL 0 OR ISONEEDLE_PYTHON_SITE_DIR STREQUAL "")
    set(ISONEEDLE_PYTHON_SITE_DIR lib/python3/dist-packages)
  endif()
endif()
message(STATUS "isoneedle: the Python package installs into <prefix>/${ISONEEDLE_PYTHON_SITE_DIR}/isoneedle")
# OPTIONAL: `cmake --install` of a tree where the module was not built still succeeds. COMPONENT
# python: what a wheel holds (pyproject.toml installs that component alone).
install(TARGETS isoneedle_python LIBRARY DESTINATION ${ISONEEDLE_PYTHON_SITE_DIR}/isoneedle COMPONENT python OPTIONAL)
install(FILES ${ISONEEDLE_PYTHON_COPIES} DESTINATION ${ISONEEDLE_PYTHON_SITE_DIR}/isoneedle COMPONENT python OPTIONAL)

# isoneedle_python_test(NAME TIMEOUT [SERIAL] [CLI] [ONE_THREAD]): python.NAME runs
# `python3 -m unittest -v test_NAME` in tests/python with the built package on PYTHONPATH; CLI adds
# ISONEEDLE_CLI (the built tool), ONE_THREAD sets OMP_NUM_THREADS and OPENBLAS_NUM_THREADS to 1
# (ctest runs two tests at once on two cores), SERIAL runs it alone.
function(isoneedle_python_test name timeout)
  cmake_parse_arguments(PARSE_ARGV 2 arg "SERIAL;CLI;ONE_THREAD" "" "")
  set(environment "PYTHONPATH=${PROJECT_BINARY_DIR}/python")
  if(arg_CLI)
    list(APPEND environment "ISONEEDLE_CLI=$<TARGET_FILE:isoneedle>")
  endif()
  if(arg_ONE_THREAD)
    list(APPEND environment OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1)
  endif()
  add_test(NAME python.${name} COMMAND ${Python3_EXECUTABLE} -m unittest -v test_${name}
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.${name} PROPERTIES LABELS python TIMEOUT ${timeout} ENVIRONMENT "${environment}")
  if(arg_SERIAL)
    set_tests_properties(python.${name} PROPERTIES RUN_SERIAL ON)
  endif()
endfunction()

if(ISONEEDLE_BUILD_TESTS)
  isoneedle_python_test(bindings 300)
  # The embedding facade (ControlLoop): a closed loop, W and W_O against numpy/scipy, validation.
  isoneedle_python_test(control_loop 300 ONE_THREAD)
  # Two threads stepping one object take turns (the per-object lock); every C++ error reaches Python
  # with a valid, non-empty message; indices out of range are IndexErrors naming index and count.
  isoneedle_python_test(robustness 300 ONE_THREAD)
  # The editable Scenario: to_dict, from_dict and replace, validated as a file is.
  isoneedle_python_test(scenario_edit 300 ONE_THREAD)
  # The stubs against the built module: every public name, member and parameter (no stale stub).
  isoneedle_python_test(stubs 120)
  # mypy --strict through the stubs: an example must pass (and run), misuses must be reported.
  # Registered only where the interpreter has mypy (Debian python3-mypy).
  execute_process(COMMAND ${Python3_EXECUTABLE} -m mypy --version RESULT_VARIABLE mypy_result
                  OUTPUT_VARIABLE mypy_version OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
  if(mypy_result EQUAL 0)
    isoneedle_python_test(typing 600 ONE_THREAD)
  else()
    message(STATUS "isoneedle: python.typing (mypy --strict through the stubs) not registered: "
                   "${Python3_EXECUTABLE} has no mypy (Debian: python3-mypy)")
  endif()
  # examples/python/sweep_stiffness.py, short: its PNG, and a stiffer gel deflects the tip less.
  isoneedle_python_test(example_sweep 600 ONE_THREAD)
  set(python_install_override)
  if(ISONEEDLE_PYTHON_INSTALL_DIR)
    set(python_install_override --override)
  endif()
  # `cmake --install` into a fresh prefix: the package in the folder chosen above (one the
  # interpreter searches for /usr/local), imported from there by a plain python3.
  add_test(NAME package.python_install
           COMMAND ${Python3_EXECUTABLE} ${PROJECT_SOURCE_DIR}/tests/package/python_install_test.py
                   --cmake ${CMAKE_COMMAND} --build-dir ${PROJECT_BINARY_DIR}
                   --work-dir ${PROJECT_BINARY_DIR}/tests/package_python
                   --configured-prefix ${CMAKE_INSTALL_PREFIX} --configured-dir ${ISONEEDLE_PYTHON_SITE_DIR}
                   --rule ${PROJECT_SOURCE_DIR}/cmake/python_install_dir.py ${python_install_override})
  set_tests_properties(package.python_install PROPERTIES LABELS package TIMEOUT 300 RESOURCE_LOCK isoneedle_install)
  # A run's VTU frames, its 3D picture (python3 -m isoneedle.view) and its ParaView script: meshio
  # reads every frame, the needle is drawn where it projects (Debian python3-meshio).
  if(TARGET isoneedle)
    isoneedle_python_test(view 600 CLI)
  endif()
  # Distributed studies (python3 -m isoneedle.study, docs/studies.md): a dask-scheduler and two
  # dask-worker processes on 127.0.0.1, a study equal to `isoneedle study` of the same inputs, a
  # worker killed mid-study, the local cluster, a failed trial, bad options. Debian python3-dask,
  # python3-distributed, python3-tqdm (scripts/bootstrap.sh). RUN_SERIAL: its worker processes
  # would share the two cores with other tests.
  if(TARGET isoneedle)
    isoneedle_python_test(study_dask 600 SERIAL CLI ONE_THREAD)
  endif()
  # The robot bridge (docs/bridge.md): `isoneedle serve` on 127.0.0.1 (port chosen by the system)
  # closed through isoneedle.bridge.BridgeClient equals a direct ControlLoop; bad messages get error
  # replies and are counted; the demo robot; bad options.
  if(TARGET isoneedle)
    isoneedle_python_test(bridge 600 CLI ONE_THREAD)
  endif()
endif()
