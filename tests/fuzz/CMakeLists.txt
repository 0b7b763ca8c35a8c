# libFuzzer targets for the mesh readers and the scenario parser (configure a separate build dir with clang:
#   cmake -S . -B build-fuzz -G Ninja -DCMAKE_CXX_COMPILER=clang++ -DCMAKE_C_COMPILER=clang
#         -DISONEEDLE_BUILD_FUZZERS=ON -DISONEEDLE_BUILD_GPU=OFF
#   cmake --build build-fuzz --target fuzz_read_msh fuzz_read_vtk fuzz_read_vtu fuzz_read_obj fuzz_read_mesh_file
#         fuzz_parse_scenario
# and run them with scripts/fuzz.sh, which seeds each from tests/fuzz/seeds.txt).
# The readers are compiled again here with the sanitizers, without the rest of isoneedle::host.
if(NOT CMAKE_CXX_COMPILER_ID MATCHES "Clang")
  message(FATAL_ERROR "ISONEEDLE_BUILD_FUZZERS needs clang++ (libFuzzer)")
endif()
file(GLOB ISONEEDLE_FUZZ_READER_SOURCES CONFIGURE_DEPENDS
  ${PROJECT_SOURCE_DIR}/host/src/mesh_io/read_*.cpp)
add_library(isoneedle_fuzz_readers STATIC ${ISONEEDLE_FUZZ_READER_SOURCES} ${PROJECT_SOURCE_DIR}/host/src/input_file.cpp
  ${PROJECT_SOURCE_DIR}/core/src/mesh_check.cpp ${PROJECT_SOURCE_DIR}/core/src/assert.cpp)
target_include_directories(isoneedle_fuzz_readers PUBLIC
  ${PROJECT_SOURCE_DIR}/core/include ${PROJECT_SOURCE_DIR}/host/include)
target_link_libraries(isoneedle_fuzz_readers PUBLIC Eigen3::Eigen fmt::fmt)
target_compile_definitions(isoneedle_fuzz_readers PUBLIC ISONEEDLE_ENABLE_ASSERTS=1)
target_compile_options(isoneedle_fuzz_readers PUBLIC -g -O1 -fsanitize=fuzzer-no-link,address,undefined
  -fno-sanitize-recover=undefined)
target_link_options(isoneedle_fuzz_readers PUBLIC -fsanitize=address,undefined)
# read_mesh(path): the file entry (type, size limit, extension dispatch) before the readers.
foreach(format msh vtk vtu obj mesh_file)
  add_executable(fuzz_read_${format} fuzz_read_${format}.cpp)
  target_link_libraries(fuzz_read_${format} PRIVATE isoneedle_fuzz_readers)
  target_link_options(fuzz_read_${format} PRIVATE -fsanitize=fuzzer)
endforeach()

# The scenario parser (host/src/scenario.cpp and its JSON reader) with the core it validates against,
# all compiled again with the sanitizers. Seeds: scenarios/*.jsonc, tests/data/scenarios/*.jsonc.
file(GLOB ISONEEDLE_FUZZ_CORE_SOURCES CONFIGURE_DEPENDS ${PROJECT_SOURCE_DIR}/core/src/*.cpp ${PROJECT_SOURCE_DIR}/core/src/*/*.cpp)
list(REMOVE_ITEM ISONEEDLE_FUZZ_CORE_SOURCES ${PROJECT_SOURCE_DIR}/core/src/mesh_check.cpp ${PROJECT_SOURCE_DIR}/core/src/assert.cpp)
add_executable(fuzz_parse_scenario fuzz_parse_scenario.cpp ${PROJECT_SOURCE_DIR}/host/src/scenario.cpp
  ${PROJECT_SOURCE_DIR}/host/src/json_reader.cpp
  ${ISONEEDLE_FUZZ_CORE_SOURCES})
target_link_libraries(fuzz_parse_scenario PRIVATE isoneedle_fuzz_readers nlohmann_json::nlohmann_json fmt::fmt)
target_compile_definitions(fuzz_parse_scenario PRIVATE ISONEEDLE_FUZZ_SCENARIO_DIR="${PROJECT_SOURCE_DIR}/tests/data/scenarios")
target_link_options(fuzz_parse_scenario PRIVATE -fsanitize=fuzzer)
