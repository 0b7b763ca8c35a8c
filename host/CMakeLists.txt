# isoneedle::host — the CPU runtime: free motion, factorization, collision, scenarios, I/O.
file(GLOB_RECURSE ISONEEDLE_HOST_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/src/*.cpp)
add_library(isoneedle_host ${ISONEEDLE_HOST_SOURCES})
add_library(isoneedle::host ALIAS isoneedle_host)
# The package's Python tools, embedded (host/src/python_tool.hpp): `python3 -m isoneedle.plot|view`.
file(READ ${PROJECT_SOURCE_DIR}/python/isoneedle/plot.py ISONEEDLE_PLOT_MODULE)
file(READ ${PROJECT_SOURCE_DIR}/python/isoneedle/view.py ISONEEDLE_VIEW_MODULE)
configure_file(src/python_tools.hpp.in ${CMAKE_CURRENT_BINARY_DIR}/generated/python_tools.hpp @ONLY)
set_property(DIRECTORY APPEND PROPERTY CMAKE_CONFIGURE_DEPENDS
  ${PROJECT_SOURCE_DIR}/python/isoneedle/plot.py ${PROJECT_SOURCE_DIR}/python/isoneedle/view.py)
target_include_directories(isoneedle_host PRIVATE ${CMAKE_CURRENT_BINARY_DIR}/generated)
set_target_properties(isoneedle_host PROPERTIES EXPORT_NAME host OUTPUT_NAME isoneedle_host)
target_include_directories(isoneedle_host PUBLIC
  $<BUILD_INTERFACE:${CMAKE_CURRENT_SOURCE_DIR}/include> $<INSTALL_INTERFACE:${CMAKE_INSTALL_INCLUDEDIR}>)
target_link_libraries(isoneedle_host
  # nlohmann-json is public: the results' to_json/from_json (results.hpp), export_system's index.
  PUBLIC isoneedle::core nlohmann_json::nlohmann_json
  PRIVATE CHOLMOD::CHOLMOD fmt::fmt Threads::Threads $<BUILD_INTERFACE:isoneedle_warnings>)
if(TARGET isoneedle_gpu)
  target_link_libraries(isoneedle_host PUBLIC isoneedle::gpu)
  target_compile_definitions(isoneedle_host PUBLIC ISONEEDLE_HAVE_GPU=1)
endif()
target_compile_definitions(isoneedle_host PRIVATE ISONEEDLE_VERSION_STRING="${PROJECT_VERSION}")
install(TARGETS isoneedle_host EXPORT isoneedleTargets
  ARCHIVE DESTINATION ${CMAKE_INSTALL_LIBDIR} LIBRARY DESTINATION ${CMAKE_INSTALL_LIBDIR})
install(DIRECTORY include/ DESTINATION ${CMAKE_INSTALL_INCLUDEDIR})

# The command-line tool.
file(GLOB ISONEEDLE_CLI_SOURCES CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/cli/*.cpp)
add_executable(isoneedle ${ISONEEDLE_CLI_SOURCES})
target_link_libraries(isoneedle PRIVATE isoneedle::host CLI11::CLI11 nlohmann_json::nlohmann_json fmt::fmt $<BUILD_INTERFACE:isoneedle_warnings>)
target_compile_definitions(isoneedle PRIVATE ISONEEDLE_VERSION="${PROJECT_VERSION}"
  ISONEEDLE_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  ISONEEDLE_INSTALLED_SCENARIO_DIR="${CMAKE_INSTALL_PREFIX}/${ISONEEDLE_INSTALL_SCENARIODIR}")
install(TARGETS isoneedle RUNTIME DESTINATION ${CMAKE_INSTALL_BINDIR})
