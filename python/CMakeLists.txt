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

pybind11_add_module(isoneedle_python MODULE bindings.cpp)
set_target_properties(isoneedle_python PROPERTIES OUTPUT_NAME isoneedle
  LIBRARY_OUTPUT_DIRECTORY ${PROJECT_BINARY_DIR}/python)
target_link_libraries(isoneedle_python PRIVATE isoneedle::host $<BUILD_INTERFACE:isoneedle_warnings>)
target_compile_definitions(isoneedle_python PRIVATE ISONEEDLE_VERSION_STRING="${PROJECT_VERSION}")
# OPTIONAL: `cmake --install` of a tree where the module was not built still succeeds.
install(TARGETS isoneedle_python LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR}/python3/dist-packages OPTIONAL)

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
endif()
