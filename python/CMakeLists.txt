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

if(ISONEEDLE_BUILD_TESTS)
  add_test(NAME python.bindings
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_bindings
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.bindings PROPERTIES LABELS python TIMEOUT 300
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python")
  # The embedding facade (ControlLoop): a closed loop, W and W_O against numpy/scipy, validation.
  add_test(NAME python.control_loop
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_control_loop
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.control_loop PROPERTIES LABELS python TIMEOUT 300
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
  # Two threads stepping one object take turns (the per-object lock); every C++ error reaches Python
  # with a valid, non-empty message; indices out of range are IndexErrors naming index and count.
  add_test(NAME python.robustness
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_robustness
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.robustness PROPERTIES LABELS python TIMEOUT 300
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
  # The editable Scenario: to_dict, from_dict and replace, validated as a file is.
  add_test(NAME python.scenario_edit
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_scenario_edit
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.scenario_edit PROPERTIES LABELS python TIMEOUT 300
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
  # The stubs against the built module: every public name, member and parameter (no stale stub).
  add_test(NAME python.stubs
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_stubs
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.stubs PROPERTIES LABELS python TIMEOUT 120
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python")
  # mypy --strict through the stubs: an example must pass (and run), misuses must be reported.
  # Registered only where the interpreter has mypy (Debian python3-mypy).
  execute_process(COMMAND ${Python3_EXECUTABLE} -m mypy --version RESULT_VARIABLE mypy_result
                  OUTPUT_VARIABLE mypy_version OUTPUT_STRIP_TRAILING_WHITESPACE ERROR_QUIET)
  if(mypy_result EQUAL 0)
    add_test(NAME python.typing
             COMMAND ${Python3_EXECUTABLE} -m unittest -v test_typing
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
    set_tests_properties(python.typing PROPERTIES LABELS python TIMEOUT 600
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
  else()
    message(STATUS "isoneedle: python.typing (mypy --strict through the stubs) not registered: "
                   "${Python3_EXECUTABLE} has no mypy (Debian: python3-mypy)")
  endif()
  # examples/python/sweep_stiffness.py, short: its PNG, and a stiffer gel deflects the tip less.
  add_test(NAME python.example_sweep
           COMMAND ${Python3_EXECUTABLE} -m unittest -v test_example_sweep
           WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
  set_tests_properties(python.example_sweep PROPERTIES LABELS python TIMEOUT 600
    ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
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
    add_test(NAME python.view
             COMMAND ${Python3_EXECUTABLE} -m unittest -v test_view
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
    set_tests_properties(python.view PROPERTIES LABELS python TIMEOUT 600
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;ISONEEDLE_CLI=$<TARGET_FILE:isoneedle>")
  endif()
  # Distributed studies (python3 -m isoneedle.study, docs/studies.md): a dask-scheduler and two
  # dask-worker processes on 127.0.0.1, a study equal to `isoneedle study` of the same inputs, a
  # worker killed mid-study, the local cluster, a failed trial, bad options. Debian python3-dask,
  # python3-distributed, python3-tqdm (scripts/bootstrap.sh). RUN_SERIAL: its worker processes
  # would share the two cores with other tests.
  if(TARGET isoneedle)
    add_test(NAME python.study_dask
             COMMAND ${Python3_EXECUTABLE} -m unittest -v test_study_dask
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
    set_tests_properties(python.study_dask PROPERTIES LABELS python TIMEOUT 600 RUN_SERIAL ON
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;ISONEEDLE_CLI=$<TARGET_FILE:isoneedle>;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
  endif()
  # The robot bridge (docs/bridge.md): `isoneedle serve` on 127.0.0.1 (port chosen by the system)
  # closed through isoneedle.bridge.BridgeClient equals a direct ControlLoop; bad messages get error
  # replies and are counted; the demo robot; bad options.
  if(TARGET isoneedle)
    add_test(NAME python.bridge
             COMMAND ${Python3_EXECUTABLE} -m unittest -v test_bridge
             WORKING_DIRECTORY ${PROJECT_SOURCE_DIR}/tests/python)
    set_tests_properties(python.bridge PROPERTIES LABELS python TIMEOUT 600
      ENVIRONMENT "PYTHONPATH=${PROJECT_BINARY_DIR}/python;ISONEEDLE_CLI=$<TARGET_FILE:isoneedle>;OMP_NUM_THREADS=1;OPENBLAS_NUM_THREADS=1")
  endif()
endif()
